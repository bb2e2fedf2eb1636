"""Success against GPU time: points per command, totals, the table and the chart."""
import json
import os

import imageio.v2 as imageio
import numpy as np
import pytest

from experiments import progress
from unipi_jax.eval import charts


def _table(place_seen):
  cell = lambda m: {"mean": m, "stderr": 1.0, "episodes": 200}
  return {"seen": {"place": cell(place_seen), "relation": cell(10.0)},
          "novel": {"place": cell(20.0), "relation": cell(5.0)}}


def _report(workdir, planner_steps, place_seen):
  report = {"config_name": "gpu", "stages": {"planner": {"steps": planner_steps},
                                             "tsr": {"steps": 600}, "idm": {"steps": 6000}},
            "results": {"table": _table(place_seen)}}
  with open(os.path.join(workdir, "report.json"), "w") as f:
    json.dump(report, f)


def test_points_accumulate_gpu_time(tmp_path):
  w = str(tmp_path)
  progress.add(w, 60.0, "H100")                  # trained only: no report yet
  _report(w, 1000, 40.0)
  progress.add(w, 540.0, "H100")                 # first evaluated point at 10 min
  progress.add(w, 120.0, "H100")                 # the same report again: time only
  _report(w, 3000, 60.0)
  log = progress.add(w, 300.0, "H100")
  assert log["total_s"] == 1020.0
  assert [p["cumulative_s"] for p in log["points"]] == [600.0, 1020.0]
  assert [p["updates"]["planner"] for p in log["points"]] == [1000, 3000]
  md = open(progress.write(w)).read()
  assert "| 10.0 | 1000 / 600 / 6000 | 40.0 +- 1.0 | 10.0 +- 1.0 | 20.0 +- 1.0 | 5.0 +- 1.0 |" in md
  assert "| 17.0 | 3000 / 600 / 6000 | 60.0 +- 1.0 |" in md
  img = imageio.imread(os.path.join(w, progress.PROGRESS_PNG))
  assert img.shape[2] == 3 and (img == np.array(charts.COLOURS[0], np.uint8)).all(-1).any()


def test_errors_name_the_problem(tmp_path):
  w = str(tmp_path)
  with pytest.raises(ValueError, match="holds no evaluated point"):
    progress.write(w)
  with pytest.raises(ValueError, match="wall_s=-1"):
    progress.add(w, -1, "")
  with open(os.path.join(w, "report.json"), "w") as f:
    json.dump({"results": {}}, f)
  with pytest.raises(ValueError, match="no results table"):
    progress.add(w, 1.0, "")
  with open(os.path.join(w, progress.PROGRESS_JSON), "w") as f:
    json.dump([1, 2], f)
  with pytest.raises(ValueError, match="not a progress log"):
    progress.load(w)


def test_line_chart_draws_each_series_where_expected():
  img = charts.line_chart([0, 1, 2], {"a": [0.0, 0.5, 1.0], "b": [1.0, 1.0, 1.0]},
                          width=101, height=101, margin=10)
  blue, orange = np.array(charts.COLOURS[0]), np.array(charts.COLOURS[1])
  # series a at x = 1 (pixel 10 + 50) has y = 0.5 (pixel 10 + 50); b runs along the top (y = 10)
  assert (img[60, 60] == blue).all()
  assert (img[10, 35] == orange).all()
  with pytest.raises(ValueError, match="series 'a' has 2 values for 3"):
    charts.line_chart([0, 1, 2], {"a": [0.0, 1.0]})
