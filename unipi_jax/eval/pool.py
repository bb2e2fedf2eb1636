"""Pooling evaluations: one table from several `harness.evaluate` runs of the same policy.

A CPU evaluates 16 scenes per split in about 10 minutes; a table worth reading needs
more. Each run (`experiments.evaluate --seed S`) draws its own scenes, so runs of
distinct seeds and identical settings pool into one table over all their episodes:
the success table (split x kind, mean +- binomial and bootstrap s.e.), the failure
breakdown per split and per kind, and the count per run. Runs whose settings differ
in anything but the seed (and the stored plans of a "plans" run), the batch size and
the backend are refused, naming the key, and so is a seed given twice (the same
scenes counted twice).

`paired` compares two sides (policies or settings) on the same scenes, seed by seed and
episode by episode: each side's successes, the episodes only one side solved, and the
exact sign test of those (`experiments.compare_results`).
"""
from __future__ import annotations

import math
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
  check_distinct_seeds(runs, names, ": the same scenes would count twice; expected evaluations "
                       "of distinct seeds")


def check_distinct_seeds(runs: Sequence[dict], names: Sequence[str], why: str) -> None:
  """ValueError naming the two runs that share a seed (`why` ends the message)."""
  seen = {}
  for run, name in zip(runs, names):
    seed = run["settings"].get("seed")
    if seed in seen:
      raise ValueError(f"{name} and {seen[seed]} both have seed={seed}{why}")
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


def sign_test(a_only: int, b_only: int) -> float:
  """Exact two-sided sign test (McNemar's, exact) of the discordant pairs: the probability,
  were either side equally likely to win each, of a split at least this uneven."""
  n = a_only + b_only
  if n == 0:
    return 1.0
  tail = sum(math.comb(n, i) for i in range(min(a_only, b_only) + 1))
  return min(1.0, 2.0 * tail / 2 ** n)


def paired(runs_a: Sequence[dict], runs_b: Sequence[dict], env, *, names_a: Sequence[str] = (),
           names_b: Sequence[str] = ()) -> dict:
  """Two policies (or settings) on the same scenes, episode by episode.

  `runs_a` and `runs_b` are results.json dicts of `harness.evaluate`, each side runs of
  distinct seeds; they pair by seed, and the paired runs must hold the same splits and the
  same instructions in the same order (the same scenes). Per split and instruction kind
  (and "all"): the episodes, each side's successes, the episodes only A or only B solved,
  and the exact sign test of those (`sign_test`). ValueError naming the run otherwise."""
  names_a = list(names_a) or [f"A run {i}" for i in range(len(runs_a))]
  names_b = list(names_b) or [f"B run {i}" for i in range(len(runs_b))]
  if not runs_a or not runs_b:
    raise ValueError("paired: each side needs at least one evaluation")
  for side, names in ((runs_a, names_a), (runs_b, names_b)):
    check_distinct_seeds(side, names, "; expected one evaluation a seed on each side")
  by_seed = {r["settings"].get("seed"): (r, n) for r, n in zip(runs_b, names_b)}
  seeds_a = [r["settings"].get("seed") for r in runs_a]
  if sorted(map(str, seeds_a)) != sorted(map(str, by_seed)):
    raise ValueError(f"paired: A has seeds {sorted(map(str, seeds_a))}, B "
                     f"{sorted(map(str, by_seed))}; expected the same scenes on both sides")
  splits = list(runs_a[0]["episodes"])
  kind_of = instruction_kinds(env, splits)
  counts = {}
  for run, name in zip(runs_a, names_a):
    other, other_name = by_seed[run["settings"].get("seed")]
    if list(run["episodes"]) != splits or list(other["episodes"]) != splits:
      raise ValueError(f"{name} / {other_name}: splits {list(run['episodes'])} and "
                       f"{list(other['episodes'])}; expected {splits} on both")
    for split in splits:
      ea, eb = run["episodes"][split], other["episodes"][split]
      if [e["instruction"] for e in ea] != [e["instruction"] for e in eb]:
        raise ValueError(f"{name} / {other_name}: the {split!r} episodes' instructions differ; "
                         "expected the same scenes (same seed, episodes and env)")
      for x, y in zip(ea, eb):
        if x["instruction"] not in kind_of[split]:
          raise ValueError(f"instruction {x['instruction']!r} is not in {type(env).__name__}'s "
                           f"{split!r} split; expected evaluations of this env")
        kind = env.GOAL_KINDS[kind_of[split][x["instruction"]]]
        for key in ((split, kind), (split, "all")):
          c = counts.setdefault(key, [0, 0, 0, 0, 0])
          c[0] += 1
          c[1] += bool(x["success"])
          c[2] += bool(y["success"])
          c[3] += bool(x["success"]) and not y["success"]
          c[4] += bool(y["success"]) and not x["success"]
  table = {}
  for (split, kind), (n, sa, sb, oa, ob) in counts.items():
    table.setdefault(split, {})[kind] = {
        "episodes": n, "a_successes": sa, "b_successes": sb, "a_only": oa, "b_only": ob,
        "a_mean": 100.0 * sa / n, "b_mean": 100.0 * sb / n, "sign_test_p": sign_test(oa, ob)}
  lines = ["| cell | n | A solved | B solved | only A | only B | sign test p |",
           "|---|---|---|---|---|---|---|"]
  for split in splits:
    kinds = [k for k in env.GOAL_KINDS if k in table[split]] + ["all"]
    for kind in kinds:
      r = table[split][kind]
      label = split if kind == "all" else f"{split} {kind}"
      lines.append(f"| {label} | {r['episodes']} | {r['a_successes']} ({r['a_mean']:.1f}%) | "
                   f"{r['b_successes']} ({r['b_mean']:.1f}%) | {r['a_only']} | {r['b_only']} | "
                   f"{r['sign_test_p']:.3f} |")
  return {"table": table, "a": names_a, "b": names_b, "markdown_table": "\n".join(lines)}
