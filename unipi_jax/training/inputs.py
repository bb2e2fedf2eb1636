"""Training inputs: episodes from a demo dataset, the tokenizer and the text tables.

`load_inputs(config, workdir)` reads `config.data.dir` (a dataset written by
`unipi_jax.data`), holds out the last `data.holdout` episodes (sample videos and
held-out loss), keeps the first `idm.num_episodes` for the inverse dynamics
(paper A.2 trains it on a subset), trains or reloads the instruction tokenizer
and turns instructions into per-instruction tables (see batches.py).
"""
import dataclasses
import os
from typing import Any, Optional

import jax
import numpy as np

from unipi_jax.data.dataset import DemoDataset, dataset_vocabulary
from unipi_jax.text.t5_loader import load_t5_encoder, load_t5_tokenizer
from unipi_jax.text.tokenizer import Tokenizer
from unipi_jax.training import batches

TOKENIZER_FILE = "tokenizer.model"


@dataclasses.dataclass
class Inputs:
  """Host copies of the training and held-out episodes.

  Attributes:
    train: dict of numpy arrays of the training episodes (see batches.py).
    holdout: the same for the held-out episodes (may hold 0 episodes).
    instructions: the unique instruction strings, indexed by `instr`.
    tokenizer: the instruction tokenizer (None for idm).
    num_episodes: training episodes E.
    episode_len: T, frames per episode minus one.
    frame_shape: (H, W, C).
    frame_step: the stored frames are every `frame_step`-th frame (batches.frame_step).
  """
  train: dict
  holdout: dict
  instructions: list
  tokenizer: Optional[Any]
  num_episodes: int
  episode_len: int
  frame_shape: tuple
  frame_step: int = 1


def read_episodes(config):
  """({"frames", "actions", "instruction"} numpy arrays, stored frame stride) of `config.data.dir`;
  also "qpos" (arm joint angles) for a state-based behaviour-cloning run."""
  if not config.data.dir:
    raise ValueError("config.data.dir is empty; set --config.data.dir=PATH to a dataset "
                     "written by experiments/generate_data.py")
  ds = DemoDataset.open(config.data.dir, verify=config.data.verify)
  stride = int((ds.manifest.get("config") or {}).get("frame_stride", 1))
  keys = ["frames", "actions", "instruction"]
  if config.kind == "bc" and config.bc.observation == "state":
    keys.append("qpos")
  return ds.load(keys), stride


def get_tokenizer(config, workdir, sentences):
  """The workdir's tokenizer if it has one, else one trained on `sentences` and saved there."""
  path = os.path.join(workdir, TOKENIZER_FILE)
  if os.path.exists(path):
    return Tokenizer.load(path)
  if config.text.encoder == "t5":
    tok = load_t5_tokenizer(config.text.t5_dir)
    if tok is None:
      raise ValueError(f"text.t5_dir={config.text.t5_dir!r} holds no spiece.model")
  else:
    tok = Tokenizer.train(sentences, vocab_size=config.text.vocab_size,
                          model_type=config.text.model_type)
  if jax.process_index() == 0:
    tok.save(path)
  return tok


def t5_embeddings(config, ids, mask):
  """Frozen T5 encoder outputs float32[U, L, D] for the instruction table (cached once)."""
  module, variables = load_t5_encoder(config.text.t5_dir)
  emb = jax.jit(module.apply)(variables, ids, mask)
  return np.asarray(jax.device_get(emb), np.float32)


def _check_episodes(episodes, stored_stride):
  for k in ("frames", "actions", "instruction"):
    if k not in episodes:
      raise ValueError(f"episodes lack {k!r}; got {sorted(episodes)}")
  f = episodes["frames"]
  if f.ndim != 5 or f.dtype != np.uint8:
    raise ValueError(f"frames: shape {f.shape} dtype {f.dtype}; expected uint8[E, T+1, H, W, C]")
  a = episodes["actions"]
  t = (f.shape[1] - 1) * stored_stride
  if a.shape[:2] != (f.shape[0], t):
    raise ValueError(f"actions: shape {a.shape}; expected [E={f.shape[0]}, T={t}, A] for "
                     f"{f.shape[1]} frames stored every {stored_stride} steps")


def _split(arrays, n_train):
  return ({k: v[:n_train] for k, v in arrays.items()}, {k: v[n_train:] for k, v in arrays.items()})


def stored_frame_step(config, episode_len, stored_stride):
  """How many stored frames to skip so that one kept frame = `batches.frame_step` steps."""
  g = batches.frame_step(config, episode_len)
  if config.kind == "idm" and stored_stride > 1 and config.idm.frame_gap % stored_stride == 0:
    return stored_stride, 1   # pairs at multiples of the stored stride (`batches.step_indices`)
  if g % stored_stride:
    raise ValueError(f"the dataset stores every {stored_stride}-th frame, but kind={config.kind!r} "
                     f"with video.stride={config.video.stride}, video.lowres_stride="
                     f"{config.video.lowres_stride}, video.random_start={config.video.random_start}"
                     f" (idm: every frame) needs frames every {g} steps; regenerate with "
                     "a frame stride dividing it")
  return g, g // stored_stride


def load_inputs(config, workdir, episodes=None, stored_stride=1):
  """Inputs of a run; `episodes` (same keys as `read_episodes`, frames stored every
  `stored_stride` control steps; optionally "vocabulary", a mixed dataset's manifest's)
  replaces the dataset."""
  if episodes is None:
    episodes, stored_stride = read_episodes(config)
  _check_episodes(episodes, stored_stride)
  total = episodes["frames"].shape[0]
  n_train = total - config.data.holdout
  if config.kind == "idm" and config.idm.num_episodes > 0:
    n_train = min(n_train, config.idm.num_episodes)
  if n_train < 1 or config.data.holdout < 0:
    raise ValueError(f"data.holdout={config.data.holdout} leaves {n_train} of {total} "
                     "episodes for training; expected at least 1")
  instr_all = [str(s) for s in episodes["instruction"]]
  instructions = sorted(set(instr_all))
  index = {s: i for i, s in enumerate(instructions)}
  episode_len = episodes["actions"].shape[1]
  step, skip = stored_frame_step(config, episode_len, stored_stride)
  arrays = {"frames": episodes["frames"][:, ::skip], "actions": episodes["actions"].astype(np.float32),
            "instr": np.array([index[s] for s in instr_all], np.int32)}
  if config.kind == "bc" and config.bc.observation == "state":
    if "qpos" not in episodes:
      raise ValueError("bc.observation='state' needs the demos' arm joint angles (qpos); the "
                       "dataset has none")
    if stored_stride != 1:
      raise ValueError(f"bc.observation='state' needs qpos at every control step; the dataset "
                       f"stores every {stored_stride}-th")
    arrays["qpos"] = episodes["qpos"].astype(np.float32)
  tokenizer = None
  train, holdout = _split(arrays, total - config.data.holdout)
  train = {k: v[:n_train] for k, v in train.items()}
  if config.kind != "idm":
    # a mixed dataset's manifest adds every instruction of its tasks (and of its vocabulary
    # tasks, e.g. held-out test tasks) to the corpus; single-task datasets have none.
    # Episodes given in the dataset's place may carry it ("vocabulary": the predicted demos
    # of a mixed dataset still being written)
    vocab = (list(episodes["vocabulary"]) if "vocabulary" in episodes
             else dataset_vocabulary(config.data.dir))
    tokenizer = get_tokenizer(config, workdir, instr_all[:n_train] + vocab)
    ids, mask = tokenizer.encode(instructions, config.text.max_len)
    tables = {"text_ids": ids, "text_mask": mask}
    if config.text.encoder == "t5":
      tables = {"text": t5_embeddings(config, ids, mask), "text_mask": mask}
    elif config.text.encoder != "learned":
      raise ValueError(f"text.encoder={config.text.encoder!r}; expected 'learned' or 't5'")
    train.update(tables)
    holdout.update(tables)
  return Inputs(train=train, holdout=holdout, instructions=instructions, tokenizer=tokenizer,
                num_episodes=n_train, episode_len=episode_len,
                frame_shape=tuple(episodes["frames"].shape[2:]), frame_step=step)
