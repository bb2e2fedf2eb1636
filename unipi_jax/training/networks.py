"""Builds the network of each trainable kind from a config, and its initial state.

planner / tsr: `ConditionalVideoModel(UNet3D, TextEncoder)` (the learned text
encoder is trained jointly; its parameters sit under "text_encoder") or
`ConditionalVideoModel(UNet3D, None)` with a frozen T5's cached embeddings.
idm: `InverseDynamics` on frame pairs.
bc: `PolicyTransformer` (the transformer BC / TT baselines) with the learned text encoder.
diffuser: `ConditionalVideoModel(UNet3D)` diffusing actions replicated over the pixels
  (the state-based diffusion baseline), conditioned on an RGB first frame and text.

The example inputs `init` needs come from a training batch (`example_batch` ->
`model_inputs`) or, without a dataset, from the frame shape (`example_inputs`);
both give the same parameter shapes.
"""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from unipi_jax.models import ConditionalVideoModel, InverseDynamics, UNet3D, to_float
from unipi_jax.models.configs import DTYPES, get_idm_config, get_unet_config
from unipi_jax.models.policy_transformer import PolicyTransformer, get_policy_config
from unipi_jax.planning.actions import space_of_config
from unipi_jax.text.encoder import CONFIGS, TextEncoder
from unipi_jax.training import baselines, batches
from unipi_jax.training.state import TrainState
from unipi_jax.training.steps import video_cond


def unet_config(config):
  overrides = dict(config.model.overrides)
  overrides = {k: v for k, v in overrides.items() if v is not None}
  if overrides.get("attention_impl") == "cudnn" and jax.default_backend() != "gpu":
    raise ValueError(f"model.overrides.attention_impl='cudnn' needs a CUDA GPU, but JAX's backend "
                     f"is {jax.default_backend()!r}; set it to None (XLA attention) here")
  if config.kind == "diffuser":
    overrides.update(out_channels=space_of_config(config).dim, cond_channels=3)
  return get_unet_config(config.model.name, temporal_sr=config.kind == "tsr", **overrides)


def policy_config(config):
  """The `PolicyTransformerConfig` of a bc run: the named sizes, the bc section's inputs and
  horizon, the run's action space."""
  overrides = {k: v for k, v in dict(config.model.overrides).items() if v is not None}
  return get_policy_config(config.model.name, observation=config.bc.observation,
                           context=int(config.bc.context), horizon=int(config.bc.horizon),
                           action_dim=space_of_config(config).dim, **overrides)


def text_encoder(config, vocab_size):
  """The jointly trained encoder, or None for a frozen one (embeddings come cached)."""
  if config.text.encoder != "learned":
    return None
  if config.text.preset not in CONFIGS:
    raise ValueError(f"text.preset={config.text.preset!r}; expected one of {sorted(CONFIGS)}")
  cfg = dataclasses.replace(CONFIGS[config.text.preset], vocab_size=max(vocab_size, 4),
                            max_len=max(config.text.max_len, CONFIGS[config.text.preset].max_len))
  return TextEncoder(cfg, dtype=DTYPES[config.text.dtype])


def build_model(config, vocab_size=0):
  """The flax module trained by `config.kind` (`vocab_size`: the tokenizer's, video models)."""
  if config.kind == "idm":
    overrides = {k: v for k, v in dict(config.model.overrides).items() if v is not None}
    overrides.setdefault("action_dim", space_of_config(config).dim)
    return InverseDynamics(get_idm_config(config.model.name, **overrides))
  if config.kind == "bc":
    return PolicyTransformer(policy_config(config), text_encoder=text_encoder(config, vocab_size))
  return ConditionalVideoModel(unet=UNet3D(unet_config(config)),
                               text_encoder=text_encoder(config, vocab_size))


def example_batch(config, inputs):
  """A batch of one training example (numpy), the shapes init and compile need."""
  idx = {"episode": np.zeros(1, np.int32), "start": np.zeros(1, np.int32)}
  return batches.select(config, inputs.train, idx, inputs.frame_step)


def model_inputs(config, batch):
  """The positional arguments of `model.apply` for `batch` (noise-free zeros for video)."""
  if config.kind == "idm":
    return (to_float(batch["frames"]),)
  if config.kind == "bc":
    return baselines.bc_inputs(config, batch)
  if config.kind == "diffuser":
    first = to_float(batch["first_frame"])
    video = baselines.action_video(baselines.action_targets(config, batch["action"]),
                                   *first.shape[1:3])
    cond = {k: batch[k] for k in ("text_ids", "text", "text_mask") if k in batch}
    return (jnp.zeros_like(video), jnp.zeros(video.shape[:1]), dict(cond, first_frame=first))
  video = to_float(batch["video"])
  return (jnp.zeros_like(video), jnp.zeros(video.shape[:1]), video_cond(batch))


def example_inputs(config, frame_shape, text_dim=None):
  """`model_inputs` of one all-zero example with frames of `frame_shape` (no dataset needed).

  A frozen-encoder run (`text.encoder != "learned"`) takes cached embeddings of
  width `text_dim`.
  """
  h, w, c = frame_shape
  if config.kind == "idm":
    return (jnp.zeros((1, 2, h, w, c)),)
  t, length = config.video.num_frames, config.text.max_len
  cond = {"first_frame": jnp.zeros((1, h, w, c)), "text_mask": jnp.ones((1, length), bool)}
  if config.text.encoder == "learned":
    cond["text_ids"] = jnp.zeros((1, length), jnp.int32)
  elif text_dim is None:
    raise ValueError(f"text.encoder={config.text.encoder!r}: the embedding width is needed "
                     "(the run's meta.json records it)")
  else:
    cond["text"] = jnp.zeros((1, length, text_dim))
  if config.kind == "tsr":
    n_lo = t * config.video.stride // config.video.lowres_stride
    cond["lowres"] = jnp.zeros((1, n_lo, h, w, c))
  if config.kind == "bc":
    n = int(config.bc.context)
    obs = jnp.zeros((1, n, h, w, c)) if config.bc.observation == "image" else jnp.zeros((1, n, 6))
    return (obs, {k: v for k, v in cond.items() if k != "first_frame"})
  if config.kind == "diffuser":
    dim = space_of_config(config).dim
    return (jnp.zeros((1, t, h, w, dim)), jnp.zeros((1,)), cond)
  return (jnp.zeros((1, t, h, w, c)), jnp.zeros((1,)), cond)


def make_init_fn(model, tx, args):
  """`init(rng) -> TrainState` of `model` on the example `args`; jit it with out_shardings
  (see loop.py), or `jax.eval_shape` it for the abstract state."""
  args = jax.tree.map(np.asarray, args)

  def init(rng):
    r_params, r_dropout, r_train = jax.random.split(rng, 3)
    params = model.init({"params": r_params, "dropout": r_dropout},
                        *jax.tree.map(jnp.asarray, args))["params"]
    return TrainState.create(params=params, tx=tx, rng=r_train)
  return init
