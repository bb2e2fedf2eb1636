"""`experiments.benchmark data`: a row per task at a frame stride, the mixed rate of several
tasks (the harmonic mean, by hand), clear errors before any compile."""
import json

import pytest

from experiments import benchmark
from experiments.benchmarks import data


def test_rows_per_task_and_the_mixed_rate(tiny_tasks, tmp_path):
  out = tmp_path / "rows.jsonl"
  # the programs of test_mixed's and test_multitask's datasets (batch 3 at 12x16): cached
  benchmark.main(["data", "--task", "tiny_turn,tiny_spin", "--resolution", "12x16", "--batch", "3",
                  "--reps", "1", "--frame_stride", "1", "--json", str(out)])
  rows = [json.loads(x) for x in open(out)]
  assert [r["task"] for r in rows] == ["tiny_turn", "tiny_spin", "mixed (2 tasks)"]
  for r in rows[:2]:
    assert r["batch"] == 3 and r["frame_stride"] == 1 and r["oracle_success"] == 1.0
    assert r["frames_per_s"] == pytest.approx(r["episodes_per_s"] * (r["steps"] + 1))
  a, b = rows[0]["episodes_per_s"], rows[1]["episodes_per_s"]
  assert rows[2]["episodes_per_s"] == pytest.approx(2 / (1 / a + 1 / b))


def test_mixed_rate_by_hand():
  # one episode of each task: 1 s + 1/3 s for 2 episodes -> 1.5 episodes/s
  assert data.mixed_rate([1.0, 3.0]) == pytest.approx(1.5)
  assert data.mixed_rate([4.0]) == pytest.approx(4.0)
  with pytest.raises(ValueError, match=r"rates \[1.0, 0.0\]; expected positive"):
    data.mixed_rate([1.0, 0.0])


def test_bad_input_is_an_error_before_any_compile(tiny_tasks):
  with pytest.raises(ValueError, match="--frame_stride 0; expected >= 1"):
    benchmark.main(["data", "--task", "tiny_turn", "--frame_stride", "0"])
  with pytest.raises(ValueError, match=r"not registered environments: \['nope'\]"):
    benchmark.main(["data", "--task", "tiny_turn,nope", "--tiny"])


def test_programs_compiled_at_once_and_each_row_printed_as_measured(tiny_tasks, capsys, tmp_path):
  out = tmp_path / "rows.jsonl"
  # the program of the test above (cached); a tiny task is not built in, so it compiles in a
  # thread of this process (compile_batch_fns)
  benchmark.main(["data", "--task", "tiny_spin", "--resolution", "12x16", "--batch", "3",
                  "--reps", "1", "--compile_processes", "1", "--json", str(out)])
  rows = [json.loads(x) for x in open(out)]
  err = capsys.readouterr().err
  assert "[data] batch 3: 1 program(s) compiled at once in " in err
  printed = [json.loads(line[len("[data] "):]) for line in err.splitlines()
             if line.startswith("[data] {")]
  assert [r["task"] for r in rows] == ["tiny_spin"] and printed == rows
  assert rows[0]["compile_s"] > 0 and rows[0]["oracle_success"] == 1.0
  with pytest.raises(ValueError, match="--compile_processes 2 with --collect carry; expected"):
    benchmark.main(["data", "--task", "tiny_turn", "--compile_processes", "2", "--collect", "carry"])
