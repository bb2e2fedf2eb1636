"""Checkpoint round trip (state, data position, config JSON) and workdir / --overwrite rules."""
import json
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from unipi_jax.training import checkpoint, optim
from unipi_jax.training.state import TrainState


def _state(helpers):
  params = {"dense": {"kernel": jnp.arange(6.0).reshape(2, 3), "bias": jnp.ones(3)}}
  c = helpers.idm_cfg()
  tx = optim.make_optimizer(c)
  state = TrainState.create(params=params, tx=tx, rng=jax.random.PRNGKey(3))
  grads = jax.tree.map(jnp.ones_like, params)
  return c, state.apply_gradients(grads, ema_decay=0.5)


def test_round_trip_with_config_json(tmp_path, helpers):
  c, state = _state(helpers)
  manager = checkpoint.make_manager(str(tmp_path), c)
  position = {"seed": 0, "step": 1, "examples_seen": 8}
  assert checkpoint.save(manager, state, c, position) == 1
  manager.wait_until_finished()
  abstract = jax.eval_shape(lambda: state)
  shardings = jax.tree.map(lambda x: x.sharding, state)
  restored, pos, cfg = checkpoint.restore(checkpoint.make_manager(str(tmp_path), c),
                                          abstract, shardings)
  jax.tree.map(np.testing.assert_array_equal, state.to_items(), restored.to_items())
  assert int(restored.step) == 1 and restored.tx is state.tx
  assert pos == position
  assert cfg == checkpoint.config_to_dict(c) and cfg["kind"] == "idm"
  # opt_state keeps its optax structure (namedtuples), not just its leaves.
  assert jax.tree.structure(restored.opt_state) == jax.tree.structure(state.opt_state)


def test_fresh_resume_and_refusal(tmp_path, helpers):
  work = str(tmp_path / "run")
  c = helpers.idm_cfg()
  assert checkpoint.prepare_workdir(work, c) == "fresh"
  with open(os.path.join(work, checkpoint.CONFIG_FILE)) as f:
    assert json.load(f)["optim"]["lr"] == c.optim.lr
  # no checkpoint yet: a restart replaces it (a failed start must not block a retry)
  assert checkpoint.check_workdir(work, c) == "replace"
  os.makedirs(os.path.join(work, "checkpoints", "3"))      # a checkpointed run
  assert checkpoint.prepare_workdir(work, c) == "resume"
  c.train.num_steps += 10                              # a longer budget still resumes
  assert checkpoint.prepare_workdir(work, c) == "resume"
  c.optim.lr = 0.5
  with pytest.raises(ValueError, match=r"optim.lr: 0.001 \(workdir\) != 0.5 \(now\)"):
    checkpoint.prepare_workdir(work, c)
  assert checkpoint.prepare_workdir(work, c, overwrite=True) == "fresh"
  assert not os.path.exists(os.path.join(work, "checkpoints"))
  assert checkpoint.read_config(work).optim.lr == 0.5


def test_foreign_nonempty_dir_is_refused(tmp_path, helpers):
  (tmp_path / "notes.txt").write_text("mine")
  with pytest.raises(ValueError, match=r"not a training run: it holds \['notes.txt'\]"):
    checkpoint.prepare_workdir(str(tmp_path), helpers.idm_cfg())
  assert (tmp_path / "notes.txt").exists()
