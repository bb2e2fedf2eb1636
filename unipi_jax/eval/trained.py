"""A trained network loaded back from its run directory (for planning and evaluation).

  trained = load_trained("runs/planner")            # EMA params of the latest step
  cond = trained.text_cond(["put a red block in the box"])
  cond["first_frame"] = first_frame                 # float[B, H, W, 3] in [-1, 1]
  video = diffusion.sample(trained.denoise_fn(), rng, (B, 10, H, W, 3), cond=cond, ...)

The directory is a training workdir (orbax checkpoints) or a folder of shipped
weights (`eval.pretrained`); either way the network is rebuilt from the run's
config.json, the abstract train state from `jax.eval_shape` of its
initialisation (`training.networks`), and the parameters restored into it on one
device. Nothing here needs the dataset: a training run records the shapes its
network was built for in meta.json when it starts.
"""
from __future__ import annotations

import copy
import dataclasses
import json
import os
from typing import Any, Optional

import jax
import jax.numpy as jnp

from unipi_jax.data import store
from unipi_jax.eval import pretrained
from unipi_jax.text.tokenizer import Tokenizer
from unipi_jax.training import checkpoint, networks
from unipi_jax.training.inputs import TOKENIZER_FILE
from unipi_jax.training.optim import make_optimizer


class NonFiniteParamsError(ValueError):
  """Restored parameters hold NaN or Inf (a diverged run): nothing evaluated with them is valid."""


def check_finite(params, where):
  """Raises NonFiniteParamsError naming the first parameters holding NaN/Inf; returns `params`."""
  leaves = jax.tree_util.tree_flatten_with_path(params)[0]
  ok = jax.device_get([jnp.all(jnp.isfinite(x)) for _, x in leaves])
  bad = [jax.tree_util.keystr(path) for (path, _), good in zip(leaves, ok) if not good]
  if bad:
    raise NonFiniteParamsError(
        f"{where}: {len(bad)} of {len(leaves)} parameter arrays hold NaN/Inf (first: "
        f"{', '.join(bad[:3])}); the run diverged or its checkpoint is damaged, so results "
        "from it would be meaningless")
  return params


def check_instructions(tokenizer, instructions, max_len):
  """ValueError naming an instruction with a word outside the vocabulary or more than `max_len` tokens.

  The tokenizer itself maps unknown words to `unk` and truncates (what
  training wants for its own sentences); a caller asking a trained model to
  follow an instruction must not get a silently different one.
  """
  lengths = tokenizer.lengths(instructions)
  for text, n in zip(instructions, lengths):
    ids, _ = tokenizer.encode([text], int(n))
    if tokenizer.unk_id in ids[0]:
      unknown = [w for w in str(text).split()
                 if tokenizer.unk_id in tokenizer.encode([w], len(w) + 2)[0][0]]
      raise ValueError(f"instruction {text!r}: word(s) {unknown or '?'} are not in the run's "
                       f"vocabulary ({tokenizer.vocab_size} pieces); it would be read as <unk>")
    if n > max_len:
      raise ValueError(f"instruction {text!r} is {int(n)} tokens (with EOS); the run's "
                       f"text.max_len={max_len} would truncate it")


@dataclasses.dataclass
class Trained:
  """A trained network with its parameters.

  Attributes:
    config: the run's config (ConfigDict read from config.json).
    model: the flax module (`ConditionalVideoModel` or `InverseDynamics`).
    params: the restored parameters (EMA by default; ShapeDtypeStructs when
      loaded `abstract`).
    tokenizer: the instruction tokenizer (None for idm).
    step: the checkpoint's step (-1 when abstract).
  """
  config: Any
  model: Any
  params: Any
  tokenizer: Optional[Any]
  step: int

  def denoise_fn(self):
    """`(z_t, logsnr, cond) -> model output`, the closure `diffusion.sample` takes."""
    return lambda z_t, logsnr, cond: self.model.apply({"params": self.params}, z_t, logsnr, cond)

  def text_cond(self, instructions):
    """{"text_ids", "text_mask"} of a list of instructions (learned text encoder runs)."""
    if self.tokenizer is None:
      raise ValueError(f"{self.config.kind} runs take no text")
    if self.config.text.encoder != "learned":
      raise ValueError("this run used a frozen T5 encoder: pass cond['text'] embeddings "
                       "(unipi_jax.text.load_t5_encoder) and cond['text_mask'] instead")
    instructions = list(instructions)
    check_instructions(self.tokenizer, instructions, self.config.text.max_len)
    ids, mask = self.tokenizer.encode(instructions, self.config.text.max_len)
    return {"text_ids": ids, "text_mask": mask}

  def predict_actions(self, frames):
    """idm: float[B, 2, H, W, C] in [-1, 1] -> float[B, action dim]."""
    return self.model.apply({"params": self.params}, frames)


def _tokenizer(workdir, config):
  if config.kind == "idm":
    return None
  path = os.path.join(workdir, TOKENIZER_FILE)
  if not os.path.exists(path):
    raise FileNotFoundError(f"{path} not found; {workdir} is a {config.kind} run without tokenizer")
  return Tokenizer.load(path)


def _shapes(workdir, frame_shape):
  """(frame shape, text embedding width or None): the caller's, else the run's meta.json."""
  path = os.path.join(workdir, checkpoint.META_FILE)
  meta = None
  if os.path.exists(path):
    with open(path) as f:
      meta = json.load(f)
  manifest = os.path.join(os.path.dirname(os.path.abspath(workdir)), "data", store.MANIFEST)
  if frame_shape is None and meta is None and os.path.exists(manifest):
    with open(manifest) as f:   # shipped weights: the frames of the data their run trained on
      env_config = json.load(f)["config"]["env_config"]
    frame_shape = (int(env_config["height"]), int(env_config["width"]), 3)
  if frame_shape is None and meta is None:
    raise ValueError(f"{workdir} has no {checkpoint.META_FILE}: pass frame_shape=(H, W, 3)")
  frame_shape = tuple(meta["frame_shape"]) if frame_shape is None else tuple(frame_shape)
  text = (meta or {}).get("text", {}).get("text")
  return frame_shape, (text[-1] if text else None)


def portable(config):
  """`config` for this machine; the weights do not change. Off a GPU, cuDNN attention
  (a GPU-only kernel of the same function) becomes XLA attention, and a bfloat16
  video U-Net or IDM computes in float32 (bfloat16 is emulated on CPUs: 8% slower there,
  BUILD.md section 5; a shipped plan differs by 0.27/255 per pixel on average)."""
  if jax.default_backend() == "gpu" or "model" not in config:
    return config
  overrides = config.model.get("overrides", {})
  config = copy.deepcopy(config)
  with config.unlocked():
    if overrides.get("attention_impl") == "cudnn":
      config.model.overrides.attention_impl = None
    if config.get("kind") in ("planner", "tsr", "diffuser", "idm") and "overrides" in config.model:
      config.model.overrides.dtype = "float32"
  return config


def load_trained(workdir: str, *, frame_shape=None, step: Optional[int] = None, ema: bool = True,
                 abstract: bool = False) -> Trained:
  """The network of `workdir` with its EMA (or raw, `ema=False`) params at `step` (latest).

  `frame_shape` (H, W, C) defaults to the run's meta.json. With `abstract`, no
  checkpoint is read: `params` are ShapeDtypeStructs with the sharding a
  restore gives (for compiling ahead of training's end); this needs only the
  run's config.json and tokenizer, written when training starts. A folder of
  shipped weights holds EMA parameters only.
  """
  config = portable(checkpoint.read_config(workdir))
  tokenizer = _tokenizer(workdir, config)
  model = networks.build_model(config, tokenizer.vocab_size if tokenizer is not None else 0)
  frame_shape, text_dim = _shapes(workdir, frame_shape)
  init = networks.make_init_fn(model, make_optimizer(config),
                               networks.example_inputs(config, frame_shape, text_dim))
  shapes = jax.eval_shape(init, jax.random.PRNGKey(config.seed))
  one = jax.sharding.SingleDeviceSharding(jax.devices()[0])
  trained = lambda params, step: Trained(config, model, params, tokenizer, step)
  if abstract:
    return trained(jax.tree.map(lambda a: jax.ShapeDtypeStruct(a.shape, a.dtype, sharding=one),
                                shapes.ema_params), -1)
  if pretrained.is_exported(workdir):
    if not ema:
      raise ValueError(f"{workdir} holds shipped weights: EMA parameters only (ema=True)")
    flat, step = pretrained.read_params(workdir, shapes.ema_params)
    params = pretrained.like(flat, shapes.ema_params,
                             lambda a, s: jax.device_put(jnp.asarray(a, s.dtype), one))
    return trained(check_finite(params, f"{workdir} (exported, step {step})"), step)
  manager = checkpoint.make_manager(workdir, config)
  state, _, _ = checkpoint.restore(manager, shapes, jax.tree.map(lambda _: one, shapes), step)
  params = check_finite(state.ema_params if ema else state.params,   # NaN: an error, not 0%
                        f"{workdir} step {int(state.step)}")
  return trained(params, int(state.step))
