"""`experiments.benchmark oracle`: rows per task, batches resumed from the progress file,
the same episodes at any batch size, clear errors."""
import json
import os

import pytest

from experiments import benchmark
from experiments.benchmarks import oracle


def test_rows_per_task_and_resume(tiny_tasks, tmp_path, capsys):
  prog = str(tmp_path / "prog")
  benchmark.main(["oracle", "--task", "tiny_turn", "--episodes", "5", "--batch", "2",
                  "--progress", prog, "--json", str(tmp_path / "rows.jsonl")])
  row = json.loads(open(tmp_path / "rows.jsonl").read())
  assert (row["task"], row["episodes"], row["solved"], row["success"]) == ("tiny_turn", 5, 5, 1.0)
  lines = [json.loads(x) for x in open(os.path.join(prog, "tiny_turn.jsonl"))]
  assert [r["start"] for r in lines] == [0, 2, 4] and [len(r["ok"]) for r in lines] == [2, 2, 1]
  # a finished batch is read back, not run again: mark episode 0 failed by hand
  lines[0]["ok"][0] = False
  with open(os.path.join(prog, "tiny_turn.jsonl"), "w") as f:
    f.writelines(json.dumps(r) + "\n" for r in lines)
  again = oracle.task_success("tiny_turn", 5, 2, progress=os.path.join(prog, "tiny_turn.jsonl"))
  assert again["solved"] == 4 and again["success"] == 0.8
  # the same episodes in one batch of 5
  assert oracle.task_success("tiny_turn", 5, 5)["solved"] == 5


def test_unknown_tasks_and_bad_counts_are_errors(tiny_tasks):
  with pytest.raises(ValueError, match=r"not registered environments: \['nope'\]"):
    benchmark.main(["oracle", "--task", "tiny_turn,nope"])
  with pytest.raises(ValueError, match="--episodes 0 --batch 2: expected >= 1 each"):
    benchmark.main(["oracle", "--task", "tiny_turn", "--episodes", "0", "--batch", "2"])
