"""Command-line errors: one line naming the bad value, exit status 2, the traceback only with --debug."""
import json
import os
import subprocess
import sys

import pytest

from experiments import reproduce
from unipi_jax.training import checkpoint

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
IDM = os.path.join(REPO, "experiments", "configs", "idm.py")


def _run(*args, debug=False):
  cmd = [sys.executable, "-m", *args] + (["--debug"] if debug else [])
  env = dict(os.environ, JAX_PLATFORMS="cpu")
  return subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=300,
                        check=False)


def _one_line_error(out, *needles):
  assert out.returncode == 2, out.stderr[-2000:]
  lines = [l for l in out.stderr.splitlines() if "error:" in l]
  assert len(lines) == 1 and "Traceback" not in out.stderr, out.stderr[-2000:]
  for n in needles:
    assert n in lines[0], lines[0]
  return lines[0]


def test_evaluate_rejects_an_unknown_split_before_loading(tmp_path):
  # the workdir does not even exist: the split is checked first
  out = _run("experiments.evaluate", "--workdir", str(tmp_path / "none"), "--episodes", "1",
             "--splits", "seen,foo")
  _one_line_error(out, "--splits='seen,foo'", "['foo']", "seen,novel")
  out = _run("experiments.evaluate", "--workdir", str(tmp_path / "none"), "--episodes", "1",
             "--splits", "seen,foo", debug=True)
  assert out.returncode == 1 and "Traceback" in out.stderr and "ValueError" in out.stderr


def test_evaluate_rejects_a_suction_threshold_outside_0_1_before_loading(tmp_path):
  out = _run("experiments.evaluate", "--workdir", str(tmp_path / "none"), "--episodes", "1",
             "--suction_threshold", "1.5")
  _one_line_error(out, "--suction_threshold=1.5", "(0, 1)")


def test_the_suction_threshold_reaches_the_executor():
  from experiments import evaluate
  from unipi_jax.eval import policies
  a = evaluate.apply_defaults(evaluate.parse_args(
      ["--workdir", "w", "--episodes", "1", "--suction_threshold", "0.9"]))
  opts = policies.options_from_config(evaluate.eval_section(a))
  assert opts.execution.suction_threshold == 0.9
  e = evaluate.eval_section(a)
  e.suction_threshold = 0.0
  with pytest.raises(ValueError, match="suction_threshold=0.0"):
    policies.options_from_config(e)


def test_the_replan_noise_level_reaches_the_executor_and_needs_a_closed_loop():
  from experiments import evaluate
  from unipi_jax.eval import policies
  argv = ["--workdir", "w", "--episodes", "1", "--replan_t_start", "0.4"]
  a = evaluate.apply_defaults(evaluate.parse_args(argv + ["--replan_every", "5"]))
  evaluate.check_args(a)
  opts = policies.options_from_config(evaluate.eval_section(a))
  assert (opts.execution.replan_every, opts.execution.replan_t_start) == (5, 0.4)
  assert policies.options_from_config(evaluate.eval_section(evaluate.apply_defaults(
      evaluate.parse_args(argv[:4])))).execution.replan_t_start == 1.0     # the default
  with pytest.raises(ValueError, match="--replan_t_start=0.4 .* --replan_every K > 0"):
    evaluate.check_args(evaluate.apply_defaults(evaluate.parse_args(argv)))
  e = evaluate.eval_section(a)
  e.replan_t_start = 0.0
  with pytest.raises(ValueError, match="replan_t_start=0.0; expected a noise level in"):
    policies.options_from_config(e)


def test_the_shipped_suction_threshold_is_the_default_of_pretrained(tmp_path):
  from experiments import evaluate
  shipped = tmp_path / "shipped"
  os.makedirs(shipped)
  (shipped / "PROVENANCE.json").write_text(json.dumps({"eval": {"suction_threshold": 0.98,
                                                                  "num_steps": 16}}))
  a = evaluate.apply_defaults(evaluate.parse_args(["--pretrained", str(shipped)]))
  assert a.suction_threshold == 0.98 and a.num_steps == 16
  a = evaluate.apply_defaults(evaluate.parse_args(["--pretrained", str(shipped),
                                                   "--suction_threshold", "0.6"]))
  assert a.suction_threshold == 0.6                       # the flag wins
  a = evaluate.apply_defaults(evaluate.parse_args(["--workdir", "w", "--episodes", "1"]))
  assert a.suction_threshold == 0.5                       # a run of one's own: the executor's default


def test_the_shipped_cpu_profile_sets_the_steps_on_a_cpu_only(tmp_path, monkeypatch, capsys):
  from experiments import evaluate
  shipped = tmp_path / "shipped"
  os.makedirs(shipped)
  prov = {"eval": {"num_steps": 16, "tsr_num_steps": 8, "guidance_weight": 1.0},
          "eval_cpu": {"num_steps": 8, "tsr_num_steps": 4}}
  (shipped / "PROVENANCE.json").write_text(json.dumps(prov))
  a = evaluate.apply_defaults(evaluate.parse_args(["--pretrained", str(shipped)]))
  assert (a.num_steps, a.tsr_num_steps, a.guidance_weight) == (8, 4, 1.0)   # this is a CPU
  assert "--num_steps 8 (the shipped table's: 16)" in capsys.readouterr().out
  a = evaluate.apply_defaults(evaluate.parse_args(["--pretrained", str(shipped),
                                                   "--num_steps", "16"]))
  assert (a.num_steps, a.tsr_num_steps) == (16, 4)                           # the flag wins
  monkeypatch.setattr(evaluate.jax, "default_backend", lambda: "gpu")
  a = evaluate.apply_defaults(evaluate.parse_args(["--pretrained", str(shipped)]))
  assert (a.num_steps, a.tsr_num_steps) == (16, 8)                           # the table's
  monkeypatch.undo()
  prov["eval_cpu"] = {"num_steps": 8, "guidance_weight": 0.0}                # steps only
  (shipped / "PROVENANCE.json").write_text(json.dumps(prov))
  with pytest.raises(ValueError, match="PROVENANCE.json.*eval_cpu.*guidance_weight"):
    evaluate.apply_defaults(evaluate.parse_args(["--pretrained", str(shipped)]))
  for bad in (0, True, 8.0):                                                 # positive ints
    prov["eval_cpu"] = {"num_steps": bad}
    (shipped / "PROVENANCE.json").write_text(json.dumps(prov))
    with pytest.raises(ValueError, match="eval_cpu.*positive integer"):
      evaluate.apply_defaults(evaluate.parse_args(["--pretrained", str(shipped)]))


def test_train_batch_size_zero_and_changed_config(tmp_path):
  out = _run("experiments.train", f"--config={IDM}:tiny", f"--workdir={tmp_path / 'w'}",
             "--config.train.batch_size=0")
  _one_line_error(out, "train.batch_size=0", "expected an int >= 1")
  assert not os.path.exists(tmp_path / "w" / checkpoint.CONFIG_FILE)
  # a finished run with another learning rate: the train CLI (only) offers --overwrite
  from experiments.configs import idm
  work = tmp_path / "run"
  os.makedirs(work / "checkpoints" / "2")
  checkpoint.write_config(str(work), idm.get_config("tiny"))
  out = _run("experiments.train", f"--config={IDM}:tiny", f"--workdir={work}",
             "--config.optim.lr=0.5")
  _one_line_error(out, "optim.lr: 0.001 (workdir) != 0.5 (now)", "--overwrite")
  assert os.listdir(work / "checkpoints") == ["2"]


def test_reproduce_rejects_an_unknown_training_key_before_the_data_stage(tmp_path):
  out = _run("experiments.reproduce", "--workdir", str(tmp_path / "w"),
             "--config.planner.train.nonsense=1")
  _one_line_error(out, "planner.train.nonsense")
  assert not os.path.exists(tmp_path / "w" / "data")   # the data stage did not run
  with pytest.raises(ValueError, match=r"planner.train.batch_size=0"):
    reproduce.run(str(tmp_path / "w2"), "quick", ["--config.planner.train.batch_size=0"])
  with pytest.raises(ValueError, match=r"unknown config key 'env_config.nonsense'"):
    reproduce.run(str(tmp_path / "w2"), "quick", ["--config.env_config.nonsense=1"])
  assert not os.path.exists(tmp_path / "w2")


def test_generate_data_rejects_a_task_without_instructions(tmp_path):
  out = _run("experiments.generate_data", "--task", "blocks", "--episodes", "2", "--out",
             str(tmp_path / "d"))
  _one_line_error(out, "--task 'blocks'", "paint_place")
  assert not os.path.exists(tmp_path / "d")


def test_reproduce_rerun_after_completion_changes_nothing(tmp_path, capsys):
  c = reproduce.load_config("quick")
  report = {"config_name": "quick", "config": json.loads(c.to_json()), "seconds": {"total": 1.0}}
  (tmp_path / reproduce.REPORT_JSON).write_text(json.dumps(report))
  (tmp_path / reproduce.REPORT_MD).write_text("table")
  assert reproduce.run(str(tmp_path), "quick") == str(tmp_path / reproduce.REPORT_MD)
  assert json.loads((tmp_path / reproduce.REPORT_JSON).read_text()) == report
  assert sorted(os.listdir(tmp_path)) == [reproduce.REPORT_JSON, reproduce.REPORT_MD]
  assert "already holds the finished run" in capsys.readouterr().out
  # another setting is a different run: not "complete"
  other = reproduce.load_config("quick", ["--config.eval.episodes=2"])
  assert reproduce.completed_report(str(tmp_path), "quick", other) is None
  # a report of models the time budget paused (--evaluate_paused) is not finished: the same
  # command continues their training
  paused = dict(report, stages={"data": {"episodes": 16}, "idm": {"steps": 100, "complete": True},
                                "planner": {"steps": 7, "num_steps": 20, "complete": False}})
  (tmp_path / reproduce.REPORT_JSON).write_text(json.dumps(paused))
  assert reproduce.completed_report(str(tmp_path), "quick", c) is None
  paused["stages"]["planner"]["complete"] = True
  (tmp_path / reproduce.REPORT_JSON).write_text(json.dumps(paused))
  assert reproduce.completed_report(str(tmp_path), "quick", c) == str(tmp_path / reproduce.REPORT_MD)


def _gone(pid):
  try:
    with open(f"/proc/{pid}/status") as f:
      return "\nState:\tZ" in f.read()        # a zombie not yet reaped has exited
  except FileNotFoundError:
    return True


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")
def test_stage_process_dies_with_its_parent_killed_by_sigkill():
  import time
  script = ("import subprocess, sys, time; from experiments import reproduce; "
            "p = subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(120)'], "
            "preexec_fn=reproduce.die_with_parent); print('child', p.pid, flush=True); time.sleep(120)")
  parent = subprocess.Popen([sys.executable, "-c", script], cwd=REPO, stdout=subprocess.PIPE,
                            text=True)
  line = ""
  while not line.startswith("child "):
    line = parent.stdout.readline()
  child = int(line.split()[1])
  assert not _gone(child)
  parent.kill()
  parent.wait()
  t0 = time.time()
  while not _gone(child) and time.time() - t0 < 20:
    time.sleep(0.2)
  assert _gone(child)


def test_stop_processes_terminates_what_still_runs():
  p = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(120)"])
  q = subprocess.Popen([sys.executable, "-c", "pass"])
  q.wait()
  reproduce.stop_processes([p, q], grace_s=5)
  assert p.returncode == -15 and q.returncode == 0


def test_evaluate_keeps_its_compilations(tmp_path, monkeypatch):
  """A main-job workdir's evaluation uses the workdir's cache (where the main job compiled its
  evaluation), shipped weights the user's cache (their folder is the repository's), unless a
  cache is configured already or --no_compile_cache."""
  import jax

  from experiments import cli, evaluate
  monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
  a = evaluate.parse_args(["--workdir", str(tmp_path / "w"), "--episodes", "2"])
  assert evaluate.compile_cache_dir(a) == os.path.join(str(tmp_path / "w"), ".jax_cache")
  a = evaluate.parse_args(["--pretrained"])
  assert evaluate.compile_cache_dir(a) == str(tmp_path / "xdg" / "unipi_jax" / "jax_cache")
  assert not evaluate.parse_args(["--pretrained"]).no_compile_cache
  assert evaluate.parse_args(["--pretrained", "--no_compile_cache"]).no_compile_cache
  cache = jax.config.jax_compilation_cache_dir
  min_s = jax.config.jax_persistent_cache_min_compile_time_secs
  assert cli.use_compile_cache(str(tmp_path / "c")) == cache      # tests/conftest.py's stays
  try:
    jax.config.update("jax_compilation_cache_dir", None)
    assert cli.use_compile_cache(str(tmp_path / "c")) == str(tmp_path / "c")
    assert jax.config.jax_compilation_cache_dir == str(tmp_path / "c")
  finally:
    jax.config.update("jax_compilation_cache_dir", cache)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", min_s)
