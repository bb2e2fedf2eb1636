"""Table 2 end to end on the smallest configs: cliport_quick on two tiny training tasks and one
held-out task (tests/conftest.py); one baseline row and the UniPi row (a multi-task main job)
train on the mixed dataset and run through the per-task harness; rows resume; errors are clear."""
import json
import os

import pytest

from experiments import reproduce, tables

TINY2 = ["--config." + s for s in (
    "env=tiny_turn,tiny_spin", "eval.tasks=tiny_turn_test",
    "data.episodes=8", "data.batch=4",
    "planner.train.num_steps=2", "tsr.train.num_steps=2", "idm.train.num_steps=4",
    "idm.train.batch_size=16", "planner.data.holdout=2", "idm.data.holdout=2",
    "eval.episodes=2", "eval.batch=2", "eval.num_steps=2",
    "eval.tsr_num_steps=2", "eval.videos=1")]


@pytest.fixture(scope="module")
def workdir(tiny_tasks, tmp_path_factory):
  wd = str(tmp_path_factory.mktemp("table2"))
  tables.run(wd, 2, "cliport_quick", rows="image_bc,unipi", overrides=TINY2)
  return wd


@pytest.mark.slow
def test_rows_train_on_the_mixed_data_and_report_per_test_task(workdir):
  rows = json.load(open(os.path.join(workdir, "table2.json")))
  assert list(rows) == ["image_bc", "unipi"]
  for row in rows.values():
    cell = row["tasks"]["tiny_turn_test"]
    assert cell["episodes"] == 2 and cell["stderr"] is not None
  assert rows["image_bc"]["updates"] == 4
  data = json.load(open(os.path.join(workdir, "data", "manifest.json")))
  assert data["config"]["tasks"] == ["tiny_turn", "tiny_spin"]
  assert "turn the arm left by 5 steps" in data["vocabulary"]     # the test task's words
  report = json.load(open(os.path.join(workdir, "table2", "unipi", reproduce.REPORT_JSON)))
  assert list(report["results"]["tasks"]) == ["tiny_turn_test"]
  assert report["stages"]["data"]["tasks"]["tiny_spin"]["oracle_success_rate"] == 1.0
  md = open(os.path.join(workdir, "table2.md")).read()
  assert "| model | tiny_turn_test |" in md and "| UniPi, paper | - |" in md
  assert "| Image + Transformer BC, ours | " in md
  assert os.path.getsize(os.path.join(workdir, "table2.png")) > 0


@pytest.mark.slow
def test_finished_rows_are_reused(workdir):
  row_json = os.path.join(workdir, "table2", "image_bc", tables.ROW_JSON)
  before = open(row_json).read()
  tables.run(workdir, 2, "cliport_quick", rows="image_bc", overrides=TINY2)
  assert open(row_json).read() == before


def test_table2_markdown_puts_the_papers_numbers_beside_ours():
  cell = {"mean": 50.0, "stderr": 25.0, "episodes": 4}
  rows = {"unipi": {"tasks": {"put-block-in-bowl-seen-colors": cell}}, "diffuser": None}
  tasks = ("put-block-in-bowl-seen-colors", "packing-unseen-google-objects-group",
           "packing-boxes-pairs-unseen-colors")
  md = tables.table2_markdown(rows, tasks)
  assert "| UniPi, paper | 51.6 | 75.5 | 45.7 |" in md
  assert "| UniPi, ours | 50.0 +- 25.0 (n=4) | - | - |" in md
  assert "| Diffuser, paper | 14.8 | 15.9 | 10.5 |" in md
  assert md.splitlines()[0].startswith("| model | Place Bowl (`put-block-in-bowl-seen-colors`) |")


def test_bad_table2_requests_are_errors(tiny_tasks, tmp_path):
  with pytest.raises(ValueError, match="Table 2 needs a multi-task config"):
    tables.run(str(tmp_path), 2, "quick")
  with pytest.raises(ValueError, match="Tables 1 and 3 a single-task one"):
    tables.run(str(tmp_path), 1, "cliport_quick")
  with pytest.raises(ValueError, match=r"1 of 12 task\(s\) are not registered.*\['nope'\]"):
    tables.run(str(tmp_path), 2, "cliport_quick", overrides=["--config.env=cliport_train,nope"])
  with pytest.raises(ValueError, match="eval.ladder='replay'"):
    tables.run(str(tmp_path), 2, "cliport_quick", overrides=TINY2 + ["--config.eval.ladder=replay"])
  with pytest.raises(ValueError, match="--rows gail: not rows of table 2"):
    tables.run(str(tmp_path), 2, "cliport_quick", rows="gail")
  assert not os.listdir(tmp_path)


def test_cliport_gpu_compiles_its_programs_ahead():
  # the multi-task job compiles its training programs beside the data stage (on the mixed
  # dataset as predicted) and its evaluation's, one per test task, beside the training
  c = reproduce.load_config("cliport_gpu")
  assert c.parallel_train and c.eval.precompile and c.data.compile_processes == 11
  assert reproduce.load_config("cliport_quick").data.compile_processes == 0
  assert reproduce.compile_order(c) == ["planner", "idm", "tsr"]


@pytest.mark.slow
def test_programs_compiled_ahead_are_those_the_multitask_job_runs(workdir, tmp_path):
  from unipi_jax.eval import policies
  from unipi_jax.training import inputs as inputs_lib, loop
  row = os.path.join(workdir, "table2", "unipi")
  c = reproduce.load_config("cliport_quick", TINY2)
  # training: the mixed demos as predicted before they exist (the data dir then holds no
  # vocabulary yet) lower to the programs trained on the real demos
  predicted = reproduce.predicted_data(c)
  real, _ = inputs_lib.read_episodes(reproduce.training_config(c, "planner", f"{row}/data"))
  assert list(predicted["instruction"]) == [str(s) for s in real["instruction"]]
  for kind in ("planner", "idm"):
    ahead = loop.lower_programs(reproduce.training_config(c, kind, str(tmp_path)), predicted)
    trained = loop.lower_programs(reproduce.training_config(c, kind, f"{row}/data"))
    for name in ("init", "step"):
      assert ahead[name].as_text() == trained[name].as_text(), (kind, name)
  # evaluation: the per-task programs from parameter shapes are the evaluated ones
  options, args = reproduce.eval_setup(c)
  shapes = policies.lower_tasks(row, options, tasks=c.eval.tasks, abstract=True, **args)
  restored = policies.lower_tasks(row, options, tasks=c.eval.tasks, abstract=False, **args)
  assert list(shapes) == ["tiny_turn_test"]
  assert shapes["tiny_turn_test"].as_text() == restored["tiny_turn_test"].as_text()
  other = policies.lower_tasks(row, options, tasks=c.eval.tasks,
                               **dict(args, batch_size=args["batch_size"] + 1))
  assert other["tiny_turn_test"].as_text() != shapes["tiny_turn_test"].as_text()
  record = reproduce.stage_eval_compile(c, row, timeout_s=5)
  assert record["compiled"] is True and record["programs"] == 1
  with pytest.raises(ValueError, match="replays the demos"):
    policies.lower_tasks(row, options, tasks=c.eval.tasks, policy="replay")


@pytest.mark.slow
def test_a_multitask_row_evaluates_the_ceiling_and_the_closed_loop(workdir, tmp_path):
  """On a trained multi-task row: the IDM on the oracle's video of each test task (the
  executor's ceiling, policy idm_oracle), and UniPi replanning warm every 5 plan actions,
  both through `experiments.evaluate` (BUILD.md section 5 names these commands)."""
  from experiments import evaluate
  row = os.path.join(workdir, "table2", "unipi")
  ceiling = evaluate.main(["--workdir", row, "--policy", "idm_oracle", "--tasks", "tiny_turn_test",
                           "--episodes", "2", "--batch", "2", "--videos", "0",
                           "--out", str(tmp_path / "ceiling")])
  assert list(ceiling["tasks"]) == ["tiny_turn_test"]
  assert ceiling["tasks"]["tiny_turn_test"]["success"]["episodes"] == 2
  closed = evaluate.main(["--workdir", row, "--tasks", "tiny_turn_test", "--episodes", "2",
                          "--batch", "2", "--num_steps", "2", "--tsr_num_steps", "2",
                          "--replan_every", "5", "--replan_t_start", "0.5", "--videos", "0",
                          "--out", str(tmp_path / "closed")])
  cell = closed["tasks"]["tiny_turn_test"]
  assert cell["success"]["episodes"] == 2 and "replan_every=5" in cell["settings"]["execution"]


@pytest.mark.slow
def test_a_multitask_row_exports_and_its_weights_evaluate_as_the_row(workdir, tmp_path):
  """A multi-task main job exports like a single-task one (the data manifest keeps each
  task's env config and the frames' spec); its weights, at float32, evaluate on the test task
  as the row itself did."""
  from experiments import evaluate, export_pretrained
  from unipi_jax.eval import pretrained
  row = os.path.join(workdir, "table2", "unipi")
  out = str(tmp_path / "shipped")
  export_pretrained.main(["--workdir", row, "--out", out, "--dtype", "float32"])
  data = json.load(open(os.path.join(out, "data", "manifest.json")))
  assert sorted(data["tasks"]) == ["tiny_spin", "tiny_turn"]
  cfg = data["tasks"]["tiny_turn"]["env_config"]
  assert data["arrays"]["frames"]["shape"][1:] == [cfg["height"], cfg["width"], 3] == [24, 32, 3]
  report = json.load(open(os.path.join(row, reproduce.REPORT_JSON)))
  prov = json.load(open(os.path.join(out, pretrained.PROVENANCE_FILE)))
  cell = report["results"]["tasks"]["tiny_turn_test"]["success"]
  assert prov["tasks"] == {"tiny_turn_test": cell} and prov["eval"]["num_steps"] == 2
  seed = report["config"]["eval"]["seed"]
  again = evaluate.main(["--pretrained", out, "--tasks", "tiny_turn_test", "--episodes", "2",
                         "--batch", "2", "--seed", str(seed), "--videos", "0",
                         "--out", str(tmp_path / "eval")])
  assert again["tasks"]["tiny_turn_test"]["success"] == cell
  own = json.load(open(os.path.join(row, "eval_unipi", "results.json")))["tasks"]["tiny_turn_test"]
  assert again["tasks"]["tiny_turn_test"]["progress"] == own["progress"]
  assert again["tasks"]["tiny_turn_test"]["table"] == own["table"]
