"""Evaluation artefacts: results JSON, Markdown report, plan-beside-rollout GIFs.

The GIFs follow the paper's Fig. 4: each animation shows the generated video
plan (left) beside the frames the executed actions produced (right), both at
the plan's frame stride, x0 first. Everything is written atomically.
"""
from __future__ import annotations

import io
import os
from typing import Optional, Sequence

import imageio.v2 as imageio
import numpy as np

from unipi_jax import atomic


def side_by_side(plan: np.ndarray, rollout: np.ndarray, gap: int = 2) -> np.ndarray:
  """uint8 [T, H, W, 3] plan and rollout -> uint8 [T, H, 2W + gap, 3] (white gap).

  The shorter sequence repeats its last frame so both span T = max length.
  """
  plan, rollout = np.asarray(plan, np.uint8), np.asarray(rollout, np.uint8)
  if plan.ndim != 4 or rollout.ndim != 4 or plan.shape[1:] != rollout.shape[1:]:
    raise ValueError(f"plan {plan.shape} and rollout {rollout.shape}: expected uint8 "
                     f"[T, H, W, 3] with equal H, W, 3")
  t = max(len(plan), len(rollout))
  pad = lambda v: np.concatenate([v, np.repeat(v[-1:], t - len(v), 0)], 0)
  plan, rollout = pad(plan), pad(rollout)
  sep = np.full((t, plan.shape[1], gap, 3), 255, np.uint8)
  return np.concatenate([plan, sep, rollout], axis=2)


def upscale(frames: np.ndarray, factor: int) -> np.ndarray:
  """Nearest-neighbour upscaling of uint8 [T, H, W, 3] (48x64 frames are tiny)."""
  return np.repeat(np.repeat(frames, factor, axis=1), factor, axis=2)


def write_gif(path: str, frames: np.ndarray, fps: float = 4.0) -> None:
  """uint8 [T, H, W, 3] -> animated GIF (looping), atomic."""
  frames = np.asarray(frames, np.uint8)
  buf = io.BytesIO()
  imageio.mimsave(buf, list(frames), format="GIF", duration=1.0 / fps, loop=0)
  atomic.write_bytes(path, buf.getvalue())


def write_plan_gifs(out_dir: str, prefix: str, first_frames: np.ndarray, plans: np.ndarray,
                    rollouts: np.ndarray, instructions: Sequence[str], successes: Sequence[bool],
                    *, max_videos: int = 4, scale: int = 3) -> list[dict]:
  """One GIF per episode (up to `max_videos`): [x0, plan...] beside the rollout.

  Args:
    first_frames: uint8 [N, H, W, 3] observations x0.
    plans: uint8 [N, T, H, W, 3] the first plan of each episode, or None (a
      policy without plans, e.g. the oracle: the GIF shows the rollout alone).
    rollouts: uint8 [N, T + 1, H, W, 3] executed frames at the plan stride (x0 first).
  Returns:
    [{"file", "instruction", "success"}] for the report.
  """
  entries = []
  for i in range(min(max_videos, len(rollouts))):
    name = f"{prefix}_{i:02d}.gif"
    if plans is None:
      frames = np.asarray(rollouts[i], np.uint8)
    else:
      frames = side_by_side(np.concatenate([first_frames[i][None], plans[i]], axis=0), rollouts[i])
    write_gif(os.path.join(out_dir, name), upscale(frames, scale))
    entries.append({"file": name, "instruction": str(instructions[i]),
                    "success": bool(successes[i])})
  return entries


def report_markdown(title: str, table_md: str, settings: dict, videos: dict,
                    extra: Optional[str] = None,
                    gallery: str = "Plans (left) and executed rollouts (right)") -> str:
  """The Markdown report: table, settings, and the GIF gallery."""
  lines = [f"# {title}", "", table_md, "## Settings", ""]
  lines += [f"- {k}: `{v}`" for k, v in settings.items()]
  if extra:
    lines += ["", extra]
  for split, entries in videos.items():
    if not entries:
      continue
    lines += ["", f"## {gallery}: {split}", ""]
    for e in entries:
      mark = "success" if e["success"] else "failure"
      lines.append(f"- *{e['instruction']}* ({mark})  \n  ![{e['instruction']}]({e['file']})")
  return "\n".join(lines) + "\n"
