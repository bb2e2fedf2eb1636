"""Which examples a step trains on, and how they are cut out of the episodes.

The data order is a pure function of `(seed, step)`: example `k = step * B + i`
of the run is episode `perm(epoch)[k % E]` with `epoch = k // E` and `perm`
a numpy permutation seeded by `(seed, epoch)`; the clip offset inside the
episode comes from a generator seeded by `(seed, step)`. A resumed run
therefore sees exactly the batches the uninterrupted one would have seen.

Selection (`select`) works on numpy arrays (host gather, then transfer) and on
jax arrays (device-resident dataset, gathered inside the jitted step) alike.

Episode arrays: `frames` uint8[E, T+1, H, W, 3], `actions` float32[E, T, 7],
`instr` int32[E] (index of the episode's instruction), and per-instruction
tables `text_ids` int32[U, L] + `text_mask` bool[U, L] (or `text` float[U, L, D]
for a frozen encoder's cached embeddings).
"""
import functools
import math

import jax.numpy as jnp
import numpy as np

from unipi_jax.training import baselines

KINDS = ("planner", "tsr", "idm") + baselines.KINDS


@functools.lru_cache(maxsize=4)
def epoch_order(seed, epoch, num_episodes):
  """The permutation of episode indices used during `epoch`."""
  return np.random.default_rng([seed, epoch, 0]).permutation(num_episodes)


def episode_indices(seed, step, batch_size, num_episodes):
  """Indices (into the training episodes) of the `batch_size` examples of `step`."""
  k = step * batch_size + np.arange(batch_size)
  epochs, pos = np.divmod(k, num_episodes)
  out = np.empty(batch_size, np.int64)
  for e in np.unique(epochs):
    sel = epochs == e
    out[sel] = epoch_order(seed, int(e), num_episodes)[pos[sel]]
  return out


def clip_span(config):
  """Frames after the start frame that one example of `config.kind` needs."""
  if config.kind == "idm":
    return config.idm.frame_gap
  return config.video.num_frames * config.video.stride


def step_indices(config, step, num_episodes, episode_len, frame_step=1):
  """{"episode": int32[B], "start": int32[B]} for `step`; pure in (seed, step).

  `episode_len` is T (frames per episode minus one). Planner/TSR clips start at
  frame 0 (`video.random_start=0`, the paper's open-loop setting) or, with
  `video.random_start` a fraction p in (0, 1] (or True: 1), a fraction p of the clips start at a uniform multiple of `video.start_stride` in
  [0, T - video.stride], so that a plan made from a mid-episode observation
  (closed-loop replanning) is in distribution; frames past the episode end
  repeat its last frame. IDM pairs start uniformly in [0, T - frame_gap], at
  multiples of `frame_step` when the data keeps only every frame_step-th frame
  (a dataset of plan-stride episodes, e.g. `data.denoised`).
  """
  b, seed = config.train.batch_size, config.seed
  episode = episode_indices(seed, step, b, num_episodes)
  rng = np.random.default_rng([seed, step, 1])
  p = random_start_fraction(config)
  if config.kind in baselines.KINDS:
    start = baselines.step_starts(config, rng, b, episode_len)
  elif config.kind == "idm" and frame_step > 1:
    start = frame_step * rng.integers(0, (episode_len - config.idm.frame_gap) // frame_step + 1,
                                      size=b)
  elif config.kind == "idm":
    start = rng.integers(0, episode_len - config.idm.frame_gap + 1, size=b)
  elif p > 0:
    g = start_stride(config)
    start = g * rng.integers(0, max(episode_len - config.video.stride, 0) // g + 1, size=b)
    start = np.where(rng.random(b) < p, start, 0)
  else:
    start = np.zeros(b, np.int64)
  return {"episode": episode.astype(np.int32), "start": start.astype(np.int32)}


def random_start_fraction(config):
  """The fraction of planner/TSR clips with a random start (`video.random_start`: bool or p)."""
  p = config.video.get("random_start", False)
  p = float(p) if not isinstance(p, bool) else (1.0 if p else 0.0)
  if not 0.0 <= p <= 1.0:
    raise ValueError(f"video.random_start={config.video.random_start!r}; expected a bool or a "
                     "fraction in [0, 1]")
  return p


def start_stride(config):
  """Random clip starts are multiples of this many control steps (`video.start_stride`, 1 if unset)."""
  g = int(config.video.get("start_stride", 1) or 1)
  if g < 1:
    raise ValueError(f"video.start_stride={g}; expected >= 1")
  return g


def frame_step(config, episode_len):
  """Every how many frames the stored episodes need to keep (memory: 8x less for the planner).

  Clips that start at multiples of the start stride only ever read multiples of
  g = gcd(strides, start stride), so the loader may keep every g-th frame when g
  divides T.
  """
  if config.kind == "idm":
    return 1
  if config.kind in baselines.KINDS:
    g = start_stride(config)
    if config.kind == "bc":
      g = math.gcd(g, int(config.bc.context_stride))
    return g if episode_len % g == 0 else 1
  v = config.video
  g = math.gcd(v.stride, v.lowres_stride) if config.kind == "tsr" else v.stride
  if random_start_fraction(config) > 0:
    g = math.gcd(g, start_stride(config))
  return g if episode_len % g == 0 else 1


def _take_frames(frames, episode, times, step=1):
  """frames[episode[b], times[b, j] / step] -> [B, J, H, W, 3], times clipped to the episode.

  `frames` keeps every `step`-th frame of the episode (see `frame_step`).
  """
  xp = np if isinstance(frames, np.ndarray) else jnp
  times = xp.clip(times // step, 0, frames.shape[1] - 1)
  return frames[episode[:, None], times]


def _text(data, episode):
  """Text of each episode, through its instruction index into the per-instruction tables."""
  i = data["instr"][episode]
  key = "text" if "text" in data else "text_ids"
  return {key: data[key][i], "text_mask": data["text_mask"][i]}


def select(config, data, idx, step=1):
  """The batch (uint8 frames, float actions, text) that `idx` points at.

  planner: "video" = frames start + stride * (1..num_frames), "first_frame" =
    frame `start`, plus text. Frames past the episode end repeat its last frame
    (the scene is at rest once the task is done).
  tsr: as planner at the fine stride, plus "lowres" = frames start +
    lowres_stride * (1..num_frames * stride / lowres_stride).
  idm: "frames" = frames (start, start + frame_gap) stacked on axis 1, "action" =
    actions[start + action_offset].
  `step` is the frame subsampling of `data["frames"]` (see `frame_step`).
  """
  if config.kind in baselines.KINDS:
    return baselines.select(config, data, idx, step)
  xp = np if isinstance(data["frames"], np.ndarray) else jnp
  e, s = idx["episode"], idx["start"]
  if config.kind == "idm":
    gap = config.idm.frame_gap
    frames = _take_frames(data["frames"], e, s[:, None] + xp.array([0, gap]), step)
    return {"frames": frames, "action": data["actions"][e, s + config.idm.action_offset]}
  v = config.video
  times = s[:, None] + v.stride * xp.arange(1, v.num_frames + 1)
  batch = {"video": _take_frames(data["frames"], e, times, step),
           "first_frame": data["frames"][e, s // step], **_text(data, e)}
  if config.kind == "tsr":
    n_lo = v.num_frames * v.stride // v.lowres_stride
    lo = s[:, None] + v.lowres_stride * xp.arange(1, n_lo + 1)
    batch["lowres"] = _take_frames(data["frames"], e, lo, step)
  return batch


def check_config(config, episode_len):
  """ValueError unless the clip geometry of `config` fits episodes of length T."""
  if config.kind not in KINDS:
    raise ValueError(f"kind={config.kind!r}; expected one of {KINDS}")
  if config.kind in baselines.KINDS:
    baselines.check_config(config, episode_len)
    return
  if config.kind == "idm":
    g, off = config.idm.frame_gap, config.idm.action_offset
    if not 1 <= g <= episode_len or not 0 <= off < g:
      raise ValueError(f"idm.frame_gap={g}, idm.action_offset={off}: expected "
                       f"1 <= frame_gap <= T={episode_len} and 0 <= action_offset < frame_gap")
    return
  v = config.video
  if config.kind == "tsr" and (v.num_frames * v.stride) % v.lowres_stride:
    raise ValueError(f"video.num_frames * video.stride = {v.num_frames * v.stride} is not "
                     f"a multiple of video.lowres_stride={v.lowres_stride}")
  if v.num_frames < 1 or v.stride < 1:
    raise ValueError(f"video.num_frames={v.num_frames}, video.stride={v.stride}: expected >= 1")
