"""Reliability: nothing of a user's is deleted, bad input fails before any work, one writer.

Workdir checks, --overwrite ordering, locks, resume from the newest checkpoint
that restores, dataset identity at resume, metrics rows after a resume.
"""
import json
import os
import subprocess
import sys

import pytest

from unipi_jax import locks
from unipi_jax.data import writer
from unipi_jax.envs.tasks.paint_place import language
from unipi_jax.training import checkpoint, loop, metrics


def _dataset(path, helpers, seed=0, num=6):
  data = helpers.episodes(num=num, length=4, seed=seed)
  writer.write_dataset(str(path), lambda i, n: {k: v[:n] for k, v in data.items()}, env="test",
                       split="train", config={"seed": seed}, episodes=num, episodes_per_shard=num,
                       split_info=language.make_split().to_json(), progress=False, overwrite=True)


def _idm(helpers, data_dir, steps, **train):
  c = helpers.idm_cfg(num_steps=steps, **train)
  c.data.dir, c.data.holdout = str(data_dir), 1
  c.mesh.num_devices, c.train.tensorboard = 1, False
  c.train.batch_size = 8
  return c


def _fake_run(work, helpers):
  """A workdir as a finished run leaves it (config.json, a step directory, logs)."""
  os.makedirs(work / "checkpoints" / "2")
  checkpoint.write_config(str(work), helpers.idm_cfg())
  (work / "metrics.jsonl").write_text('{"step": 2, "loss": 1.0}\n')
  return sorted(os.listdir(work))


def test_overwrite_with_a_bad_data_dir_keeps_the_old_run(tmp_path, helpers):
  work = tmp_path / "run"
  before = _fake_run(work, helpers)
  c = _idm(helpers, tmp_path / "no_such_dataset", 2)
  with pytest.raises(ValueError, match="no_such_dataset"):
    loop.train_and_evaluate(c, str(work), overwrite=True, model=helpers.PairMLP())
  assert sorted(os.listdir(work)) == before            # nothing deleted, no staging left
  assert os.listdir(work / "checkpoints") == ["2"]
  assert (work / "metrics.jsonl").read_text() == '{"step": 2, "loss": 1.0}\n'


def test_overwrite_refuses_a_directory_that_is_not_a_run(tmp_path, helpers):
  (tmp_path / "thesis.tex").write_text("mine")
  (tmp_path / "checkpoints").mkdir()
  with pytest.raises(checkpoint.WorkdirMismatchError, match=r"not a training run.*thesis.tex"):
    checkpoint.check_workdir(str(tmp_path), helpers.idm_cfg(), overwrite=True)
  with pytest.raises(checkpoint.WorkdirMismatchError, match="thesis.tex"):
    checkpoint.prepare_workdir(str(tmp_path), helpers.idm_cfg(), overwrite=True)
  assert (tmp_path / "thesis.tex").read_text() == "mine"
  # an empty directory (or one holding only the lock) is fine
  empty = tmp_path / "empty"
  empty.mkdir()
  (empty / locks.LOCK_FILE).write_text("")
  assert checkpoint.check_workdir(str(empty), helpers.idm_cfg(), overwrite=True) == "fresh"


def test_changed_config_error_names_no_cli_flag(tmp_path, helpers):
  work = tmp_path / "run"
  _fake_run(work, helpers)
  c = helpers.idm_cfg()
  c.optim.lr = 0.5
  with pytest.raises(checkpoint.WorkdirMismatchError) as e:
    checkpoint.check_workdir(str(work), c)
  assert "optim.lr: 0.001 (workdir) != 0.5 (now)" in str(e.value)
  assert "--overwrite" not in str(e.value)     # reproduce has no such flag
  assert checkpoint.check_workdir(str(work), c, overwrite=True) == "replace"


def test_failed_start_does_not_block_the_corrected_retry(tmp_path, helpers):
  work = tmp_path / "run"
  bad = _idm(helpers, tmp_path / "typo", 2)
  with pytest.raises(ValueError, match="typo"):
    loop.train_and_evaluate(bad, str(work), model=helpers.PairMLP())
  assert os.listdir(work) == []                           # no config.json was written
  # a config.json of a start that never checkpointed does not block a different config
  checkpoint.write_config(str(work), bad)
  good = _idm(helpers, tmp_path / "data", 2)
  good.optim.lr = 0.01
  assert checkpoint.check_workdir(str(work), good) == "replace"


@pytest.mark.parametrize("key,value", [("train.batch_size", 0), ("train.batch_size", -4),
                                       ("train.max_to_keep", 0), ("train.num_steps", -1),
                                       ("video.num_frames", 0)])
def test_non_positive_sizes_fail_before_anything_runs(tmp_path, helpers, key, value):
  c = _idm(helpers, tmp_path / "not_read", 2)
  section, name = key.split(".")
  c[section][name] = value
  with pytest.raises(ValueError, match=rf"{key}={value}; expected an int >= "):
    loop.train_and_evaluate(c, str(tmp_path / "run"), model=helpers.PairMLP())
  assert not os.path.exists(tmp_path / "run" / checkpoint.CONFIG_FILE)


def test_lock_second_live_writer_and_stale_takeover(tmp_path, helpers, capsys):
  d = tmp_path / "w"
  holder = subprocess.Popen([sys.executable, "-c", (
      "import sys, time; from unipi_jax import locks; l = locks.DirLock(sys.argv[1]).acquire();"
      "print('held', flush=True); time.sleep(60)"), str(d)], stdout=subprocess.PIPE, text=True)
  try:
    assert holder.stdout.readline().strip() == "held"
    with pytest.raises(locks.LockHeldError, match=rf"locked by pid {holder.pid}"):
      locks.DirLock(str(d), "training workdir").acquire()
    with pytest.raises(locks.LockHeldError):
      loop.train_and_evaluate(_idm(helpers, tmp_path / "x", 2), str(d), model=helpers.PairMLP())
  finally:
    holder.kill()                       # kill -9: the lock file still names the dead pid
    holder.wait()
  assert json.loads((d / locks.LOCK_FILE).read_text())["pid"] == holder.pid
  assert not locks.pid_alive(holder.pid)
  with locks.DirLock(str(d)) as lock:
    assert lock.took_over["pid"] == holder.pid
    assert json.loads((d / locks.LOCK_FILE).read_text())["pid"] == os.getpid()
  assert f"stale lock of pid {holder.pid} (not running" in capsys.readouterr().err
  assert not (d / locks.LOCK_FILE).exists()               # released: removed
  with locks.DirLock(str(d)) as lock:
    assert lock.took_over is None                          # a clean release is not stale


def test_metric_rows_after_the_restored_step_are_dropped(tmp_path):
  path = tmp_path / "metrics.jsonl"
  path.write_text('{"step": 2, "loss": 1}\n{"step": 4, "loss": 2}\n{"step": 6, "loss": 3}\n{"st')
  assert metrics.drop_rows_after(str(path), 4) == 2        # step 6 and the cut-off line
  assert [json.loads(l)["step"] for l in path.read_text().splitlines()] == [2, 4]
  w = metrics.MetricWriter(str(tmp_path), tensorboard=False, resume_step=2)
  w.write(4, {"loss": 5.0})
  w.close()
  assert [json.loads(l)["step"] for l in path.read_text().splitlines()] == [2, 4]


def _damage(step_dir):
  """Overwrites every file of a checkpoint's state item with garbage."""
  n = 0
  for root, _, files in os.walk(os.path.join(step_dir, "state")):
    for f in files:
      with open(os.path.join(root, f), "wb") as fh:
        fh.write(b"\x00garbage")
      n += 1
  assert n > 0


@pytest.mark.slow
def test_resume_skips_a_damaged_checkpoint_checks_the_dataset_and_logs_once(tmp_path, helpers,
                                                                             capsys):
  _dataset(tmp_path / "data", helpers, seed=0)
  work = tmp_path / "run"
  c = _idm(helpers, tmp_path / "data", 2, checkpoint_every=1, log_every=1)
  loop.train_and_evaluate(c, str(work), model=helpers.PairMLP())
  assert sorted(os.listdir(work / "checkpoints")) == ["1", "2"]
  with open(work / "metrics.jsonl", "a") as f:       # a row logged after the last checkpoint
    f.write('{"step": 3, "loss": 9.0}\n')
  _damage(str(work / "checkpoints" / "2"))
  state = loop.train_and_evaluate(_idm(helpers, tmp_path / "data", 3, checkpoint_every=1,
                                       log_every=1), str(work), model=helpers.PairMLP())
  err = capsys.readouterr().err
  assert "step 2" in err and "does not restore, skipped" in err and "resuming from step 1" in err
  assert int(state.step) == 3
  assert sorted(os.listdir(work / "checkpoints")) == ["1", "2", "3"]
  assert len(os.listdir(work / "damaged_checkpoints")) == 1     # kept for inspection
  steps = [json.loads(l)["step"] for l in (work / "metrics.jsonl").read_text().splitlines()]
  assert steps == [1, 2, 3]
  # the same path now holds another dataset: the resume is refused, naming data.dir
  _dataset(tmp_path / "data", helpers, seed=1)
  with pytest.raises(ValueError, match=r"holds a different dataset"):
    loop.train_and_evaluate(_idm(helpers, tmp_path / "data", 4, checkpoint_every=1),
                            str(work), model=helpers.PairMLP())
  assert sorted(os.listdir(work / "checkpoints")) == ["1", "2", "3"]


def test_nan_parameters_are_an_error_at_load_not_a_zero_table(tmp_path, helpers):
  import jax
  import jax.numpy as jnp
  from unipi_jax.eval import trained
  _dataset(tmp_path / "data", helpers)
  work = str(tmp_path / "run")
  c = _idm(helpers, tmp_path / "data", 1)
  run = loop.setup(c, work)
  state = jax.jit(run.init_fn)(jax.random.PRNGKey(0))
  nan = jax.tree.map(lambda x: jnp.full_like(x, jnp.nan), state.ema_params)
  checkpoint.write_config(work, c)
  checkpoint.write_meta(work, run.inputs)
  manager = checkpoint.make_manager(work, c)
  checkpoint.save(manager, state.replace(ema_params=nan), c, {"seed": 0})
  manager.wait_until_finished()
  with pytest.raises(trained.NonFiniteParamsError, match=r"step 0: \d+ of \d+ parameter arrays "
                     r"hold NaN/Inf \(first: \['"):
    trained.load_trained(work, frame_shape=(8, 8, 3))
  with pytest.raises(trained.NonFiniteParamsError, match="hold NaN/Inf"):
    trained.load_trained(work)
  assert trained.load_trained(work, ema=False).step == 0        # the raw params are finite


def test_text_cond_names_unknown_words_and_too_long_instructions(helpers):
  import ml_collections
  from unipi_jax.text.tokenizer import Tokenizer
  from unipi_jax.eval import trained
  words = ["put a red block in the box", "put a blue block left of a red block"]
  tok = Tokenizer.train(words * 4, vocab_size=32, model_type="word")
  cfg = ml_collections.ConfigDict({"kind": "planner", "text": {"encoder": "learned",
                                                                "max_len": 6}})
  t = trained.Trained(config=cfg, model=None, params=None, tokenizer=tok, step=0)
  out = t.text_cond(["put a red block"])          # 4 words + EOS = 5 <= 6
  assert out["text_ids"].shape == (1, 6) and int(out["text_mask"].sum()) == 5
  with pytest.raises(ValueError, match=r"word\(s\) \['purple'\] are not in the run's vocabulary"):
    t.text_cond(["put a purple block"])
  with pytest.raises(ValueError, match=r"is 8 tokens \(with EOS\); the run's text.max_len=6"):
    t.text_cond(["put a red block in the box"])
