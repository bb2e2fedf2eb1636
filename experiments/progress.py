"""How success grows with training time: one point per main-job command on a workdir.

  python -m experiments.progress --workdir runs/gpu --add --wall_s 552 --card "NVIDIA H100"
  python -m experiments.progress --workdir runs/gpu

`--add` appends the workdir's current report (report.json: the table, the
updates each model reached) to DIR/progress.json with the command's wall time
and card; `experiments/gpu_job.sh` does this after every command. Without
`--add` (and after it) DIR/progress.md (a table: GPU minutes so far, updates,
success per cell ± s.e.) and DIR/progress.png (success against GPU minutes,
one line per cell: Place seen, Relation seen, Place novel, Relation novel) are
written. A report that did not change since the last point (a command that only
trained, or found the run complete) adds no point.
"""
import argparse
import json
import os

from unipi_jax import atomic
from unipi_jax.eval import charts

PROGRESS_JSON, PROGRESS_MD, PROGRESS_PNG = "progress.json", "progress.md", "progress.png"
CELLS = (("seen", "place"), ("seen", "relation"), ("novel", "place"), ("novel", "relation"))


def load(workdir):
  """{"total_s": GPU seconds of every command so far, "points": [evaluated points]}."""
  path = os.path.join(workdir, PROGRESS_JSON)
  if not os.path.exists(path):
    return {"total_s": 0.0, "points": []}
  with open(path) as f:
    log = json.load(f)
  if not isinstance(log, dict) or not isinstance(log.get("points"), list):
    raise ValueError(f"{path} is not a progress log (expected {{'total_s', 'points'}})")
  return log


def point_of_report(report, wall_s, card):
  """A progress point from a report.json dict (see experiments.reproduce.write_report)."""
  results = report.get("results") or {}
  if "table" not in results:
    raise ValueError("report.json has no results table; run the evaluation first")
  stages = report.get("stages") or {}
  closed = (results.get("closed_loop") or {}).get("table")
  return {"wall_s": float(wall_s), "card": card, "config": report.get("config_name"),
          "updates": {k: stages[k]["steps"] for k in ("planner", "tsr", "idm") if k in stages},
          "open_loop": results["table"], "closed_loop": closed}


def add(workdir, wall_s, card):
  """Adds this command's wall time to the total and, when its report is new (other updates
  or another table than the last point's), a point at that total; returns the log."""
  if wall_s < 0:
    raise ValueError(f"--wall_s={wall_s}; expected seconds >= 0")
  log = load(workdir)
  log["total_s"] = float(log["total_s"]) + float(wall_s)
  report_path = os.path.join(workdir, "report.json")
  if os.path.exists(report_path):
    with open(report_path) as f:
      new = point_of_report(json.load(f), wall_s, card)
    last = log["points"][-1] if log["points"] else None
    if not (last and last["updates"] == new["updates"] and last["open_loop"] == new["open_loop"]):
      new["cumulative_s"] = log["total_s"]
      log["points"].append(new)
  atomic.write_json(os.path.join(workdir, PROGRESS_JSON), log, allow_nan=False)
  return log


def _cell(table, split, kind):
  cell = (table or {}).get(split, {}).get(kind) or {}
  return cell if cell.get("mean") is not None else None


def markdown(points):
  """The progress table: one row per evaluated point."""
  head = ("| GPU min | planner / TSR / IDM updates | " + " | ".join(
      f"{k.capitalize()} {s}" for s, k in CELLS) + " |")
  lines = [head, "|---" * (len(CELLS) + 2) + "|"]
  for p in points:
    u = p["updates"]
    cells = []
    for s, k in CELLS:
      c = _cell(p["open_loop"], s, k)
      cells.append(f"{c['mean']:.1f} +- {c['stderr']:.1f}" if c else "-")
    ups = " / ".join(str(u.get(k, "-")) for k in ("planner", "tsr", "idm"))
    lines.append(f"| {p['cumulative_s'] / 60:.1f} | {ups} | " + " | ".join(cells) + " |")
  return "\n".join(lines)


def write(workdir):
  """Writes DIR/progress.md and DIR/progress.png from DIR/progress.json; returns the md path."""
  points = load(workdir)["points"]
  if not points:
    raise ValueError(f"{os.path.join(workdir, PROGRESS_JSON)} holds no evaluated point yet")
  x = [0.0] + [p["cumulative_s"] / 60 for p in points]
  series = {}
  for s, k in CELLS:
    vals = [_cell(p["open_loop"], s, k) for p in points]
    series[f"{k} {s}"] = [0.0] + [v["mean"] / 100 if v else 0.0 for v in vals]
  charts.write_line_chart(os.path.join(workdir, PROGRESS_PNG), x, series)
  legend = ", ".join(f"{name} ({c})" for name, c in zip(
      series, ("blue", "orange", "green", "red")))
  md = ("# Success against GPU time (open loop, % +- s.e.)\n\n" + markdown(points) + "\n\n"
        f"![success against GPU minutes; 0 at 0 min, then one point per evaluated command]"
        f"({PROGRESS_PNG})\n\nLines: {legend}. Cards: "
        + ", ".join(sorted({str(p.get('card')) for p in points})) + ".\n")
  path = os.path.join(workdir, PROGRESS_MD)
  atomic.write_bytes(path, md.encode())
  return path


def main(argv=None):
  p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  p.add_argument("--workdir", required=True)
  p.add_argument("--add", action="store_true", help="append this command's point first")
  p.add_argument("--wall_s", type=float, default=0.0, help="with --add: the command's wall time")
  p.add_argument("--card", default="", help="with --add: the accelerator it ran on")
  a = p.parse_args(argv)
  if not os.path.isdir(a.workdir):
    raise ValueError(f"--workdir {a.workdir!r} is not a directory")
  if a.add:
    add(a.workdir, a.wall_s, a.card)
  print(write(a.workdir))


if __name__ == "__main__":
  from experiments.cli import run_main
  run_main(main)
