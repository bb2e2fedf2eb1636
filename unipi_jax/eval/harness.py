"""The batched evaluation harness: any policy's rollouts on seen and novel instructions -> table, JSON, GIFs.

`evaluate(...)` draws `episodes` instructions per split (uniformly from the
split's instruction set, on the host, seeded), runs them in jitted batches
(`rollout.run_batches`; one compile serves every batch and both splits, since
only array values change), and writes into `out_dir`:

  results.json   the table (seen/novel x place/relation, mean +- binomial s.e.
                 and bootstrap s.e.), per-episode outcomes, settings, timings
  report.md      the Markdown table and the GIF gallery
  <split>_NN.gif generated plan (left) beside the executed rollout (right)

It knows nothing of how a policy is built: `eval.policies` builds the episode
functions of a UniPi workdir's policies and calls `evaluate` with them.
"""
from __future__ import annotations

import os
import time
from typing import Callable, Optional

import jax
import numpy as np

from unipi_jax import atomic
from unipi_jax.envs.tasks.paint_place import language
from unipi_jax.eval import metrics, report, rollout as rollout_lib

RESULTS_FILE, REPORT_FILE = "results.json", "report.md"


def run_split(episode_fn: Callable, goals: np.ndarray, *, episodes: int, batch_size: int,
              seed: int, encode: Callable = lambda g: {}):
  """(Rollout of `episodes` episodes on instructions drawn from `goals`, seconds)."""
  drawn = rollout_lib.sample_goals(goals, episodes, seed)
  t0 = time.perf_counter()
  out = rollout_lib.run_batches(episode_fn, drawn, batch_size, seed, encode,
                                progress=_print_progress)
  return out, time.perf_counter() - t0


def _print_progress(done, total, seconds):
  print(f"[eval] {done}/{total} episodes ({seconds:.0f} s, the first batch includes compilation)",
        flush=True)


def _gif_entries(out_dir, split, out, max_videos):
  if max_videos <= 0:
    return []
  frames = out.frames
  plans = out.plans[:, 0] if out.plans.shape[1] else None  # the oracle makes no plan
  texts = [language.instruction_text(g) for g in out.goal]
  return report.write_plan_gifs(out_dir, split, frames[:, 0], plans, frames, texts,
                                out.success, max_videos=max_videos)


def evaluate(episode_fn: Callable, split: language.Split, out_dir: str, *, episodes: int,
             batch_size: int, seed: int = 0, encode: Callable = lambda g: {},
             splits=("seen", "novel"), settings: Optional[dict] = None, max_videos: int = 4,
             bootstrap: int = 1000, title: str = "UniPi evaluation",
             stages=None) -> dict:
  """Runs every split, writes results.json, report.md and GIFs; returns the results dict.

  Args:
    episode_fn: jitted `(goal [B, 4], keys [B], **encode(goal)) -> Rollout`.
    split: the seen/novel instruction split.
    out_dir: where to write.
    episodes, batch_size: episodes per split and scenes per jitted batch.
    seed: seeds the instruction draw (split-specific offsets) and the rollouts.
    encode: host function goal [B, 4] -> extra keyword arrays (instruction tokens).
    splits: which splits to run.
    settings: recorded in the JSON and the report.
    max_videos: GIFs per split.
    bootstrap: bootstrap resamples (0: off).
    stages: names of the env's progress flags (`env.PROGRESS_STAGES`) for the
      failure breakdown of `Rollout.progress` (table per split); none: no breakdown.
  """
  if episodes < 1:
    raise ValueError(f"episodes={episodes}; expected >= 1")
  os.makedirs(out_dir, exist_ok=True)
  outcomes, kinds, per_episode, videos, seconds, progress = {}, {}, {}, {}, {}, {}
  has_plans = True
  for i, name in enumerate(splits):
    out, dt = run_split(episode_fn, rollout_lib.split_goals(split, name), episodes=episodes,
                        batch_size=batch_size, seed=seed + 1000 * i, encode=encode)
    outcomes[name], kinds[name] = out.success, rollout_lib.instruction_kind(out.goal)
    per_episode[name] = [{"instruction": language.instruction_text(g), "success": bool(s)}
                         for g, s in zip(out.goal, out.success)]
    videos[name] = _gif_entries(out_dir, name, out, max_videos)
    has_plans = has_plans and out.plans.shape[1] > 0
    seconds[name] = dt
    if out.progress.shape[1]:
      progress[name] = out.progress
  table = metrics.results_table(outcomes, kinds, bootstrap=bootstrap)
  if progress and stages is None:
    stages = [f"stage_{i}" for i in range(next(iter(progress.values())).shape[1])]
  breakdown = metrics.progress_breakdown(progress, stages) if progress else {}
  settings = dict(settings or {}, episodes_per_split=episodes, batch_size=batch_size, seed=seed,
                  backend=jax.default_backend())
  results = {"table": metrics.table_json(table), "settings": settings, "seconds": seconds,
             "episodes": per_episode, "videos": videos,
             "progress": metrics.breakdown_json(breakdown)}
  atomic.write_json(os.path.join(out_dir, RESULTS_FILE), results, allow_nan=False)
  timing = "Wall time per split (s, including compilation in the first): " + ", ".join(
      f"{k} {v:.1f}" for k, v in seconds.items())
  table_md = metrics.table_markdown(table)
  if breakdown:
    table_md += "\n" + metrics.breakdown_markdown(breakdown)
  md = report.report_markdown(title, table_md, settings, videos, timing,
                              **({} if has_plans else {"gallery": "Executed rollouts"}))
  atomic.write_bytes(os.path.join(out_dir, REPORT_FILE), md.encode())
  results["markdown_table"] = metrics.table_markdown(table)
  results["breakdown_markdown"] = metrics.breakdown_markdown(breakdown)
  results["out_dir"] = out_dir
  return results

