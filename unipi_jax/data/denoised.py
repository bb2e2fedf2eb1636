"""Demo episodes redrawn by the trained planner, for training the inverse dynamics on them.

The IDM is trained on rendered frames but reads generated ones at test time,
where a release may show only faintly (the block takes the bowl's colour, the
arm pauses). `write_denoised` gives it the planner's frames with true labels:
each demo's plan-stride frames are noised to a level t_start and denoised by
the planner (`planning.planner.denoise_plan`, SDEdit through both stages),
from the demo's first frame and instruction. The result keeps the demo's
motion in the planner's look, and the demo's actions stay its labels.
Level 0 keeps a demo as rendered (no sampling), so that a run trained on the
output also sees rendered pairs.

The output is an ordinary demo dataset (`data.store`) whose frames are stored
every `frame_stride` control steps (the plan's stride, recorded as the
manifest's `config.frame_stride`): frame 0 is the demo's rendered first frame,
frames 1..H the planner's. It adds per episode `t_start` (float32, the noise
level it was redrawn from) and `source_episode` (int64, its index in the
source dataset); the manifest's `config.denoised` names the source, the
planner and the sampling. An IDM run reads it like any dataset
(`--config.data.dir=OUT`): its pairs start at multiples of the stored stride,
which are the pairs it reads off a plan.

Writing is resumable shard by shard (`data.writer`); every episode's noise is a
function of (seed, its index), so a resumed run writes the same episodes.
"""
from __future__ import annotations

import dataclasses
import os
from collections.abc import Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from unipi_jax.data import store, writer
from unipi_jax.data.dataset import DemoDataset
from unipi_jax.models.frames import to_float, to_uint8
from unipi_jax.planning import planner as planner_lib

PER_FRAME = ("frames", "qpos")


def check_t_starts(t_starts: Sequence[float]) -> tuple:
  """The noise levels as a tuple of floats; ValueError unless each is in [0, 1] and not all
  are 0 (level 0 keeps an episode's rendered frames: a mix of rendered pairs)."""
  out = tuple(float(t) for t in t_starts)
  if not out or any(not 0.0 <= t <= 1.0 for t in out) or not any(out):
    raise ValueError(f"t_starts={list(t_starts)!r}; expected noise levels in [0, 1], "
                     "at least one of them above 0")
  return out


def steps_for(t_start: float, num_steps: int) -> int:
  """Sampling steps over [t_start, 0] at the step size of `num_steps` over [1, 0] (>= 1)."""
  return max(1, round(num_steps * t_start))


def plan_view(arrays: dict, stored_stride: int, frame_stride: int, horizon: int) -> dict:
  """{"first_frame" uint8[E, H, W, 3], "video" uint8[E, horizon, ...], "actions"} of demo
  arrays whose frames are stored every `stored_stride` steps: the plan layout, frame i of
  "video" the observation (i + 1) * frame_stride steps after the first, and the actions
  of those horizon * frame_stride steps."""
  if frame_stride % stored_stride:
    raise ValueError(f"the source stores every {stored_stride}-th frame; the plan's frame "
                     f"stride {frame_stride} is not a multiple of it")
  frames = arrays["frames"][:, ::frame_stride // stored_stride]
  steps = horizon * frame_stride
  if frames.shape[1] < horizon + 1 or arrays["actions"].shape[1] < steps:
    raise ValueError(f"episodes of {arrays['actions'].shape[1]} steps are shorter than the "
                     f"plan ({horizon} frames x {frame_stride} steps)")
  return {"first_frame": frames[:, 0], "video": frames[:, 1:horizon + 1],
          "actions": arrays["actions"][:, :steps]}


def make_redraw_fn(models, coarse_sampling, tsr_sampling, t_start: float) -> Callable:
  """Jitted `(params, first uint8[B,H,W,3], video uint8[B,T,H,W,3], text, tsr_text, rng)
  -> uint8 video`: `denoise_plan` from `t_start` (one compile per noise level)."""
  def fn(params, first, video, text, tsr_text, rng):
    out = planner_lib.denoise_plan(
        params["coarse"], params.get("tsr"), to_float(first), text, to_float(video), rng,
        models=models, t_start=t_start, coarse=coarse_sampling, tsr=tsr_sampling,
        tsr_text=tsr_text)
    return to_uint8(out)
  return jax.jit(fn)


def write_denoised(source_dir: str, out_dir: str, *, models, params, text_fn: Callable,
                   coarse_sampling, tsr_sampling, t_starts: Sequence[float], episodes: int,
                   batch_size: int = 16, seed: int = 0, episodes_per_shard: int = 256,
                   provenance: dict | None = None, overwrite: bool = False,
                   progress: bool = True) -> dict:
  """Writes the first `episodes` demos of `source_dir`, redrawn by the planner, to `out_dir`.

  Args:
    models: the planner's static structure (`planning.PlannerModels`).
    params: {"coarse", "tsr"} parameters.
    text_fn: `list[str] -> (text, tsr_text)` condition dicts of each stage.
    coarse_sampling, tsr_sampling: `planning.SampleConfig`s; their `num_steps` are the
      steps of a full chain, scaled by t_start (`steps_for`).
    t_starts: the noise levels, assigned to the episodes in turn (episode i gets
      t_starts[i % len]); level 0 keeps the episode's rendered frames, so that a run
      trained on the output also sees rendered pairs.
    batch_size: episodes per jitted call (the last call of a level is padded).
    provenance: recorded under the manifest's config.denoised (e.g. the planner folder).
  Returns:
    the manifest dict.
  """
  t_starts = check_t_starts(t_starts)
  if batch_size < 1:
    raise ValueError(f"batch_size={batch_size}; expected >= 1")
  src = DemoDataset.open(source_dir)
  if episodes < 1 or episodes > src.episodes:
    raise ValueError(f"episodes={episodes}; the source {source_dir} holds {src.episodes}")
  stored = int((src.manifest.get("config") or {}).get("frame_stride", 1))
  stride, horizon = models.frame_stride, models.horizon
  keys = [k for k in sorted(src.specs) if k not in PER_FRAME or k == "frames"]
  plan_view(src.episodes_range(0, 1, keys), stored, stride, horizon)   # a bad layout fails first
  fns = {}

  def redraw(t, view, instructions, local, first):
    """The planner's frames of the episodes `local` (indices into `view`), the first of them
    episode `first` of the source (its index seeds the noise)."""
    if t not in fns:
      fns[t] = make_redraw_fn(
          models, dataclasses.replace(coarse_sampling,
                                      num_steps=steps_for(t, coarse_sampling.num_steps)),
          dataclasses.replace(tsr_sampling, num_steps=steps_for(t, tsr_sampling.num_steps)), t)
    n = len(local)
    pad = np.concatenate([local, np.full(batch_size - n, local[-1])])
    text, tsr_text = text_fn([instructions[i] for i in pad])
    rng = jax.random.fold_in(jax.random.key(seed), int(first))
    out = fns[t](params, jnp.asarray(view["first_frame"][pad]), jnp.asarray(view["video"][pad]),
                 text, tsr_text, rng)
    return np.asarray(out)[:n]

  def make_shard(index, n):
    lo = index * episodes_per_shard
    ids = np.arange(lo, lo + n)
    data = src.episodes_range(lo, lo + n, keys)   # only this shard's source episodes
    view = plan_view(data, stored, stride, horizon)
    instructions = [str(s) for s in data["instruction"]]
    levels = np.array([t_starts[i % len(t_starts)] for i in ids], np.float32)
    video = np.empty_like(view["video"])
    for t in t_starts:
      sel = np.flatnonzero(levels == np.float32(t))
      if t == 0.0:                 # kept as rendered, at the plan's stride
        video[sel] = view["video"][sel]
        continue
      for s in range(0, len(sel), batch_size):
        part = sel[s:s + batch_size]
        video[part] = redraw(t, view, instructions, part, ids[part[0]])
    frames = np.concatenate([view["first_frame"][:, None], video], axis=1)
    out = {k: v for k, v in data.items() if k not in ("frames", "actions")}
    out.update(frames=frames, actions=view["actions"].astype(np.float32),
               t_start=levels, source_episode=ids.astype(np.int64))
    return out

  config = dict(src.manifest.get("config") or {})
  config.update(frame_stride=int(stride), episode_length=int(horizon * stride),
                denoised=dict(provenance or {}, source=os.path.abspath(source_dir),
                              t_starts=list(t_starts), seed=int(seed),
                              coarse=dataclasses.asdict(coarse_sampling),
                              tsr=dataclasses.asdict(tsr_sampling)))
  split = src.manifest.get("split")
  split_info = store.read_json(os.path.join(source_dir, store.SPLIT))
  return writer.write_dataset(out_dir, make_shard, env=src.manifest.get("env"), split=split,
                              config=config, episodes=episodes,
                              episodes_per_shard=episodes_per_shard, split_info=split_info,
                              overwrite=overwrite, progress=progress)
