"""The batched evaluation harness: any policy's rollouts on an env's instruction splits -> table, JSON, GIFs.

`evaluate(...)` draws `episodes` instructions per split (uniformly from the
split's instruction set `env.goal_table(split)`, stratified by `env.goal_kinds`,
on the host, seeded), runs them in jitted batches (`rollout.run_batches`; one
compile serves every batch and every split, since only array values change),
and writes into `out_dir`:

  results.json   the table (splits x `env.GOAL_KINDS`, e.g. seen/novel x
                 place/relation, mean +- binomial s.e. and bootstrap s.e.),
                 per-episode outcomes, settings, timings
  report.md      the Markdown table and the GIF gallery
  <split>_NN.gif generated plan (left) beside the executed rollout (right)

It knows nothing of how a policy is built: `eval.policies` builds the episode
functions of a UniPi workdir's policies and calls `evaluate` with them.
"""
from __future__ import annotations

import os
import time
from concurrent import futures
from typing import Callable, Optional

import jax
import numpy as np

from unipi_jax import atomic
from unipi_jax.eval import metrics, report, rollout as rollout_lib, stored_plans
from unipi_jax.models.frames import to_uint8

RESULTS_FILE, REPORT_FILE = "results.json", "report.md"


def run_split(episode_fn: Callable, env, split, *, episodes: int, batch_size: int,
              seed: int, encode: Callable = lambda g: {}):
  """(Rollout of `episodes` episodes on instructions of the env's split `split`, seconds)."""
  drawn = rollout_lib.draw_goals(env, split, episodes, seed)
  t0 = time.perf_counter()
  out = rollout_lib.run_batches(episode_fn, drawn, batch_size, seed, encode,
                                progress=_print_progress)
  return out, time.perf_counter() - t0


def _print_progress(done, total, seconds):
  print(f"[eval] {done}/{total} episodes ({seconds:.0f} s, the first batch includes compilation)",
        flush=True)


def _gif_entries(out_dir, split, out, max_videos, instruction):
  if max_videos <= 0:
    return []
  frames = out.frames
  plans = out.plans[:, 0] if out.plans.shape[1] else None  # the oracle makes no plan
  if out.plans.shape[1] > 1 and out.plan_frames is not None:
    plans = out.plan_frames        # closed loop: the frames of the plan in force at each action
  texts = [instruction(g) for g in out.goal]
  return report.write_plan_gifs(out_dir, split, frames[:, 0], plans, frames, texts,
                                out.success, max_videos=max_videos)


def _store_plans(out_dir, split, out, split_seed):
  """Writes the split's float plans (`stored_plans.write`); returns `out` with uint8 plans."""
  if not np.issubdtype(out.plans.dtype, np.floating):
    raise ValueError(f"save_plans: the episode function returned {out.plans.dtype} plans; "
                     "expected the sampler's floats (unipi_episode_fn with float_plans)")
  n = len(out.goal)
  stored_plans.write(out_dir, split, out.goal,
                     rollout_lib.episode_keys(split_seed, np.arange(n)), out.plans,
                     num_actions=out.frames.shape[1] - 1)
  return out.replace(plans=np.asarray(to_uint8(out.plans)))


def evaluate(episode_fn: Callable, env, out_dir: str, *, episodes: int,
             batch_size: int, seed: int = 0, encode: Callable = lambda g: {},
             splits=("seen", "novel"), settings: Optional[dict] = None, max_videos: int = 4,
             bootstrap: int = 1000, title: str = "UniPi evaluation",
             stages=None, concurrent: bool = False, save_plans: bool = False) -> dict:
  """Runs every split, writes results.json, report.md and GIFs; returns the results dict.

  Args:
    episode_fn: jitted `(goal [B, G], keys [B], **encode(goal)) -> Rollout`.
    env: the environment (its task interface: `goal_table`, `goal_kinds`, `GOAL_KINDS`,
      `instruction`, `check_goals`, `PROGRESS_STAGES`).
    out_dir: where to write.
    episodes, batch_size: episodes per split and scenes per jitted batch.
    seed: seeds the instruction draw and the rollouts (split i: `rollout.split_seed`).
    encode: host function goal [B, G] -> extra keyword arrays (instruction tokens).
    splits: which of the env's instruction splits to run (`env.goal_table` names; None is
      the env's own split, reported as "all").
    settings: recorded in the JSON and the report.
    max_videos: GIFs per split.
    bootstrap: bootstrap resamples (0: off).
    stages: names of the progress flags for the failure breakdown of `Rollout.progress`
      (table per split); default `env.PROGRESS_STAGES`.
    concurrent: run the splits in threads at once (same episodes and results): on a
      2-core CPU, one jitted batch keeps about 1.25 cores busy, and two planner batches at
      once took 42 s against 60 s one after the other (BUILD.md section 5).
    save_plans: write each split's plans to `plans-<split>.npz` (`eval.stored_plans`);
      `episode_fn` must return them as floats (one open-loop plan an episode).
  """
  if episodes < 1:
    raise ValueError(f"episodes={episodes}; expected >= 1")
  os.makedirs(out_dir, exist_ok=True)
  outcomes, kinds, per_episode, videos, seconds, progress = {}, {}, {}, {}, {}, {}
  has_plans, replanned = True, False
  def one(i):
    return run_split(episode_fn, env, splits[i], episodes=episodes, batch_size=batch_size,
                     seed=rollout_lib.split_seed(seed, splits[i], i), encode=encode)

  splits = tuple(splits)
  stages = tuple(env.PROGRESS_STAGES if stages is None else stages)
  if concurrent and len(splits) > 1:
    with futures.ThreadPoolExecutor(len(splits)) as pool:
      runs = list(pool.map(one, range(len(splits))))
  else:
    runs = [one(i) for i in range(len(splits))]
  for i, (split, (out, dt)) in enumerate(zip(splits, runs)):
    name = "all" if split is None else split
    if save_plans:
      out = _store_plans(out_dir, split, out, rollout_lib.split_seed(seed, split, i))
    outcomes[name], kinds[name] = out.success, env.goal_kinds(out.goal)
    per_episode[name] = [{"instruction": env.instruction(g), "success": bool(s)}
                         for g, s in zip(out.goal, out.success)]
    if out.progress.shape[1]:
      progress[name] = np.asarray(out.progress, bool)
      for entry, flags in zip(per_episode[name], progress[name]):
        entry["reached"] = [s for s, f in zip(stages, flags) if f]
    videos[name] = _gif_entries(out_dir, name, out, max_videos, env.instruction)
    has_plans = has_plans and out.plans.shape[1] > 0
    replanned = replanned or (out.plans.shape[1] > 1 and out.plan_frames is not None)
    seconds[name] = dt
  table = metrics.results_table(outcomes, kinds, bootstrap=bootstrap, kind_names=env.GOAL_KINDS)
  failures = metrics.failure_breakdowns(progress, kinds, stages, env.GOAL_KINDS)
  settings = dict(settings or {}, episodes_per_split=episodes, batch_size=batch_size, seed=seed,
                  backend=jax.default_backend())
  results = {"table": metrics.table_json(table), "settings": settings, "seconds": seconds,
             "episodes": per_episode, "videos": videos,
             "progress": failures["progress"],
             "progress_by_kind": failures["progress_by_kind"]}
  atomic.write_json(os.path.join(out_dir, RESULTS_FILE), results, allow_nan=False)
  timing = "Wall time per split (s, including compilation in the first): " + ", ".join(
      f"{k} {v:.1f}" for k, v in seconds.items())
  table_md = metrics.table_markdown(table)
  if failures["breakdown_markdown"]:
    table_md += "\n" + failures["breakdown_markdown"]
  gallery = ({"gallery": "Executed rollouts"} if not has_plans else
             {"gallery": "Plans in force (left: each action's target frame, replanned from the "
                         "observation) and executed rollouts (right)"} if replanned else {})
  md = report.report_markdown(title, table_md, settings, videos, timing, **gallery)
  atomic.write_bytes(os.path.join(out_dir, REPORT_FILE), md.encode())
  results["markdown_table"] = metrics.table_markdown(table)
  results["breakdown_markdown"] = failures["breakdown_markdown"]
  results["out_dir"] = out_dir
  return results



def task_rates(per_task: dict) -> dict:
  """{task: the "all" cell (JSON Rate) of its single split} of `evaluate` results per task."""
  out = {}
  for task, res in per_task.items():
    (row,) = res["table"].values()
    out[task] = row["all"]
  return out


def tasks_markdown(rates: dict, title: str = "Task completion per task (%)") -> str:
  """Markdown: one row per task, its success mean +- binomial s.e. (n episodes)."""
  lines = [f"**{title}** (mean ± binomial s.e. over episodes; n = episodes)", "",
           "| task | success |", "|---|---|"]
  for task, r in rates.items():
    cell = (f"{r['mean']:.1f} ± {r['stderr']:.1f} (n={r['episodes']})"
            if r.get("mean") is not None else "n/a")
    lines.append(f"| {task} | {cell} |")
  return "\n".join(lines) + "\n"


def write_tasks_report(per_task: dict, out_dir: str, *, title: str, settings: dict) -> dict:
  """OUT/results.json and OUT/report.md of a multi-task evaluation from each task's
  `evaluate` results (written in OUT/<task>/); returns the combined results dict."""
  rates = task_rates(per_task)
  table_md = tasks_markdown(rates)
  results = {"tasks": {t: {"success": rates[t], "table": r["table"], "settings": r["settings"],
                           "progress": r["progress"], "seconds": r["seconds"],
                           "out_dir": os.path.relpath(r["out_dir"], out_dir)}
                       for t, r in per_task.items()},
             "settings": dict(settings, backend=jax.default_backend())}
  atomic.write_json(os.path.join(out_dir, RESULTS_FILE), results, allow_nan=False)
  lines = [f"# {title}", "", table_md, "## Settings", ""]
  lines += [f"- {k}: `{v}`" for k, v in results["settings"].items()]
  lines += ["", "## Per task", ""]
  lines += [f"- [{t}]({results['tasks'][t]['out_dir']}/{REPORT_FILE})" for t in per_task]
  atomic.write_bytes(os.path.join(out_dir, REPORT_FILE), ("\n".join(lines) + "\n").encode())
  return dict(results, markdown_table=table_md, out_dir=out_dir)
