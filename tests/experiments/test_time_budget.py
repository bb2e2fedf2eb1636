"""The main job's time budget: training stops at the deadline, the evaluation is skipped, and the
rerun continues (stage functions replaced by fakes that record what they were asked)."""
import time

import pytest

from experiments import reproduce
from unipi_jax.eval import workdir


@pytest.fixture
def fake_stages(monkeypatch):
  calls = {"train": [], "eval": 0}
  steps = {"planner": 0, "tsr": 0, "idm": 0}

  def stage_data(c, workdir, overwrite=False):
    return reproduce._record(workdir, "data", {"dir": workdir, "episodes": 1,
                                               "oracle_success_rate": 1.0})

  def stage_train(c, workdir, kind, deadline=None, overwrite=False, train_until=None):
    calls["train"].append((kind, deadline))
    calls.setdefault("until", []).append(train_until)
    total = int(c[kind]["train"]["num_steps"])
    # with a deadline each command gets through 5 updates; without one, all of them
    steps[kind] = min(total, steps[kind] + 5) if deadline else total
    return reproduce._record(workdir, kind, {"dir": workdir, "steps": steps[kind], "num_steps": total,
                                             "complete": steps[kind] >= total})

  def stage_eval(c, workdir):
    calls["eval"] += 1
    raise RuntimeError("stop here: the evaluation was reached")

  monkeypatch.setattr(reproduce, "stage_data", stage_data)
  monkeypatch.setattr(reproduce, "stage_train", stage_train)
  monkeypatch.setattr(reproduce, "stage_eval", stage_eval)
  return calls


def test_budget_pauses_training_and_the_rerun_continues(tmp_path, fake_stages):
  sets = ["--config.planner.train.num_steps=10", "--config.tsr.train.num_steps=5",
          "--config.idm.train.num_steps=5"]
  t0 = time.time()
  assert reproduce.run(str(tmp_path), "quick", sets, time_budget=600.0) is None
  kinds = [k for k, _ in fake_stages["train"]]
  assert kinds == ["planner", "tsr", "idm"] and fake_stages["eval"] == 0
  c = reproduce.load_config("quick")
  deadline = fake_stages["train"][0][1]
  assert t0 + 600.0 - c.eval_reserve_s <= deadline <= time.time() + 600.0 - c.eval_reserve_s
  # no evaluation after the deadline without --evaluate_paused: unfinished models train on
  # to the budget's end less the margin
  until = fake_stages["until"][0]
  assert until - deadline == pytest.approx(c.eval_reserve_s - reproduce.TRAIN_ON_MARGIN_S, abs=1e-6)
  with pytest.raises(RuntimeError, match="evaluation was reached"):  # planner finishes now
    reproduce.run(str(tmp_path), "quick", sets, time_budget=600.0)
  assert fake_stages["eval"] == 1
  with pytest.raises(ValueError, match="time_budget=-1"):
    reproduce.run(str(tmp_path), "quick", sets, time_budget=-1)


def test_evaluate_paused_evaluates_what_training_reached(tmp_path, fake_stages):
  sets = ["--config.planner.train.num_steps=10", "--config.tsr.train.num_steps=5",
          "--config.idm.train.num_steps=5"]
  with pytest.raises(RuntimeError, match="evaluation was reached"):
    reproduce.run(str(tmp_path), "quick", sets, time_budget=600.0, evaluate_paused=True)
  assert fake_stages["eval"] == 1
  assert fake_stages["until"] == [None, None, None]   # it evaluates: training stops at the deadline
  planner = reproduce.json.load(open(workdir.stage_record(str(tmp_path), "planner")))
  assert planner == {"dir": str(tmp_path), "steps": 5, "num_steps": 10, "complete": False}


def test_the_config_budget_applies_when_no_flag_names_one(tmp_path, fake_stages):
  sets = ["--config.planner.train.num_steps=10", "--config.tsr.train.num_steps=5",
          "--config.idm.train.num_steps=5", "--config.time_budget_s=600"]
  t0 = time.time()
  assert reproduce.run(str(tmp_path / "a"), "quick", sets) is None   # paused by the budget
  deadline = fake_stages["train"][0][1]
  assert t0 + 600.0 - 120.0 <= deadline <= time.time() + 600.0 - 120.0
  # the config's evaluate_paused evaluates what the budget left; a flag of 0 means no budget
  with pytest.raises(RuntimeError, match="evaluation was reached"):
    reproduce.run(str(tmp_path / "b"), "quick", sets + ["--config.evaluate_paused=True"])
  assert fake_stages["train"][-1][1] is not None and fake_stages["eval"] == 1
  fake_stages["train"].clear()
  with pytest.raises(RuntimeError, match="evaluation was reached"):
    reproduce.run(str(tmp_path / "c"), "quick", sets, time_budget=0.0)
  assert [d for _, d in fake_stages["train"]] == [None, None, None]
  with pytest.raises(ValueError, match="time_budget=-5"):
    reproduce.run(str(tmp_path / "d"), "quick", ["--config.time_budget_s=-5"])


def test_the_gpu_config_is_the_ten_minute_run():
  c = reproduce.load_config("gpu")
  assert c.time_budget_s <= 600 and c.evaluate_paused
  assert c.time_budget_s - c.eval_reserve_s > 0.7 * c.time_budget_s   # most of it trains
  assert c.idm.model.overrides.dtype == "bfloat16"
  for name in ("gpu_long", "cliport_gpu"):   # these resume command after command
    assert not reproduce.load_config(name).evaluate_paused
  assert reproduce.load_config("gpu_more").idm.model.overrides.dtype is None


def test_programs_compile_ahead_only_into_a_persistent_cache(tmp_path, monkeypatch):
  """The train_compile and eval_compile processes hand their programs to the trainers and the
  evaluation through the persistent cache: without one every program would compile twice, so
  then they do not start."""
  import jax
  started, ran = [], []

  class Proc:
    def wait(self, timeout=None):
      return 0

  class Log:
    def close(self):
      pass

  def start(c, workdir, name, overrides, kind, fraction=None, deadline=None, overwrite=False,
            train_until=None):
    started.append(kind)
    return Proc(), Log()

  def run_procs(workdir, name, overrides, kinds, optional=(), deadline=None, overwrite=False,
                memory_total=0.9, train_until=None):
    ran.append(tuple(kinds))
    return {k: {"dir": workdir, "steps": 1, "num_steps": 1, "complete": True, "episodes": 1,
                "oracle_success_rate": 1.0} for k in kinds}

  def stage_eval(c, workdir):
    raise RuntimeError("stop here: the evaluation was reached")

  monkeypatch.setattr(reproduce, "start_stage_process", start)
  monkeypatch.setattr(reproduce, "run_stage_processes", run_procs)
  monkeypatch.setattr(reproduce, "stop_processes", lambda procs: None)
  monkeypatch.setattr(reproduce, "stage_eval", stage_eval)
  sets = ["--config.parallel_train=True", "--config.train_precompile=True",
          "--config.eval.precompile=True"]
  assert jax.config.jax_compilation_cache_dir   # tests/conftest.py sets one
  with pytest.raises(RuntimeError, match="evaluation was reached"):
    reproduce.run(str(tmp_path / "cached"), "quick", sets)
  assert started == ["train_compile"]
  assert ran == [("data",), ("planner", "tsr", "idm")]   # eval_compile runs in train_compile
  cache = jax.config.jax_compilation_cache_dir
  started.clear(), ran.clear()
  try:
    jax.config.update("jax_compilation_cache_dir", None)
    assert reproduce.compile_order(reproduce.load_config("gpu")) == []
    with pytest.raises(RuntimeError, match="evaluation was reached"):
      reproduce.run(str(tmp_path / "uncached"), "quick", sets)
  finally:
    jax.config.update("jax_compilation_cache_dir", cache)
  assert started == [] and ran == [("data",), ("planner", "tsr", "idm")]
  assert reproduce.compile_order(reproduce.load_config("gpu")) == ["planner", "idm", "tsr"]
