"""Fixtures of the evaluation tests: a small paint-and-place env (24x32, 3 blocks, 2 bowls), a
workdir holding only its data manifest, and an untrained IDM run in that workdir."""
import dataclasses
import os

import jax
import jax.numpy as jnp
import pytest

from unipi_jax import atomic
from unipi_jax.data import generate, store


@pytest.fixture(scope="module")
def env():
  return generate.make_env("paint_place", "seen", (24, 32), num_blocks=3, num_bowls=2)


@pytest.fixture(scope="module")
def workdir(env, tmp_path_factory):
  wd = str(tmp_path_factory.mktemp("ladder"))
  os.makedirs(os.path.join(wd, "data"))
  atomic.write_json(os.path.join(wd, "data", store.MANIFEST), {
      "env": "paint_place", "config": {"env_config": generate._jsonable(
          dataclasses.asdict(env.config))}}, sort_keys=True)
  return wd


@pytest.fixture(scope="module")
def idm_run(workdir, env):
  """An untrained IDM run (experiments/configs/idm.py:tiny, initial weights) in workdir/idm."""
  from experiments.configs import idm as idm_config
  from unipi_jax.training import checkpoint, networks
  from unipi_jax.training.optim import make_optimizer
  from unipi_jax.training.state import TrainState
  cfg = idm_config.get_config("tiny")
  cfg.idm.frame_gap, cfg.idm.action_offset = 4, 3
  d = os.path.join(workdir, "idm")
  checkpoint.write_config(d, cfg)
  module = networks.build_model(cfg)
  frames = jnp.zeros((1, 2, env.config.height, env.config.width, 3))
  params = module.init({"params": jax.random.key(0), "dropout": jax.random.key(1)}, frames)["params"]
  state = TrainState.create(params=params, tx=make_optimizer(cfg), rng=jax.random.key(2))
  manager = checkpoint.make_manager(d, cfg)
  checkpoint.save(manager, state, cfg, {})
  manager.wait_until_finished()
  return d
