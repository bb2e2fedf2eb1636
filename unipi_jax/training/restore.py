"""Loading trained models back from a workdir (for planning and evaluation).

  trained = load_trained("runs/planner")            # EMA params of the latest step
  cond = trained.text_cond(["put a red block in the box"])
  cond["first_frame"] = first_frame                 # float[B, H, W, 3] in [-1, 1]
  video = diffusion.sample(trained.denoise_fn(), rng, (B, 10, H, W, 3), cond=cond, ...)

Nothing here needs the dataset: the shapes the network was built for are
stored in the workdir's meta.json when training starts.
"""
import dataclasses
import json
import os
from typing import Any, Optional

import jax
import numpy as np
from jax.sharding import Mesh

from unipi_jax.training import checkpoint, networks, sharding
from unipi_jax.training.inputs import TOKENIZER_FILE, Inputs
from unipi_jax.training.optim import make_optimizer

META_FILE = "meta.json"


def write_meta(workdir, inputs):
  """Records the shapes a run's network depends on (frame shape, T, text table shapes)."""
  text = {k: list(v.shape[1:]) for k, v in inputs.train.items() if k.startswith("text")}
  meta = {"frame_shape": list(inputs.frame_shape), "episode_len": inputs.episode_len,
          "action_dim": int(inputs.train["actions"].shape[-1]), "text": text,
          "vocab_size": inputs.tokenizer.vocab_size if inputs.tokenizer is not None else 0}
  if jax.process_index() == 0:
    checkpoint.write_json_atomic(os.path.join(workdir, META_FILE), meta)
  return meta


class NonFiniteParamsError(ValueError):
  """Restored parameters hold NaN or Inf (a diverged run): nothing evaluated with them is valid."""


def check_finite(params, where):
  """Raises NonFiniteParamsError naming the first parameters holding NaN/Inf; returns `params`."""
  leaves = jax.tree_util.tree_flatten_with_path(params)[0]
  ok = jax.device_get([jax.numpy.all(jax.numpy.isfinite(x)) for _, x in leaves])
  bad = [jax.tree_util.keystr(path) for (path, _), good in zip(leaves, ok) if not good]
  if bad:
    raise NonFiniteParamsError(
        f"{where}: {len(bad)} of {len(leaves)} parameter arrays hold NaN/Inf (first: "
        f"{', '.join(bad[:3])}); the run diverged or its checkpoint is damaged, so results "
        "from it would be meaningless")
  return params


def _zero_inputs(meta, tokenizer):
  """Inputs of one all-zero episode with the recorded shapes (enough to build the state)."""
  t, shape = meta["episode_len"], tuple(meta["frame_shape"])
  train = {"frames": np.zeros((1, t + 1) + shape, np.uint8),
           "actions": np.zeros((1, t, meta["action_dim"]), np.float32),
           "instr": np.zeros((1,), np.int32)}
  for k, s in meta["text"].items():
    dtype = {"text_ids": np.int32, "text_mask": bool}.get(k, np.float32)
    train[k] = np.zeros([1] + s, dtype)
  return Inputs(train=train, holdout=train, instructions=[""], tokenizer=tokenizer,
                num_episodes=1, episode_len=t, frame_shape=shape)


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
    params: the restored parameters (EMA by default).
    tokenizer: the instruction tokenizer (None for idm).
    step: the checkpoint's step.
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
    """idm: float[B, 2, H, W, C] in [-1, 1] -> float[B, 7]."""
    return self.model.apply({"params": self.params}, frames)


def load_trained(workdir, *, step=None, ema=True, model=None):
  """The network of `workdir` with its EMA (or raw, `ema=False`) params at `step` (latest)."""
  config = checkpoint.read_config(workdir)
  with open(os.path.join(workdir, META_FILE)) as f:
    meta = json.load(f)
  tokenizer = None
  if config.kind != "idm":
    from unipi_jax.text.tokenizer import Tokenizer
    tokenizer = Tokenizer.load(os.path.join(workdir, TOKENIZER_FILE))
  inputs = _zero_inputs(meta, tokenizer)
  model = networks.build_model(config, inputs) if model is None else model
  init_fn = networks.make_init_fn(config, model, make_optimizer(config),
                                  networks.example_batch(config, inputs))
  abstract = jax.eval_shape(init_fn, jax.random.PRNGKey(config.seed))
  mesh = Mesh(np.asarray(jax.devices()[:1]), (sharding.DATA,))
  shardings = jax.tree.map(lambda _: sharding.replicated(mesh), abstract)
  manager = checkpoint.make_manager(workdir, config)
  state, _, _ = checkpoint.restore(manager, abstract, shardings, step)
  params = check_finite(state.ema_params if ema else state.params,
                        f"{workdir} step {int(state.step)}")
  return Trained(config=config, model=model, params=params, tokenizer=tokenizer,
                 step=int(state.step))
