"""A tiny end-to-end main job: data -> planner, TSR, IDM (2 updates each) -> eval -> report,
then the evaluation CLI on the same workdir."""
import json
import os

import pytest

from experiments import evaluate, reproduce

# The environment and generator batch of tests/eval/test_oracle_harness.py (shared compilations);
# the three models train in parallel processes (the "gpu" config's path).
TINY = ["--config." + s for s in (
    "resolution=24x32", "env_config.num_blocks=3", "env_config.num_bowls=2",
    "data.episodes=8", "data.batch=4",
    "planner.train.num_steps=2", "tsr.train.num_steps=2", "idm.train.num_steps=2",
    "planner.data.holdout=2", "eval.episodes=2", "eval.batch=2", "eval.num_steps=2",
    "eval.tsr_num_steps=2", "eval.videos=1", "parallel_train=true")]


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
  wd = str(tmp_path_factory.mktemp("reproduce"))
  path = reproduce.run(wd, "quick", TINY)
  assert path == os.path.join(wd, reproduce.REPORT_MD)
  return wd


@pytest.mark.slow
def test_main_job_writes_report(workdir):
  with open(os.path.join(workdir, reproduce.REPORT_JSON)) as f:
    rep = json.load(f)
  table = rep["results"]["table"]
  assert set(table) == {"seen", "novel"}
  for split in table.values():
    assert split["all"]["episodes"] == 2
    assert split["place"]["episodes"] + split["relation"]["episodes"] == 2
  assert rep["stages"]["planner"]["steps"] == 2 and rep["stages"]["idm"]["steps"] == 2
  assert rep["stages"]["data"]["episodes"] == 8
  assert 0.0 <= rep["stages"]["data"]["oracle_success_rate"] <= 1.0
  md = open(os.path.join(workdir, reproduce.REPORT_MD)).read()
  assert "| seen |" in md and "| novel |" in md and "eval_unipi/seen_00.gif" in md
  assert os.path.getsize(os.path.join(workdir, "eval_unipi", "novel_00.gif")) > 0
  settings = rep["results"]["settings"]
  assert settings["horizon"] == 20 and settings["plan_actions"] == 20
  # the evaluation was compiled beside the training. Whether the eval stage then loads it
  # from the cache is not asserted: run alone (or from the CLI) it does, but inside the
  # full parallel suite the pytest worker's evaluation missed the cache (cause not found).
  assert rep["stages"]["eval_compile"]["compiled"] is True
  assert rep["stages"]["eval_compile"]["seconds"] > 0
  assert "eval_compile_s_saved_by_cache" in rep


@pytest.mark.slow
def test_precompiled_evaluation_is_the_evaluated_program(workdir):
  # the program compiled from parameter shapes (eval_compile, before any checkpoint)
  # lowers to the same module as the one evaluated with the restored parameters,
  # so the evaluation finds it in the persistent cache
  from unipi_jax.eval import policies
  options, args = reproduce.eval_setup(reproduce.load_config("quick", TINY))
  shapes_only = policies.lower_workdir(workdir, options, abstract=True, **args).as_text()
  restored = policies.lower_workdir(workdir, options, abstract=False, **args).as_text()
  assert shapes_only == restored
  other = dict(args, batch_size=args["batch_size"] + 1)
  assert policies.lower_workdir(workdir, options, abstract=True, **other).as_text() != shapes_only
  # so is the closed-loop program (eval_compile compiles it after the open-loop one)
  assert reproduce.closed_loop_setup(reproduce.load_config("quick", TINY)) is None
  closed = reproduce.load_config("quick", TINY + ["--config.eval.closed_replan_every=5",
                                                  "--config.eval.closed_episodes=3"])
  c_options, c_args = reproduce.closed_loop_setup(closed)
  assert c_options.execution.replan_every == 5 and c_args["episodes"] == 3
  closed_text = policies.lower_workdir(workdir, c_options, abstract=True, **c_args).as_text()
  assert closed_text == policies.lower_workdir(workdir, c_options, abstract=False,
                                               **c_args).as_text()
  assert closed_text != shapes_only
  # warm-started replans (eval.replan_t_start): their own program, lowered alike
  warm = reproduce.load_config("quick", TINY + ["--config.eval.closed_replan_every=5",
                                                "--config.eval.replan_t_start=0.5"])
  w_options, w_args = reproduce.closed_loop_setup(warm)
  assert w_options.execution.replan_t_start == 0.5
  warm_text = policies.lower_workdir(workdir, w_options, abstract=True, **w_args).as_text()
  assert warm_text == policies.lower_workdir(workdir, w_options, abstract=False,
                                             **w_args).as_text()
  assert warm_text != policies.lower_workdir(workdir, c_options, abstract=True, **w_args).as_text()


@pytest.mark.slow
def test_idm_oracle_policy_lowers_from_the_workdir(workdir):
  # the inverse dynamics on the oracle's video, restored from DIR/idm (executed in
  # tests/eval/test_oracle_harness.py with a label-returning IDM)
  from unipi_jax.eval import policies
  args = dict(policy="idm_oracle", episodes=2, batch_size=2)
  shapes_only = policies.lower_workdir(workdir, abstract=True, **args).as_text()
  assert shapes_only == policies.lower_workdir(workdir, abstract=False, **args).as_text()
  with pytest.raises(ValueError, match="exceeds episode_length"):
    policies.lower_workdir(workdir, policies.Options(num_actions=21), **args)
  with pytest.raises(ValueError, match="expected one of"):
    policies.lower_workdir(workdir, policy="idm", episodes=2)


@pytest.mark.slow
def test_choice_rung_on_the_workdir(workdir):
  """The ladder's choice rung end to end (plans for every alternative, then the evaluation's
  own episodes, classified by the alternative their plan visited), on 2 scenes."""
  from unipi_jax.eval import ladder
  from unipi_jax.planning import ExecutionConfig, SampleConfig
  row = ladder.rung_choice(workdir, episodes=2, batch_size=2, splits=("seen",),
                           coarse_sampling=SampleConfig(1.0, "ddim", 2),
                           tsr_sampling=SampleConfig(0.0, "ddim", 2))
  m = row["metrics"]["seen"]
  assert m["scenes"] == 2 and m["chance"] == 0.5    # 2 bowls: two alternatives a scene
  assert 0.0 <= m["own"] <= 1.0 and 2 <= m["plans"] <= 4
  e = m["executed"]
  assert e["followed"]["episodes"] + e["not_followed"]["episodes"] == 2
  assert 0.0 <= e["success"] <= 1.0
  with open(os.path.join(workdir, "ladder", "choice.json")) as f:
    assert json.load(f)["line"].startswith("plans visit the bowl the instruction names")
  with pytest.raises(ValueError, match="replan_every=5: the choice rung"):
    ladder.rung_choice(workdir, episodes=2, batch_size=2, splits=("seen",),
                       execution=ExecutionConfig(replan_every=5))


@pytest.mark.slow
def test_evaluate_cli_on_the_workdir(workdir, capsys):
  out = os.path.join(workdir, "eval_cli")
  results = evaluate.main(["--workdir", workdir, "--episodes", "2", "--batch", "2",
                           "--num_steps", "2", "--tsr_num_steps", "2", "--splits", "novel",
                           "--videos", "0", "--out", out])
  assert results["table"]["novel"]["all"]["episodes"] == 2
  assert "| novel |" in capsys.readouterr().out
  assert os.path.exists(os.path.join(out, "results.json"))


@pytest.mark.slow
def test_export_round_trips_the_workdir_weights(workdir, tmp_path):
  # the shipped-weights path: EMA parameters in bf16, read back by the same loader as a run
  import jax
  import numpy as np
  from experiments import export_pretrained
  from unipi_jax.eval import load_trained, pretrained
  out = str(tmp_path / "pretrained")
  summary = export_pretrained.main(["--workdir", workdir, "--out", out, "--commit", "abc",
                                    "--card", "cpu"])
  assert summary["planner"]["step"] == 2 and summary["total_bytes"] > 0
  prov = json.load(open(os.path.join(out, pretrained.PROVENANCE_FILE)))
  assert prov["commit"] == "abc" and prov["models"]["idm"]["step"] == 2
  frame = (24, 32, 3)
  for kind in pretrained.MODELS:
    run = load_trained(os.path.join(workdir, kind), frame_shape=frame)
    shipped = load_trained(os.path.join(out, kind), frame_shape=frame)
    assert shipped.step == run.step and shipped.config.kind == run.config.kind
    for a, b in zip(jax.tree.leaves(run.params), jax.tree.leaves(shipped.params)):
      np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=1e-2, atol=1e-2)
  assert os.path.exists(os.path.join(out, "results.md"))
  with pytest.raises(ValueError, match="over --max_total_mb"):
    export_pretrained.main(["--workdir", workdir, "--out", str(tmp_path / "big"),
                            "--max_total_mb", "0.001"])
  # one run alone (an IDM fine-tune): the shipped folder layout of that model
  alone = str(tmp_path / "idm_alone")
  m = export_pretrained.main(["--model_run", os.path.join(workdir, "idm"), "--out", alone])
  assert m["step"] == 2 and m["bytes"] > 0
  one = load_trained(alone, frame_shape=frame)
  for a, b in zip(jax.tree.leaves(load_trained(os.path.join(out, "idm"), frame_shape=frame).params),
                  jax.tree.leaves(one.params)):
    np.testing.assert_array_equal(np.asarray(b), np.asarray(a))   # the same bf16 values
  with pytest.raises(ValueError, match="exactly one of --workdir"):
    export_pretrained.main(["--workdir", workdir, "--model_run", alone, "--out", alone])
  with pytest.raises(FileNotFoundError, match="--model_run .* has no config.json"):
    export_pretrained.main(["--model_run", str(tmp_path), "--out", alone])


def test_unknown_setting_is_rejected():
  with pytest.raises(ValueError, match="unknown config key 'eval.nope'"):
    reproduce.load_config("quick", ["--config.eval.nope=1"])
  with pytest.raises(ValueError, match="expected one of"):
    reproduce.load_config("large")
  with pytest.raises(ValueError, match="unknown config key 'idm.bogus'"):
    reproduce.load_config("quick", ["--config.idm.bogus=1"])
  c = reproduce.load_config("quick", ["--config.idm.optim.lr=0.01"])
  t = reproduce.training_config(c, "idm", "/data")
  assert (t.idm.frame_gap, t.idm.action_offset, t.optim.lr, t.data.dir) == (4, 3, 0.01, "/data")


def test_data_process_gets_its_xla_flags(tmp_path, monkeypatch):
  import subprocess
  envs = {}

  class FakeProcess:
    def __init__(self, cmd, stdout, stderr, env, preexec_fn=None):
      envs[cmd[cmd.index("--stage") + 1]] = env

    def poll(self):
      return 0

  monkeypatch.setattr(subprocess, "Popen", FakeProcess)
  monkeypatch.setenv("XLA_FLAGS", "--xla_dump_to=/tmp/x")
  monkeypatch.delenv("XLA_PYTHON_CLIENT_MEM_FRACTION", raising=False)
  for kind in ("data", "idm"):
    reproduce._record(str(tmp_path), kind, {"kind": kind})
  out = reproduce.run_stage_processes(str(tmp_path), "gpu", [], ["data", "idm"])
  assert envs["data"]["XLA_FLAGS"] == "--xla_dump_to=/tmp/x --xla_gpu_autotune_level=0"
  assert envs["idm"]["XLA_FLAGS"] == "--xla_dump_to=/tmp/x"
  assert envs["data"]["XLA_PYTHON_CLIENT_PREALLOCATE"] == "false"
  # two processes at once, equal shares: each may take 0.45 of the accelerator's memory
  assert envs["data"]["XLA_PYTHON_CLIENT_MEM_FRACTION"] == envs["idm"]["XLA_PYTHON_CLIENT_MEM_FRACTION"] == "0.450"
  assert out == {"data": {"kind": "data"}, "idm": {"kind": "idm"}}
  with pytest.raises(ValueError, match="needs parallel_train=true"):
    reproduce.run(str(tmp_path / "w"), "quick",
                  ["--config.data.xla_flags=--xla_gpu_autotune_level=0"])
  assert not os.path.exists(tmp_path / "w")


def test_stage_processes_share_the_cache_or_none(tmp_path, monkeypatch):
  """Each stage process uses this process's compilation cache, and none when it has none
  (--no_compile_cache): a program compiled ahead is handed over only through a cache."""
  import subprocess

  import jax
  started = {}

  class FakeProcess:
    def __init__(self, cmd, stdout, stderr, env, preexec_fn=None):
      started[len(started)] = (cmd, env.get("JAX_COMPILATION_CACHE_DIR"))

  monkeypatch.setattr(subprocess, "Popen", FakeProcess)
  monkeypatch.delenv("JAX_COMPILATION_CACHE_DIR", raising=False)
  c = reproduce.load_config("gpu")
  cache = jax.config.jax_compilation_cache_dir
  reproduce.start_stage_process(c, str(tmp_path), "gpu", [], "planner")[1].close()
  try:
    jax.config.update("jax_compilation_cache_dir", None)
    reproduce.start_stage_process(c, str(tmp_path), "gpu", [], "planner")[1].close()
  finally:
    jax.config.update("jax_compilation_cache_dir", cache)
  (cmd0, env0), (cmd1, env1) = started[0], started[1]
  assert env0 == os.path.abspath(cache) and "--no_compile_cache" not in cmd0
  assert env1 is None and "--no_compile_cache" in cmd1


def test_memory_fractions_split_by_need():
  # planner 4 + tsr 2.5 + idm 1 + eval_compile 2.5 = 10 shares of 0.9
  f = reproduce.memory_fractions(["planner", "tsr", "idm", "eval_compile"])
  assert f["planner"] == pytest.approx(0.36)
  assert f["tsr"] == f["eval_compile"] == pytest.approx(0.225)
  assert f["idm"] == pytest.approx(0.09)
  assert sum(f.values()) == pytest.approx(0.9)
  assert reproduce.memory_fractions(["planner"]) == {}


def test_importing_the_package_leaves_the_accelerator_alone():
  """No module makes a device array at import: the orchestrating process would take the memory."""
  import subprocess
  import sys
  code = ("import experiments.reproduce, experiments.evaluate, experiments.train\n"
          "from jax._src import xla_bridge as xb\n"
          "import os\n"
          "assert os.environ['XLA_PYTHON_CLIENT_PREALLOCATE'] == 'false'\n"
          "assert not xb._backends, 'a backend was initialised at import'\n")
  env = dict(os.environ)
  env.pop("XLA_PYTHON_CLIENT_PREALLOCATE", None)
  repo = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
  r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                     check=False, cwd=repo)
  assert r.returncode == 0, r.stderr[-2000:]


def test_gpu_config_trains_past_its_warmup():
  c = reproduce.load_config("gpu")
  for kind in ("planner", "tsr", "idm"):
    t = reproduce.training_config(c, kind, "/data")
    # the first GPU run's warm-up spanned the whole run; now it ends within the first third
    # (the TSR: 100 of 300 updates)
    assert t.optim.warmup_steps <= t.train.num_steps // 3, kind
    assert t.optim.ema_warmup, kind


def test_failed_stage_terminates_optional_ones(tmp_path, monkeypatch):
  import subprocess
  calls = []

  class FakeProcess:
    def __init__(self, cmd, stdout, stderr, env, preexec_fn=None):
      self.kind, self.code = cmd[cmd.index("--stage") + 1], None
      if self.kind == "idm":
        self.code = 1                         # fails at once
      calls.append(self)

    def poll(self):
      return self.code

    def terminate(self):
      self.code = -15

  monkeypatch.setattr(subprocess, "Popen", FakeProcess)
  with pytest.raises(RuntimeError, match=r"stage\(s\) \['idm'\] failed"):
    reproduce.run_stage_processes(str(tmp_path), "gpu", [], ["idm", "eval_compile"],
                                  optional=("eval_compile",))
  assert [p.code for p in calls] == [1, -15]
  # an optional failure alone is reported, not raised, and left out of the results
  calls.clear()
  reproduce._record(str(tmp_path), "idm", {"kind": "idm"})
  monkeypatch.setattr(FakeProcess, "poll", lambda self: 1 if self.kind == "eval_compile" else 0)
  out = reproduce.run_stage_processes(str(tmp_path), "gpu", [], ["idm", "eval_compile"],
                                      optional=("eval_compile",))
  assert out == {"idm": {"kind": "idm"}}


@pytest.mark.slow
def test_training_programs_compiled_beside_the_data_stage_are_those_trained(workdir):
  # train_compile ran beside the data process, on the demos as predicted before they existed;
  # the programs it compiled into the cache are the ones the training runs lowered on the demos
  from unipi_jax.eval import workdir as workdir_lib
  from unipi_jax.training import inputs as inputs_lib, loop
  c = reproduce.load_config("quick", TINY)
  assert reproduce.compile_order(c) == ["planner", "idm", "tsr"]   # the planner first
  with open(workdir_lib.stage_record(workdir, reproduce.TRAIN_COMPILE)) as f:
    chain = json.load(f)
  assert chain["order"] == ["planner", "idm", "tsr"] and chain["total_s"] > 0
  for kind in chain["order"]:
    with open(workdir_lib.stage_record(workdir, kind + reproduce.COMPILE_SUFFIX)) as f:
      assert json.load(f)["seconds"] > 0
  # the evaluation programs were compiled by the same process, after the training programs
  assert not os.path.exists(os.path.join(workdir, "eval_compile.log"))
  assert os.path.exists(os.path.join(workdir, reproduce.TRAIN_COMPILE + ".log"))
  # the trainers waited for their programs: no compile process runs now, so none waits
  assert reproduce.wait_for_compiled(workdir, "planner", timeout_s=1)      # its record is there
  os.remove(workdir_lib.stage_record(workdir, "tsr" + reproduce.COMPILE_SUFFIX))
  t0 = reproduce.time.perf_counter()
  assert not reproduce.wait_for_compiled(workdir, "tsr", timeout_s=30)
  assert reproduce.time.perf_counter() - t0 < 5
  predicted = reproduce.predicted_data(c)
  data_dir = os.path.join(workdir, workdir_lib.DATA)
  real, stride = inputs_lib.read_episodes(reproduce.training_config(c, "planner", data_dir))
  assert stride == 1 and list(real["instruction"]) == list(predicted["instruction"])
  for k in ("frames", "actions"):
    assert (real[k].shape, real[k].dtype) == (predicted[k].shape, predicted[k].dtype), k
  for kind in ("planner", "tsr", "idm"):
    config = reproduce.training_config(c, kind, data_dir)
    ahead, trained = loop.lower_programs(config, predicted), loop.lower_programs(config)
    for name in ("init", "step"):
      assert ahead[name].as_text() == trained[name].as_text(), (kind, name)
  # one demo fewer is another program
  fewer = {k: v[:-1] for k, v in predicted.items()}
  config = reproduce.training_config(c, "planner", data_dir)
  assert loop.lower_programs(config, fewer)["step"].as_text() != ahead["step"].as_text()
  for kind in ("planner", "idm"):   # the training records say what the cache saved them
    with open(workdir_lib.stage_record(workdir, kind)) as f:
      assert json.load(f)["compile_s_saved_by_cache"] >= 0.0
