"""The training CLI: unknown config keys fail first; a tiny run on a dataset directory."""
import os
import subprocess
import sys

import jax
import numpy as np
import pytest

from experiments import cli
from unipi_jax.data import writer
from unipi_jax.envs.tasks.paint_place import language
from unipi_jax.eval import load_trained
from unipi_jax.training import train_and_evaluate

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
IDM = os.path.join(REPO, "experiments", "configs", "idm.py")


def test_unknown_config_key_is_named():
  with pytest.raises(ValueError, match=r"unknown config key 'optim.learning_rate'.*optim has no"):
    cli.check_overrides([f"--config={IDM}:tiny", "--config.optim.learning_rate=1"])
  with pytest.raises(ValueError, match=r"unknown config key 'model.overrides.width'"):
    cli.check_overrides(["--config", f"{IDM}:tiny", "--config.model.overrides.width=3"])
  cli.check_overrides([f"--config={IDM}:tiny", "--config.optim.lr=1"])   # known: fine


def test_unknown_variant_is_named():
  with pytest.raises(ValueError, match=r"config variant 'huge'"):
    cli.load_config_file(f"{IDM}:huge")


def _write_dataset(path, helpers):
  data = helpers.episodes(num=6, length=4)
  writer.write_dataset(str(path), lambda i, n: {k: v[:n] for k, v in data.items()}, env="test",
                       split="train", config={}, episodes=6, episodes_per_shard=6,
                       split_info=language.make_split().to_json(), progress=False)


@pytest.mark.slow
def test_cli_trains_and_resumes_idm(tmp_path, helpers):
  _write_dataset(tmp_path / "data", helpers)
  work = tmp_path / "run"
  cmd = [sys.executable, "-m", "experiments.train", f"--config={IDM}:tiny",
         f"--workdir={work}", f"--config.data.dir={tmp_path / 'data'}",
         "--config.mesh.num_devices=1", "--config.train.tensorboard=False"]
  env = dict(os.environ, JAX_PLATFORMS="cpu",
             JAX_COMPILATION_CACHE_DIR=jax.config.jax_compilation_cache_dir or "",
             JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="1")
  out = subprocess.run(cmd + ["--config.train.num_steps=2"], cwd=REPO, env=env,
                       capture_output=True, text=True, timeout=600, check=False)
  assert out.returncode == 0, out.stderr[-3000:]
  assert sorted(os.listdir(work / "checkpoints")) == ["2"]
  # the same workdir with another learning rate is refused (before any data is read)
  config = cli.load_config_file(f"{IDM}:tiny")
  config.data.dir, config.mesh.num_devices = str(tmp_path / "data"), 1
  config.train.tensorboard = False
  config.optim.lr = 0.5
  with pytest.raises(ValueError, match=r"optim.lr: 0.001 \(workdir\) != 0.5 \(now\)"):
    train_and_evaluate(config, str(work))
  trained = load_trained(str(work))
  assert trained.step == 2 and trained.config.kind == "idm"
  pair = np.zeros((3, 2, 8, 8, 3), np.float32)
  from unipi_jax.planning.actions import space_of_config
  assert trained.predict_actions(pair).shape == (3, space_of_config(trained.config).dim)
