"""Builds the network of each trainable kind from a config, and its initial state.

planner / tsr: `ConditionalVideoModel(UNet3D, TextEncoder)` (the learned text
encoder is trained jointly; its parameters sit under "text_encoder") or
`ConditionalVideoModel(UNet3D, None)` with a frozen T5's cached embeddings.
idm: `InverseDynamics` on frame pairs.
"""
import jax
import jax.numpy as jnp
import numpy as np

from unipi_jax.training import batches
from unipi_jax.training.modules import ConditionalVideoModel, to_float
from unipi_jax.training.state import TrainState
from unipi_jax.training.steps import video_cond


def _dtype(name):
  return {"float32": jnp.float32, "bfloat16": jnp.bfloat16}[name]


def unet_config(config):
  from unipi_jax.models.configs import get_unet_config
  overrides = dict(config.model.overrides)
  overrides = {k: v for k, v in overrides.items() if v is not None}
  if overrides.get("attention_impl") == "cudnn" and jax.default_backend() != "gpu":
    raise ValueError(f"model.overrides.attention_impl='cudnn' needs a CUDA GPU, but JAX's backend "
                     f"is {jax.default_backend()!r}; set it to None (XLA attention) here")
  return get_unet_config(config.model.name, temporal_sr=config.kind == "tsr", **overrides)


def text_encoder(config, vocab_size):
  """The jointly trained encoder, or None for a frozen one (embeddings come cached)."""
  if config.text.encoder != "learned":
    return None
  import dataclasses
  from unipi_jax.text.encoder import CONFIGS, TextEncoder
  if config.text.preset not in CONFIGS:
    raise ValueError(f"text.preset={config.text.preset!r}; expected one of {sorted(CONFIGS)}")
  cfg = dataclasses.replace(CONFIGS[config.text.preset], vocab_size=max(vocab_size, 4),
                            max_len=max(config.text.max_len, CONFIGS[config.text.preset].max_len))
  return TextEncoder(cfg, dtype=_dtype(config.text.dtype))


def build_model(config, inputs):
  """The flax module trained by `config.kind`."""
  if config.kind == "idm":
    from unipi_jax.models.configs import get_idm_config
    from unipi_jax.models.idm import InverseDynamics
    from unipi_jax.planning.actions import space_of_config
    overrides = {k: v for k, v in dict(config.model.overrides).items() if v is not None}
    overrides.setdefault("action_dim", space_of_config(config).dim)
    return InverseDynamics(get_idm_config(config.model.name, **overrides))
  vocab = inputs.tokenizer.vocab_size if inputs.tokenizer is not None else 0
  from unipi_jax.models.unet3d import UNet3D
  return ConditionalVideoModel(unet=UNet3D(unet_config(config)),
                               text_encoder=text_encoder(config, vocab))


def example_batch(config, inputs):
  """A batch of one training example (numpy), the shapes init and compile need."""
  idx = {"episode": np.zeros(1, np.int32), "start": np.zeros(1, np.int32)}
  return batches.select(config, inputs.train, idx, inputs.frame_step)


def model_inputs(config, batch):
  """The positional arguments of `model.apply` for `batch` (noise-free zeros for video)."""
  if config.kind == "idm":
    return (to_float(batch["frames"]),)
  video = to_float(batch["video"])
  return (jnp.zeros_like(video), jnp.zeros(video.shape[:1]), video_cond(batch))


def make_init_fn(config, model, tx, batch):
  """`init(rng) -> TrainState`; jit it with out_shardings (see loop.py)."""
  batch = jax.tree.map(np.asarray, batch)

  def init(rng):
    r_params, r_dropout, r_train = jax.random.split(rng, 3)
    args = model_inputs(config, jax.tree.map(jnp.asarray, batch))
    params = model.init({"params": r_params, "dropout": r_dropout}, *args)["params"]
    return TrainState.create(params=params, tx=tx, rng=r_train)
  return init
