"""Tables 1 and 3 end to end on a tiny config: every baseline trains (its loss falls) and runs
through the harness, a row resumes, the no-hierarchy ablation trains no TSR, errors are clear."""
import json
import math
import os

import pytest

from experiments import reproduce, tables
from experiments.configs import baselines as baseline_configs

# the tiny main job of tests/experiments/test_reproduce.py (shared compilations), with
# 30 updates for the transformers (the IDM's count) and 10 for the diffuser (the planner's)
TINY = ["--config." + s for s in (
    "resolution=24x32", "env_config.num_blocks=3", "env_config.num_bowls=2",
    "data.episodes=8", "data.batch=4",
    "planner.train.num_steps=10", "tsr.train.num_steps=2", "idm.train.num_steps=30",
    "idm.train.batch_size=16", "planner.data.holdout=2", "idm.data.holdout=2",
    "eval.episodes=2", "eval.batch=2", "eval.num_steps=2",
    "eval.tsr_num_steps=2", "eval.videos=1")]
# image_bc (image_tt's network with horizon 1) runs through the harness in test_table2.py, and
# its loss falls in tests/training/test_baselines.py; leaving it out here saves a row's compiles
ROWS = "state_bc,image_tt,diffuser"


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
  wd = str(tmp_path_factory.mktemp("tables"))
  tables.run(wd, 1, "quick", rows=ROWS, overrides=TINY)
  return wd


def _losses(run_dir):
  with open(os.path.join(run_dir, "metrics.jsonl")) as f:
    rows = [json.loads(line) for line in f]
  return [r["loss"] for r in rows if "loss" in r]


@pytest.mark.slow
def test_every_baseline_trains_and_runs_through_the_harness(workdir):
  with open(os.path.join(workdir, "table1.json")) as f:
    rows = json.load(f)
  assert list(rows) == ROWS.split(",")
  for name, row in rows.items():
    want = 10 if name == "diffuser" else 30
    assert row["updates"] == want
    cells = [row["table"][s][k]["episodes"] for s in ("seen", "novel") for k in ("place", "relation")]
    assert cells == [1, 1, 1, 1]                  # 2 scenes per split, one of each kind
    losses = _losses(os.path.join(workdir, "table1", name, "policy"))
    assert all(math.isfinite(l) for l in losses), losses
    if name != "diffuser":   # a diffusion loss over 10 updates is too noisy to order; its
      assert losses[-1] < 0.9 * losses[0], (name, losses)  # fall: tests/training/test_baselines
    res = json.load(open(os.path.join(row["results"], "results.json")))
    assert res["settings"]["baseline"] == name and res["settings"]["policy"] == "baseline"
  assert rows["image_tt"]["settings"]["train"]["bc"]["horizon"] == 8
  md = open(os.path.join(workdir, "table1.md")).read()
  assert "| Image + TT, paper | 17.4 +- 2.9 |" in md and "| Diffuser, ours |" in md
  assert os.path.getsize(os.path.join(workdir, "table1.png")) > 0


@pytest.mark.slow
def test_rows_resume_and_mismatched_rows_are_refused(workdir, capsys):
  row_json = os.path.join(workdir, "table1", "state_bc", tables.ROW_JSON)
  before = open(row_json).read()
  os.remove(os.path.join(workdir, "table1", "image_tt", tables.ROW_JSON))
  tables.run(workdir, 1, "quick", rows="state_bc,image_tt", overrides=TINY)
  assert open(row_json).read() == before     # finished: reused as it was
  again = json.load(open(os.path.join(workdir, "table1", "image_tt", tables.ROW_JSON)))
  assert again["updates"] == 30              # trained already: only evaluated again
  other = os.path.join(workdir, "table1", "diffuser")
  with open(os.path.join(other, tables.ROW_JSON)) as f:
    row = json.load(f)
  row["settings"]["row"] = "state_bc"
  with open(os.path.join(other, tables.ROW_JSON), "w") as f:
    json.dump(row, f)
  with pytest.raises(ValueError, match="holds row 'state_bc' of table 1"):
    tables.run(workdir, 1, "quick", rows="diffuser", overrides=TINY)


@pytest.mark.slow
def test_baseline_rows_train_at_once_as_they_train_one_by_one(workdir, tmp_path):
  """--parallel: each baseline row in a process of its own, on the module's demos; the same
  seeds give the same losses and the same table as the rows trained in this process."""
  wd = str(tmp_path)
  tables.run(wd, 1, "quick", rows="state_bc,image_tt", data=os.path.join(workdir, "data"),
             overrides=TINY, parallel=True)
  rows = json.load(open(os.path.join(wd, "table1.json")))
  alone = json.load(open(os.path.join(workdir, "table1.json")))
  assert list(rows) == ["state_bc", "image_tt"]
  for name, row in rows.items():
    assert row["updates"] == 30
    assert _losses(os.path.join(wd, "table1", name, "policy")) == _losses(
        os.path.join(workdir, "table1", name, "policy"))
    assert row["table"] == alone[name]["table"]
    assert "process exited" not in open(os.path.join(wd, "table1", f"{name}.log")).read()
  again = tables.run(wd, 1, "quick", rows="state_bc,image_tt", data=os.path.join(workdir, "data"),
                     overrides=TINY, parallel=True)   # finished: no process starts
  assert json.load(open(os.path.join(wd, "table1.json"))) == rows and again.endswith("table1.md")


@pytest.mark.slow
def test_a_paused_row_is_evaluated_where_it_is_and_continued(workdir, tmp_path, capsys):
  """--evaluate_paused: a baseline row the budget stopped early is evaluated and marked
  paused (not finished); the next command continues its training and evaluates it again."""
  wd, data = str(tmp_path), os.path.join(workdir, "data")
  tables.run(wd, 1, "quick", rows="state_bc", data=data, overrides=TINY, time_budget=1e-3,
             evaluate_paused=True)
  row = json.load(open(os.path.join(wd, "table1.json")))["state_bc"]
  updates = row["updates"]
  assert 0 < updates < 30 and row["paused"] == f"{updates}/30 updates"
  assert sum(row["table"][s][k]["episodes"] for s in ("seen", "novel")
             for k in ("place", "relation")) == 4
  assert f"| State + Transformer BC, ours (paused at {updates}/30 updates) |" in open(
      os.path.join(wd, "table1.md")).read()
  tables.run(wd, 1, "quick", rows="state_bc", data=data, overrides=TINY, evaluate_paused=True)
  row = json.load(open(os.path.join(wd, "table1.json")))["state_bc"]
  assert row["updates"] == 30 and "paused" not in row
  assert _losses(os.path.join(wd, "table1", "state_bc", "policy"))[-1] == _losses(
      os.path.join(workdir, "table1", "state_bc", "policy"))[-1]   # resumed, not restarted


def test_a_failed_row_process_names_its_log(tmp_path, monkeypatch):
  """Each row process gets its share of the accelerator's memory; one that fails (here every
  one, exit 3) is named by its log once all have ended, after the table of the other rows."""
  real, started = tables.subprocess.Popen, {}

  def popen(cmd, **kw):
    started[cmd[cmd.index("--rows") + 1]] = kw["env"]
    return real([tables.sys.executable, "-c", "import sys; sys.exit(3)"], **kw)

  monkeypatch.setattr(tables.subprocess, "Popen", popen)
  monkeypatch.setattr(tables.reproduce, "stage_data", lambda *a: None)
  monkeypatch.delenv("XLA_PYTHON_CLIENT_MEM_FRACTION", raising=False)
  with pytest.raises(RuntimeError, match=r"row process\(es\) failed; see .*table1/state_bc.log, "
                                         r".*table1/diffuser.log"):
    tables.run(str(tmp_path), 1, "quick", rows="state_bc,diffuser", parallel=True)
  md = open(os.path.join(str(tmp_path), "table1.md")).read()
  assert "| State + Transformer BC, ours | - | - | - | - |" in md
  assert sorted(started) == ["diffuser", "state_bc"]
  # 0.95 split 0.4 : 5
  assert [started[k]["XLA_PYTHON_CLIENT_MEM_FRACTION"] for k in ("state_bc", "diffuser")] == [
      "0.070", "0.880"]
  assert all(e["XLA_PYTHON_CLIENT_PREALLOCATE"] == "false" for e in started.values())


@pytest.mark.slow
def test_no_hierarchy_ablation_trains_no_tsr(tmp_path):
  wd = str(tmp_path)
  tables.run(wd, 3, "quick", rows="no_hierarchy", overrides=TINY + ["--config.planner.train.num_steps=2"])
  row_dir = os.path.join(wd, "table3", "no_hierarchy")
  assert not os.path.exists(os.path.join(row_dir, "tsr"))
  report = json.load(open(os.path.join(row_dir, "report.json")))
  assert "tsr" not in report["stages"] and report["config"]["planner"]["video"]["num_frames"] == 20
  assert report["device"] == "cpu"   # the accelerator that evaluated it, shown in the table
  res = json.load(open(os.path.join(row_dir, "eval_unipi", "results.json")))
  assert res["settings"]["tsr_sampling"] == "none" and res["settings"]["horizon"] == 20
  md = open(os.path.join(wd, "table3.md")).read()
  assert "| frame condition + consistency, no temporal hierarchy | 53.2 |" in md


@pytest.mark.slow
def test_frame_ablations_train_and_run_through_the_harness(tmp_path):
  """no_frame_condition: a main job whose planner and TSR never see the observed frame,
  evaluated by the harness. no_consistency differs from it by the override's value alone
  (the first frame only; its loss and network: tests/training/test_ablation_losses.py,
  tests/models/test_unet3d.py), so its row is checked to reach both models' configs."""
  wd = str(tmp_path)
  tables.run(wd, 3, "quick", rows="no_frame_condition",
             overrides=TINY + ["--config.planner.train.num_steps=2"])
  rows = json.load(open(os.path.join(wd, "table3.json")))
  report = json.load(open(os.path.join(wd, "table3", "no_frame_condition", "report.json")))
  for model in ("planner", "tsr"):
    assert report["config"][model]["model"]["overrides"]["frame_condition"] == "none"
  row = rows["no_frame_condition"]
  assert row["updates"]["planner"] == 2 and row["device"] == "cpu"
  assert sum(row["table"][s][k]["episodes"] for s in ("seen", "novel")
             for k in ("place", "relation")) == 4
  for name, want in (("no_frame_condition", "none"), ("no_consistency", "first_only")):
    _, overrides, _ = tables._main_job_row(wd, 3, name, "quick", TINY)
    c = reproduce.load_config("quick", overrides)
    assert [c[m].model.overrides.frame_condition for m in ("planner", "tsr")] == [want, want]


def test_unknown_rows_and_baselines_are_errors(tmp_path):
  with pytest.raises(ValueError, match="--rows gail: not rows of table 1"):
    tables.run(str(tmp_path), 1, "quick", rows="gail")
  with pytest.raises(ValueError, match="baseline 'gail'"):
    baseline_configs.get_config("gail,tiny")
  with pytest.raises(ValueError, match="variant 'huge'"):
    baseline_configs.get_config("image_bc,huge")
  with pytest.raises(FileNotFoundError, match="no report.json"):
    tables.run_main_job_row(str(tmp_path), 1, "unipi", "quick", unipi=str(tmp_path))
  assert not os.listdir(tmp_path)


def test_a_baseline_budget_within_the_eval_reserve_is_refused_unless_evaluated_paused(
    tmp_path, capsys):
  # quick: eval_reserve_s 120, so a baseline row given 100 s would stop training at its start
  with pytest.raises(ValueError, match=r"--time_budget 100 is within eval_reserve_s=120: the "
                                       r"baseline rows \['state_bc'\] stop training at their "
                                       r"start and are left paused, unevaluated"):
    tables.run(str(tmp_path / "w"), 1, "quick", rows="state_bc,unipi", time_budget=100)
  assert not os.path.exists(tmp_path / "w")          # refused before any data
  tables._check_baseline_budget(["state_bc"], 100, 120, evaluate_paused=True)
  assert "--evaluate_paused evaluates them where they are" in capsys.readouterr().out
  for picked, budget in ((["unipi"], 100), (["state_bc"], 121), (["state_bc"], 0)):
    tables._check_baseline_budget(picked, budget, 120, evaluate_paused=False)   # no error


def test_unipi_row_takes_a_continuation_on_the_same_scenes(tmp_path, monkeypatch):
  from experiments import reproduce
  monkeypatch.setattr(tables, "_report_fields", lambda report: {"table": report["table"]})
  unipi = tmp_path / "gpu"
  unipi.mkdir()

  def write(name, **eval_changes):
    c = reproduce.load_config(name)
    for k, v in eval_changes.items():
      c.eval[k] = v
    report = {"config_name": name, "config": json.loads(c.to_json()), "table": name}
    (unipi / reproduce.REPORT_JSON).write_text(json.dumps(report))

  for name in ("gpu", "gpu_long", "gpu_more"):
    write(name)
    assert tables.run_main_job_row(str(tmp_path), 1, "unipi", "gpu", unipi=str(unipi))["table"] == name
  write("quick")
  with pytest.raises(ValueError, match="config 'quick', not 'gpu'"):
    tables.run_main_job_row(str(tmp_path), 1, "unipi", "gpu", unipi=str(unipi))
  write("gpu_more", seed=7)
  with pytest.raises(ValueError, match="eval.seed=7; the rows of config 'gpu' use 100"):
    tables.run_main_job_row(str(tmp_path), 1, "unipi", "gpu", unipi=str(unipi))


def test_the_rows_share_one_compilation_cache(tmp_path, monkeypatch):
  """`experiments.tables` keeps compilations in WORKDIR/.jax_cache, as the main job does in its
  workdir: the train_compile process hands a row's programs to its trainers there, and programs
  two rows share (the IDM's, the evaluation's) compile once; --no_compile_cache leaves it off."""
  import jax
  seen = []
  monkeypatch.setattr(tables, "run", lambda *a, **k: seen.append(jax.config.jax_compilation_cache_dir))
  monkeypatch.delenv("JAX_COMPILATION_CACHE_DIR", raising=False)
  cache = jax.config.jax_compilation_cache_dir
  min_s = jax.config.jax_persistent_cache_min_compile_time_secs
  try:
    jax.config.update("jax_compilation_cache_dir", None)
    tables.main(["--table", "3", "--workdir", str(tmp_path), "--no_compile_cache"])
    tables.main(["--table", "3", "--workdir", str(tmp_path)])
    assert seen == [None, os.path.join(str(tmp_path), ".jax_cache")]
    monkeypatch.setenv("JAX_COMPILATION_CACHE_DIR", "/somewhere/else")   # named: kept
    jax.config.update("jax_compilation_cache_dir", "/somewhere/else")
    tables.main(["--table", "3", "--workdir", str(tmp_path)])
    assert seen[-1] == "/somewhere/else"
  finally:
    jax.config.update("jax_compilation_cache_dir", cache)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", min_s)


def test_a_paused_main_job_row_says_how_far_its_models_got():
  report = {"results": {"table": {}}, "stages": {
      "data": {"episodes": 8}, "idm": {"complete": True, "steps": 4000, "num_steps": 4000},
      "planner": {"complete": False, "steps": 2871, "num_steps": 8000}}}
  fields = tables._report_fields(report)
  assert fields == {"table": {}, "paused": "planner 2871/8000",
                    "updates": {"idm": 4000, "planner": 2871}}
  md = tables.table_markdown(1, {"unipi": fields})
  assert "| UniPi, ours (paused at planner 2871/8000) | - | - | - | - |" in md
  md = tables.table_markdown(3, {"unipi": fields, "no_hierarchy": None})
  assert "| UniPi (all three) (paused at planner 2871/8000) | 59.1 | - | 53.2 | - | 2871 |" in md
  assert "card" not in md   # no report named its accelerator
  del report["stages"]["planner"]
  assert tables._report_fields(report) == {"table": {}, "updates": {"idm": 4000}}
  report["device"] = "NVIDIA H100 80GB HBM3"
  md = tables.table_markdown(3, {"unipi": tables._report_fields(report), "no_hierarchy": None})
  assert "| planner updates | card |" in md and "| - | NVIDIA H100 80GB HBM3 |" in md
  assert "| frame condition + consistency, no temporal hierarchy | 53.2 | - | 39.4 | - | - | - |" in md
  assert "Note:" not in md


def test_table3_says_when_its_rows_were_not_trained_alike():
  """Rows of the same planner more than 10% apart in planner updates, or rows evaluated on
  different cards, get a note under Table 3; no_hierarchy's planner (twice the cost of an
  update) is left out of the updates check."""
  def row(planner, device=None):
    return {"table": {}, "updates": {"planner": planner, "idm": 4000},
            **({"device": device} if device else {})}

  alike = {"no_frame_condition": row(8000), "no_consistency": row(7400), "no_hierarchy": row(2407),
           "unipi": row(7700)}
  assert "Note:" not in tables.table_markdown(3, alike)
  unlike = dict(alike, no_consistency=row(7599), unipi=row(5157))
  md = tables.table_markdown(3, unlike)
  assert md.endswith("\n\nNote: rows of the same planner made different numbers of planner updates "
                     "(no_frame_condition 8000, no_consistency 7599, unipi 5157): they are not "
                     "compared at equal training.")
  md = tables.table_markdown(3, dict(alike, no_consistency=row(7400, "NVIDIA H200"),
                                     unipi=row(7700, "NVIDIA H100 80GB HBM3")))
  assert md.endswith("\n\nNote: the rows ran on different cards (no_consistency NVIDIA H200, unipi "
                     "NVIDIA H100 80GB HBM3).")
  assert "Note:" not in tables.table_markdown(3, dict(alike, unipi=None))


def _cell(successes, episodes):
  return {"successes": successes, "episodes": episodes, "mean": 100 * successes / episodes,
          "stderr": 1.0}


def test_report_only_writes_the_table_from_the_rows_the_workdir_holds(tmp_path, monkeypatch):
  """--report_only: rows recorded in the workdir (here one finished, one paused, as unpacked
  from other machines) make the table, a main-job row's fields read again from its report.json;
  a missing row is "-"; nothing trains, evaluates or compiles, and no data is made."""
  from experiments import reproduce

  def refuse(*a, **k):
    raise AssertionError("report_only ran something")

  monkeypatch.setattr(reproduce, "run", refuse)
  monkeypatch.setattr(reproduce, "stage_data", refuse)
  monkeypatch.setattr(tables, "train_and_evaluate", refuse)
  monkeypatch.setattr(tables, "_evaluate_row", refuse)
  wd = str(tmp_path)
  table = {"seen": {"place": _cell(5, 10), "relation": _cell(3, 10)},
           "novel": {"place": _cell(4, 10), "relation": _cell(2, 10)}}

  def record(name, planner_steps, device=None):
    overrides = tables.ABLATIONS[name]
    settings = tables._row_settings(3, name, "quick", reproduce.load_config("quick", overrides),
                                    {"overrides": list(overrides)})
    row_dir = tmp_path / "table3" / name
    row_dir.mkdir(parents=True)
    (row_dir / "row.json").write_text(json.dumps({"settings": settings, "table": table}))
    report = {"results": {"table": table}, "stages": {
        "planner": {"steps": planner_steps, "num_steps": 10, "complete": planner_steps == 10}}}
    if device:
      report["device"] = device
    (row_dir / "report.json").write_text(json.dumps(report))

  record("no_consistency", 10, device="NVIDIA H200")
  record("no_hierarchy", 7)
  path = tables.run(wd, 3, "quick", report_only=True)
  md = open(path).read()
  assert ("| frame condition, no consistency | 52.4 | 50.0 +- 1.0 (n=10) | 34.7 | "
          "30.0 +- 1.0 (n=10) | 10 | NVIDIA H200 |") in md
  assert ("| frame condition + consistency, no temporal hierarchy (paused at planner 7/10) | "
          "53.2 | 50.0 +- 1.0 (n=10) | 39.4 | 30.0 +- 1.0 (n=10) | 7 | - |") in md
  assert "| no frame condition | 13.2 | - | 12.4 | - | - | - |" in md
  assert json.load(open(os.path.join(wd, "table3.json")))["unipi"] is None
  assert sorted(os.listdir(wd)) == ["table3", "table3.json", "table3.md", "table3.png"]
  # a row of other settings in its folder is refused, as when the rows run
  (tmp_path / "table3" / "no_hierarchy" / "row.json").write_text(json.dumps(
      {"settings": {"table": 3, "row": "no_hierarchy", "config": "gpu"}}))
  with pytest.raises(ValueError, match="holds row 'no_hierarchy' of table 3 \\(config 'gpu'\\)"):
    tables.run(wd, 3, "quick", report_only=True)
  with pytest.raises(SystemExit):
    tables.main(["--table", "3", "--workdir", wd, "--report_only", "--time_budget", "5"])
