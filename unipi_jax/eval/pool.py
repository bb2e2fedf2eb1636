"""Pooling evaluations: one table from several `harness.evaluate` runs of the same policy.

A CPU evaluates 16 scenes per split in about 10 minutes; a table worth reading needs
more. Each run (`experiments.evaluate --seed S`) draws its own scenes, so runs of
distinct seeds and identical settings pool into one table over all their episodes:
the success table (split x kind, mean +- binomial and bootstrap s.e.), the failure
breakdown per split and per kind, and the count per run. Runs whose settings differ
in anything but the seed (and the stored plans of a "plans" run), the batch size and
the backend are refused, naming the key, and so is a seed given twice (the same
scenes counted twice).
"""
from __future__ import annotations

import os
from collections.abc import Sequence

import numpy as np

from unipi_jax import atomic
from unipi_jax.data import store
from unipi_jax.eval import harness, metrics

# settings that may differ between pooled runs: they do not change what is measured
# what may differ between pooled runs: the seed (and with it the stored plans a "plans" run
# executes, one folder a seed), the batch size and the backend
FREE_SETTINGS = ("seed", "batch_size", "backend", "plans")


def load(dirs: Sequence[str]) -> list:
  """The results.json of each evaluation folder; ValueError naming a folder without one."""
  out = []
  for d in dirs:
    path = os.path.join(d, harness.RESULTS_FILE)
    if not os.path.isfile(path):
      raise ValueError(f"{d}: no {harness.RESULTS_FILE}; expected the folder of an evaluation "
                       "(experiments.evaluate --out)")
    out.append(store.read_json(path))
  return out


def instruction_kinds(env, splits) -> dict:
  """{split: {instruction text: index into env.GOAL_KINDS}} over each split's goal table."""
  out = {}
  for split in splits:
    table = env.goal_table(None if split == "all" else split)
    out[split] = {env.instruction(g): int(k) for g, k in zip(table, env.goal_kinds(table))}
  return out


def check_poolable(runs: Sequence[dict], names: Sequence[str]) -> None:
  """ValueError unless the runs share every setting but FREE_SETTINGS, have distinct seeds
  and the same splits."""
  if not runs:
    raise ValueError("no evaluations to pool; expected at least one folder")
  first = runs[0]["settings"]
  for run, name in zip(runs[1:], names[1:]):
    s = run["settings"]
    for key in sorted(set(first) | set(s)):
      if key not in FREE_SETTINGS and first.get(key) != s.get(key):
        raise ValueError(f"{name}: setting {key}={s.get(key)!r} differs from {names[0]}'s "
                         f"{first.get(key)!r}; expected evaluations of one policy and settings")
    if list(run["episodes"]) != list(runs[0]["episodes"]):
      raise ValueError(f"{name}: splits {list(run['episodes'])} differ from {names[0]}'s "
                       f"{list(runs[0]['episodes'])}")
  seen = {}
  for run, name in zip(runs, names):
    seed = run["settings"].get("seed")
    if seed in seen:
      raise ValueError(f"{name} and {seen[seed]} both have seed={seed}: the same scenes would "
                       "count twice; expected evaluations of distinct seeds")
    seen[seed] = name


def pool(runs: Sequence[dict], env, *, names: Sequence[str] = (), bootstrap: int = 1000,
         stages=None) -> dict:
  """One results dict (table, progress, progress_by_kind, per-run counts) over every episode
  of `runs` (results.json dicts of `harness.evaluate`). The instruction kinds are read off
  the env's goal tables; the breakdowns need every episode's "reached" stages and are left
  out ({}) when a run predates them."""
  names = list(names) or [f"run {i}" for i in range(len(runs))]
  check_poolable(runs, names)
  splits = list(runs[0]["episodes"])
  kind_of = instruction_kinds(env, splits)
  stages = tuple(env.PROGRESS_STAGES if stages is None else stages)
  outcomes, kinds, progress = {}, {}, {}
  for split in splits:
    episodes = [e for run in runs for e in run["episodes"][split]]
    for e in episodes:
      if e["instruction"] not in kind_of[split]:
        raise ValueError(f"instruction {e['instruction']!r} is not in {type(env).__name__}'s "
                         f"{split!r} split; expected evaluations of this env")
    outcomes[split] = np.array([e["success"] for e in episodes], bool)
    kinds[split] = np.array([kind_of[split][e["instruction"]] for e in episodes], np.int32)
    if stages and all("reached" in e for e in episodes):
      progress[split] = np.array([[s in e["reached"] for s in stages] for e in episodes], bool)
  table = metrics.results_table(outcomes, kinds, bootstrap=bootstrap, kind_names=env.GOAL_KINDS)
  failures = metrics.failure_breakdowns(progress if len(progress) == len(splits) else {},
                                        kinds, stages, env.GOAL_KINDS)
  settings = {k: v for k, v in runs[0]["settings"].items() if k not in FREE_SETTINGS}
  return {"table": metrics.table_json(table), "settings": settings,
          "runs": [{"name": n, "seed": r["settings"].get("seed"),
                    "episodes": {s: len(r["episodes"][s]) for s in splits},
                    "successes": {s: sum(e["success"] for e in r["episodes"][s]) for s in splits}}
                   for n, r in zip(names, runs)],
          "markdown_table": metrics.table_markdown(table), **failures}


def write(pooled: dict, out_dir: str, title: str = "Pooled evaluation") -> None:
  """OUT/results.json and OUT/report.md of `pool`'s result, atomically."""
  os.makedirs(out_dir, exist_ok=True)
  data = {k: v for k, v in pooled.items() if not k.endswith("markdown")}
  atomic.write_json(os.path.join(out_dir, harness.RESULTS_FILE), data, allow_nan=False)
  splits = list(pooled["runs"][0]["episodes"]) if pooled["runs"] else []
  lines = [f"# {title}", "", pooled["markdown_table"], pooled["breakdown_markdown"],
           "## Runs", "", "| run | seed | " + " | ".join(f"{s} solved" for s in splits) + " |",
           "|---|---|" + "---|" * len(splits)]
  for r in pooled["runs"]:
    lines.append(f"| {r['name']} | {r['seed']} | " + " | ".join(
        f"{r['successes'][s]} / {r['episodes'][s]}" for s in splits) + " |")
  lines += ["", "## Settings", ""] + [f"- {k}: `{v}`" for k, v in pooled["settings"].items()]
  atomic.write_bytes(os.path.join(out_dir, harness.REPORT_FILE), ("\n".join(lines) + "\n").encode())
