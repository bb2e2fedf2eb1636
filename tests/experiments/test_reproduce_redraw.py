"""The main job's redraw stage: fresh demos redrawn by the trained planner, the IDM fine-tuned
on them, and the evaluation, the evaluation CLI and the export reading that IDM."""
import json
import os
import time

import numpy as np
import pytest

from experiments import evaluate, export_pretrained, reproduce
from experiments.configs import main_job
from unipi_jax.data import store
from unipi_jax.eval import load_trained, pretrained
from unipi_jax.eval import workdir as workdir_lib

from tests.experiments.test_reproduce import TINY

# TINY's 8 demos (batch 4), so that the data, the planner's, the TSR's and the IDM's programs are
# those of test_reproduce's main job (shared compilations). The 4 redrawn demos' instructions
# (seed 42, fresh scenes: 2 Place, 2 Relation) hold only words of the planner's 6 training demos
# (8 less its holdout of 2), which the planner's tokenizer must read (seed 11's 4 do not)
REDRAW_SEED = 42
REDRAW = ["--config." + s for s in (
    f"redraw.seed={REDRAW_SEED}", "redraw.episodes=4", "redraw.batch=2",
    "redraw.episodes_per_shard=4", "redraw.t_start=0,0.5",
    "redraw.steps=2", "redraw.batch_size=8", "redraw.holdout=1", "eval.suction_threshold=0.9")]


# the stages run one after another in this process (test_reproduce runs them in processes)
SERIAL = ["--config.parallel_train=false"]


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
  wd = str(tmp_path_factory.mktemp("redraw"))
  assert reproduce.run(wd, "quick", TINY + REDRAW + SERIAL) == os.path.join(wd, reproduce.REPORT_MD)
  return wd


@pytest.mark.slow
def test_redraw_stage_fine_tunes_the_idm_the_evaluation_reads(workdir):
  rep = json.load(open(os.path.join(workdir, reproduce.REPORT_JSON)))
  r = rep["stages"]["redraw"]
  # the IDM trained 2 updates on rendered demos, then 2 more on the redrawn ones
  assert rep["stages"]["idm"]["steps"] == 2
  assert (r["from_step"], r["steps"], r["num_steps"], r["complete"]) == (2, 4, 4, True)
  assert r["suction_threshold"] == 0.9 and r["t_starts"] == [0.0, 0.5]
  assert load_trained(os.path.join(workdir, "idm_redrawn"), frame_shape=(24, 32, 3)).step == 4
  # the redrawn dataset: fresh scenes (seed 42, not data.seed 0), levels in turn, plan stride
  m = store.load_manifest(os.path.join(workdir, "redraw", "data"))
  assert m["episodes"] == 4 and m["config"]["frame_stride"] == main_job.FRAME_STRIDE
  assert m["config"]["denoised"]["planner_step"] == 2
  demos = store.load_manifest(os.path.join(workdir, "redraw", "demos"))
  assert demos["config"]["seed"] == REDRAW_SEED
  assert demos["config"]["frame_stride"] == main_job.FRAME_STRIDE
  ds = store.read_json(os.path.join(workdir, "redraw", "source.json"))
  assert ds["models"] == {"planner": 2, "tsr": 2, "idm": 2}
  settings = rep["results"]["settings"]
  assert settings["train_steps"]["idm"] == 4            # the evaluation read the fine-tune
  assert "0.9" in settings["execution"]
  md = open(os.path.join(workdir, reproduce.REPORT_MD)).read()
  assert "idm fine-tuned on redrawn demos" in md and "updates 2 to 4" in md


@pytest.mark.slow
def test_evaluate_and_export_read_the_fine_tuned_idm(workdir, tmp_path, capsys):
  out = str(tmp_path / "eval")
  results = evaluate.main(["--workdir", workdir, "--episodes", "2", "--batch", "2",
                           "--num_steps", "2", "--tsr_num_steps", "2", "--splits", "seen",
                           "--videos", "0", "--out", out])
  assert results["settings"]["train_steps"]["idm"] == 4
  assert "0.9" in results["settings"]["execution"]
  assert "fine-tuned on redrawn demos" in capsys.readouterr().out
  # --idm_dir names the other IDM; then the threshold is the default again
  a = evaluate.apply_defaults(evaluate.parse_args(
      ["--workdir", workdir, "--episodes", "2", "--idm_dir", os.path.join(workdir, "idm")]))
  assert a.idm_dir == os.path.join(workdir, "idm") and a.suction_threshold == 0.5
  a = evaluate.apply_defaults(evaluate.parse_args(["--workdir", workdir, "--episodes", "2"]))
  assert a.idm_dir == os.path.join(workdir, "idm_redrawn") and a.suction_threshold == 0.9
  a = evaluate.apply_defaults(evaluate.parse_args(["--workdir", workdir, "--episodes", "2",
                                                   "--policy", "replay"]))
  assert a.idm_dir is None                                 # replay reads no IDM
  shipped = str(tmp_path / "pretrained")
  summary = export_pretrained.main(["--workdir", workdir, "--out", shipped])
  assert summary["idm"]["step"] == 4 and summary["planner"]["step"] == 2
  prov = json.load(open(os.path.join(shipped, pretrained.PROVENANCE_FILE)))
  assert prov["eval"]["suction_threshold"] == 0.9
  assert prov["idm_fine_tune"]["from_step"] == 2 and prov["idm_fine_tune"]["episodes"] == 4
  assert pretrained.shipped_eval(shipped)["suction_threshold"] == 0.9


@pytest.mark.slow
def test_redraw_stage_starts_afresh_when_its_settings_change(workdir):
  # the module's last test on its workdir (pytest --dist loadfile keeps a module's order)
  more = [o for o in REDRAW if "redraw.steps" not in o] + ["--config.redraw.steps=3"]
  r = reproduce.stage_redraw(reproduce.load_config("quick", TINY + more + SERIAL), workdir)
  assert (r["from_step"], r["steps"], r["complete"]) == (2, 5, True)   # from idm/, not step 4
  assert json.load(open(os.path.join(workdir, "stages", "redraw.json"))) == r
  assert load_trained(os.path.join(workdir, "idm_redrawn"), frame_shape=(24, 32, 3)).step == 5
  data = os.path.join(workdir, "redraw", "data")
  levels = np.concatenate([np.load(os.path.join(data, e["file"]))["t_start"]
                           for e in store.load_manifest(data)["shards"]])
  np.testing.assert_array_equal(levels, [0.0, 0.5, 0.0, 0.5])
  # past its deadline, a redraw that has not drawn its demos does not start
  late = reproduce.load_config("quick", TINY + more + SERIAL + ["--config.redraw.seed=12",
                                                              "--config.redraw.reserve_s=100"])
  r = reproduce.stage_redraw(late, workdir, deadline=time.time() + 10)
  assert (r["steps"], r["complete"]) == (0, False)
  assert workdir_lib.redrawn_idm(workdir) is None          # so the evaluation reads idm/
  assert not os.path.exists(os.path.join(workdir, "redraw", "data"))
  assert not os.path.exists(os.path.join(workdir, "idm_redrawn"))   # nor the old fine-tune


class _Renamed:
  """The environment with one colour word the training demos never had."""

  def __init__(self, env):
    self.env = env

  def __getattr__(self, name):
    return getattr(self.env, name)

  def instruction(self, goal):
    return self.env.instruction(goal).replace("red", "crimson")


@pytest.mark.slow
def test_demos_the_planner_cannot_read_fail_before_any_compile(workdir):
  c = reproduce.load_config("quick", TINY + REDRAW + SERIAL)
  env = reproduce.generate.make_env(c.env, c.data.split, c.resolution, **reproduce.env_config(c))
  reproduce.check_redraw_vocabulary(c, workdir, env)   # the 6 demos' words cover these 4
  with pytest.raises(ValueError, match=r"redraw.seed=42, redraw.episodes=4: .*\(planner run\): "
                                       r"instruction .*crimson.* not in the run's vocabulary.*; the "
                                       r"vocabulary is that of the data.episodes=8"):
    reproduce.check_redraw_vocabulary(c, workdir, _Renamed(env))
  # seed 11's 4 scenes (the stage's default seed) ask for a word the 6 demos never had
  other = reproduce.load_config("quick", TINY + REDRAW + SERIAL + ["--config.redraw.seed=11"])
  with pytest.raises(ValueError, match=r"redraw.seed=11, redraw.episodes=4: .*\(planner run\): "
                                       r"instruction .* not in the run's vocabulary"):
    reproduce.check_redraw_vocabulary(other, workdir, env)


def test_the_redraw_stage_runs_as_a_stage_process():
  a, overrides = reproduce.parse_args(["--workdir", "w", "--stage", "redraw",
                                       "--config.redraw.episodes=4"])
  assert a.stage == "redraw" and overrides == ["--config.redraw.episodes=4"]


@pytest.mark.parametrize("override, match", [
    ("redraw.seed=0", "redraw.seed=0 is data.seed"),
    ("redraw.holdout=4", "redraw.holdout=4"),
    ("redraw.steps=0", "redraw.steps=0"),
    ("redraw.lr=0.0", "redraw.lr=0.0"),
    ("redraw.warmup_steps=-1", "redraw.warmup_steps=-1"),
    ("redraw.t_start=0", "at least one of them above 0"),
    ("eval.use_tsr=false", "eval.use_tsr=False"),
])
def test_bad_redraw_settings_fail_before_any_stage(tmp_path, override, match):
  wd = str(tmp_path / "w")
  with pytest.raises(ValueError, match=match):
    reproduce.run(wd, "quick", TINY + REDRAW + ["--config." + override])
  assert not os.path.exists(wd)


def test_gpu_configs_redraw_and_the_10_minute_one_does_not():
  assert reproduce.load_config("gpu").redraw.episodes == 0
  for name in ("gpu_long", "gpu_more"):
    c = reproduce.load_config(name)
    reproduce.check_redraw(c)
    assert c.redraw.episodes == 4096 and c.eval.suction_threshold == 0.98
  with pytest.raises(ValueError, match="multi-task"):
    reproduce.check_redraw(reproduce.load_config("cliport_quick", ["--config.redraw.episodes=4"]))
