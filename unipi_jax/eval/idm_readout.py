"""How well an inverse dynamics model reads a dataset's frames: the IDM link on its own.

`readout` runs the IDM on every plan-stride pair (x_{k s}, x_{(k+1) s}) of the
episodes (s = the IDM's frame gap) and compares its decoded targets with the
demo's labels at step k s + action_offset:

  tip_cm            mean tool-tip error (cm) over all pairs;
  suction_accuracy  fraction of pairs whose suction command is right, per threshold;
  release_recall    fraction of the release pairs (suction label off after on, the
                    moment the executor must let go) read as off, per threshold;
  carry_recall      fraction of the pairs labelled on that are read as on, per threshold.

On rendered demos this is the IDM's training distribution; on a `data.denoised`
dataset (the demos redrawn by the planner) it is the IDM reading planner frames
with true labels, the link the executor depends on. Pure apart from the jit.
"""
from __future__ import annotations

from collections.abc import Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from unipi_jax.models.frames import to_float
from unipi_jax.planning import actions as actions_lib


def pair_views(frames: np.ndarray, actions: np.ndarray, stored_stride: int, frame_gap: int,
               action_offset: int):
  """(prev uint8[E, K, ...], next, labels float[E, K, 7]) of the episodes' plan-stride pairs."""
  if frame_gap % stored_stride:
    raise ValueError(f"the frames are stored every {stored_stride} steps; the IDM's frame gap "
                     f"{frame_gap} is not a multiple of it")
  f = frames[:, ::frame_gap // stored_stride]
  k = min(f.shape[1] - 1, (actions.shape[1] - action_offset - 1) // frame_gap + 1)
  if k < 1:
    raise ValueError(f"episodes of {frames.shape[1]} frames hold no pair {frame_gap} steps apart")
  steps = frame_gap * np.arange(k) + action_offset
  return f[:, :k], f[:, 1:k + 1], actions[:, steps]


def readout(idm_fn: Callable, space, frames: np.ndarray, actions: np.ndarray, *,
            stored_stride: int, frame_gap: int, action_offset: int,
            thresholds: Sequence[float] = (0.5,), batch: int = 64) -> dict:
  """The metrics above (see the module docstring) as a JSON-able dict.

  Args:
    idm_fn: `frames float[N, 2, H, W, C] in [-1, 1] -> network outputs [N, dim]`.
    space: the IDM's `planning.actions.ActionSpace` (or its name).
    frames: uint8[E, F, H, W, 3] stored every `stored_stride` control steps.
    actions: float[E, T, 7] the demo actions (labels).
    thresholds: suction thresholds of the executor (`ExecutionConfig.suction_threshold`).
  """
  space = space if isinstance(space, actions_lib.ActionSpace) else actions_lib.get_space(space)
  thresholds = [float(t) for t in thresholds]
  if not thresholds or any(not 0.0 < t < 1.0 for t in thresholds):
    raise ValueError(f"thresholds={thresholds}; expected probabilities in (0, 1)")
  prev, nxt, labels = pair_views(frames, actions, stored_stride, frame_gap, action_offset)
  e, k = labels.shape[:2]
  pairs = np.stack([prev, nxt], axis=2).reshape((e * k, 2) + prev.shape[2:])
  run = jax.jit(lambda x: space.decode(idm_fn(to_float(x))))
  preds = []
  for s in range(0, len(pairs), batch):
    part = pairs[s:s + batch]
    pad = batch - len(part)
    out = run(jnp.asarray(np.concatenate([part, np.repeat(part[-1:], pad, 0)]) if pad else part))
    preds.append(np.asarray(out)[:len(part)])
  pred = np.concatenate(preds).reshape(e, k, -1)
  tip = np.asarray(actions_lib.tip_error_cm(jnp.asarray(pred), jnp.asarray(labels), space))
  on = labels[..., 6] > 0.5
  release = np.zeros_like(on)
  release[:, 1:] = on[:, :-1] & ~on[:, 1:]
  out = {"pairs": int(e * k), "release_pairs": int(release.sum()), "carry_pairs": int(on.sum()),
         "tip_cm": float(tip.mean()), "suction_accuracy": {}, "release_recall": {},
         "carry_recall": {}}
  for t in thresholds:
    read_on = pred[..., -1] > t
    key = f"{t:g}"
    out["suction_accuracy"][key] = float(np.mean(read_on == on))
    out["release_recall"][key] = float(np.mean(~read_on[release])) if release.any() else None
    out["carry_recall"][key] = float(np.mean(read_on[on])) if on.any() else None
  return out


def markdown(rows: dict, thresholds: Sequence[float]) -> str:
  """One row per {name: readout dict}: tip error, then per threshold accuracy / release / carry."""
  keys = [f"{float(t):g}" for t in thresholds]
  head = ["frames", "pairs", "tip error (cm)"] + [
      f"{m} @ {k}" for k in keys for m in ("suction acc.", "release read", "carry read")]
  lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
  pct = lambda v: "n/a" if v is None else f"{100 * v:.1f}%"
  for name, r in rows.items():
    cells = [name, str(r["pairs"]), f"{r['tip_cm']:.2f}"]
    for k in keys:
      cells += [pct(r["suction_accuracy"][k]), pct(r["release_recall"][k]),
                pct(r["carry_recall"][k])]
    lines.append("| " + " | ".join(cells) + " |")
  return "\n".join(lines)
