"""Names of parameters in a tree: the keys of exported weights (`eval.pretrained`) and the
names `optim.trainable` matches."""


def param_name(path) -> str:
  """'/'-joined names of a parameter's tree path (`jax.tree_util` keys): "mlp_out/kernel"."""
  return "/".join(str(getattr(k, "key", getattr(k, "name", getattr(k, "idx", k)))) for k in path)
