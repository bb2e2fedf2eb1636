"""Task-completion statistics: mean +- standard error, split x kind tables (paper Table 1).

Success rates are reported in percent with the binomial standard error
sqrt(p (1 - p) / n) over episodes, and optionally a bootstrap standard error
(the standard deviation of the mean over resamples of the episodes).
"""
from __future__ import annotations

import dataclasses
import math
from typing import Optional

import numpy as np

SPLITS = ("seen", "novel")
KINDS = ("place", "relation")


@dataclasses.dataclass(frozen=True)
class Rate:
  """A success rate over episodes.

  Attributes:
    successes: number of successful episodes.
    episodes: number of episodes.
    mean: successes / episodes in percent (nan when episodes == 0).
    stderr: binomial standard error in percent.
    bootstrap_stderr: bootstrap standard error in percent (None if not computed).
  """
  successes: int
  episodes: int
  mean: float
  stderr: float
  bootstrap_stderr: Optional[float] = None

  def __str__(self) -> str:
    if not self.episodes:
      return "n/a"
    return f"{self.mean:.1f} ± {self.stderr:.1f}"

  def to_json(self) -> dict:
    """Dict of the fields, nan written as None (strict JSON)."""
    fix = lambda v: None if isinstance(v, float) and math.isnan(v) else v
    return {k: fix(v) for k, v in dataclasses.asdict(self).items()}


def binomial_stderr(successes: int, episodes: int) -> float:
  """sqrt(p (1 - p) / n) for p = successes / n (as a fraction); nan for n = 0."""
  if episodes == 0:
    return float("nan")
  p = successes / episodes
  return math.sqrt(p * (1.0 - p) / episodes)


def bootstrap_stderr(outcomes: np.ndarray, num_resamples: int = 1000, seed: int = 0) -> float:
  """Std of the resampled mean of 0/1 outcomes (fraction); nan for no outcomes."""
  outcomes = np.asarray(outcomes, np.float64).reshape(-1)
  if outcomes.size == 0:
    return float("nan")
  rng = np.random.default_rng(seed)
  idx = rng.integers(0, outcomes.size, size=(num_resamples, outcomes.size))
  return float(outcomes[idx].mean(axis=1).std())


def success_rate(outcomes, *, bootstrap: int = 0, seed: int = 0) -> Rate:
  """Rate of a boolean vector of episode outcomes (percent)."""
  outcomes = np.asarray(outcomes, bool).reshape(-1)
  n, k = int(outcomes.size), int(outcomes.sum())
  mean = 100.0 * k / n if n else float("nan")
  boot = 100.0 * bootstrap_stderr(outcomes, bootstrap, seed) if bootstrap and n else None
  return Rate(k, n, mean, 100.0 * binomial_stderr(k, n), boot)


def results_table(outcomes: dict, kinds: dict, *, bootstrap: int = 0,
                  kind_names=KINDS) -> dict:
  """{split: {kind: Rate, "all": Rate}} from per-split outcomes and kinds.

  Args:
    outcomes: {split: bool[N]} episode successes.
    kinds: {split: int[N]} instruction kind of each episode (an index into `kind_names`).
    bootstrap: resamples for the bootstrap s.e. (0: off).
    kind_names: the env's `GOAL_KINDS` (paint_place: place, relation); an env of the one
      kind "all" gets the "all" column only.
  """
  kind_names = tuple(kind_names)
  table = {}
  for split, succ in outcomes.items():
    succ = np.asarray(succ, bool)
    kind = np.asarray(kinds[split])
    if kind.shape != succ.shape:
      raise ValueError(f"split {split!r}: kinds shape {kind.shape} != outcomes shape {succ.shape}")
    row = {name: success_rate(succ[kind == i], bootstrap=bootstrap)
           for i, name in enumerate(kind_names) if name != "all"}
    row["all"] = success_rate(succ, bootstrap=bootstrap)
    table[split] = row
  return table


def table_markdown(table: dict, title: str = "Task completion (%)") -> str:
  """Markdown rendering of `results_table` (rows: splits, columns: kinds)."""
  cols = list(next(iter(table.values()))) if table else ["all"]
  lines = [f"**{title}** (mean ± binomial s.e. over episodes; n = episodes)", "",
           "| split | " + " | ".join(cols) + " |", "|---|" + "---|" * len(cols)]
  for split, row in table.items():
    cells = [f"{row[c]} (n={row[c].episodes})" for c in cols]
    lines.append(f"| {split} | " + " | ".join(cells) + " |")
  return "\n".join(lines) + "\n"


def table_json(table: dict) -> dict:
  """JSON-ready form of `results_table`."""
  return {split: {k: r.to_json() for k, r in row.items()} for split, row in table.items()}


def progress_breakdown(progress: dict, stages) -> dict:
  """{split: {stage: Rate}}: episodes that reached each task stage (failure breakdown).

  progress: {split: bool[N, K]} flags per episode (K = len(stages)), e.g. the
  env's grasped -> dipped -> painted -> regrasped -> placed -> success.
  """
  stages = tuple(stages)
  out = {}
  for split, flags in progress.items():
    flags = np.asarray(flags, bool)
    if flags.ndim != 2 or flags.shape[1] != len(stages):
      raise ValueError(f"split {split!r}: progress shape {flags.shape}; expected [N, "
                       f"{len(stages)}] for stages {stages}")
    out[split] = {s: success_rate(flags[:, i]) for i, s in enumerate(stages)}
  return out


def progress_by_kind(progress: dict, kinds: dict, stages, kind_names=KINDS) -> dict:
  """{split: {kind: {stage: Rate}}}: `progress_breakdown` within each instruction kind.

  progress: {split: bool[N, K]} flags per episode; kinds: {split: int[N]} the index into
  `kind_names` of each episode's instruction (as for `results_table`). A kind with no
  episodes in a split gets Rates of 0 episodes. An env of the one kind "all" gets {}.
  """
  kind_names = tuple(k for k in kind_names if k != "all")
  if not kind_names:
    return {}
  out = {}
  for split, flags in progress.items():
    flags = np.asarray(flags, bool)
    kind = np.asarray(kinds[split])
    if kind.shape != flags.shape[:1]:
      raise ValueError(f"split {split!r}: kinds shape {kind.shape}; expected "
                       f"({flags.shape[0]},), one per episode of the progress flags")
    out[split] = progress_breakdown({k: flags[kind == i] for i, k in enumerate(kind_names)},
                                    stages)
  return out


def kind_rows(breakdown: dict, by_kind: dict) -> dict:
  """{row: {stage: Rate}} for `breakdown_markdown`: each split's row, then one row
  "<split> <kind>" per kind of `progress_by_kind`."""
  rows = {}
  for split, row in breakdown.items():
    rows[split] = row
    for kind, krow in by_kind.get(split, {}).items():
      rows[f"{split} {kind}"] = krow
  return rows


def breakdown_markdown(breakdown: dict, title: str = "Failure breakdown (% of episodes "
                       "that reached each stage at some step; the task table counts success "
                       "at the episode's end)") -> str:
  """Markdown rendering of `progress_breakdown` (rows: splits, columns: stages in order)."""
  if not breakdown:
    return ""
  stages = list(next(iter(breakdown.values())))
  lines = [f"**{title}**", "", "| split | " + " | ".join(stages) + " |",
           "|---|" + "---|" * len(stages)]
  for split, row in breakdown.items():
    lines.append(f"| {split} | " + " | ".join(
        f"{row[s].mean:.1f}" if row[s].episodes else "n/a" for s in stages) + " |")
  return "\n".join(lines) + "\n"


def breakdown_json(breakdown: dict) -> dict:
  """JSON-ready form of `progress_breakdown`."""
  return {split: {k: r.to_json() for k, r in row.items()} for split, row in breakdown.items()}


def by_kind_json(by_kind: dict) -> dict:
  """JSON-ready form of `progress_by_kind`."""
  return {split: breakdown_json(row) for split, row in by_kind.items()}


def failure_breakdowns(progress: dict, kinds: dict, stages, kind_names=KINDS) -> dict:
  """The failure breakdown of an evaluation: {"progress": per split, "progress_by_kind": per
  split and kind (both JSON-ready), "breakdown_markdown": one table of both}; all empty when
  `progress` ({split: bool[N, K]}) is."""
  if not progress:
    return {"progress": {}, "progress_by_kind": {}, "breakdown_markdown": ""}
  breakdown = progress_breakdown(progress, stages)
  by_kind = progress_by_kind(progress, kinds, stages, kind_names)
  return {"progress": breakdown_json(breakdown), "progress_by_kind": by_kind_json(by_kind),
          "breakdown_markdown": breakdown_markdown(kind_rows(breakdown, by_kind))}
