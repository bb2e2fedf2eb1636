"""Mesh and shardings: FSDP axis choice, 8-device step == 1-device step, FSDP == replicated."""
import jax
import numpy as np
import pytest
from jax.sharding import PartitionSpec as P

from unipi_jax.models import ConditionalVideoModel
from unipi_jax.training import batches, loop, sharding


def test_fsdp_spec_picks_largest_divisible_axis():
  assert sharding.fsdp_spec((3, 16, 8), 8) == P(None, "data")
  assert sharding.fsdp_spec((16, 16), 8) == P("data")      # ties: the first axis
  assert sharding.fsdp_spec((3, 5), 8) == P()               # nothing divisible
  assert sharding.fsdp_spec((), 8) == P()
  assert sharding.fsdp_spec((64,), 8, min_size=128) == P()  # too small
  assert sharding.fsdp_spec((64,), 1) == P()


def test_mesh_rejects_bad_sizes(helpers):
  c = helpers.idm_cfg()
  c.mesh.num_devices = 99
  with pytest.raises(ValueError, match="mesh.num_devices=99"):
    sharding.make_mesh(c)
  c.mesh.num_devices, c.train.batch_size = 8, 12
  with pytest.raises(ValueError, match="batch_size=12"):
    sharding.make_mesh(c)


def _two_steps(helpers, tmp_path, num_devices, mode, kind="idm"):
  if kind == "idm":
    c, model = helpers.idm_cfg(), helpers.PairMLP()
  else:
    c = helpers.planner_cfg()
    model = ConditionalVideoModel(helpers.MLPDenoiser(), helpers.Embedder())
  c.mesh.num_devices, c.mesh.param_sharding, c.mesh.fsdp_min_size = num_devices, mode, 0
  run = loop.setup(c, str(tmp_path), model=model, episodes=helpers.episodes())
  state = jax.jit(run.init_fn, out_shardings=run.state_shardings)(jax.random.PRNGKey(c.seed))
  step, args = loop.compiled_step(run)
  metrics = []
  for s in range(2):
    state, m = step(state, *args(s))
    metrics.append(m)
  return run, state, jax.device_get(metrics)


def test_sharded_step_matches_one_device(tmp_path, helpers):
  assert len(jax.devices()) == 8, "tests/conftest.py should provide 8 CPU devices"
  _, one, m1 = _two_steps(helpers, tmp_path / "a", 1, "replicated")
  _, eight, m8 = _two_steps(helpers, tmp_path / "b", 8, "replicated")
  run, fsdp, mf = _two_steps(helpers, tmp_path / "c", 8, "fsdp")
  specs = [s.spec for s in jax.tree.leaves(run.state_shardings.params)]
  assert P(None, None, "data") in specs or P(None, "data") in specs or P("data") in specs
  assert len(jax.tree.leaves(fsdp.params)[0].sharding.device_set) == 8
  for other, m in ((eight, m8), (fsdp, mf)):
    jax.tree.map(lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6),
                 jax.device_get(one.params), jax.device_get(other.params))
    np.testing.assert_allclose([x["loss"] for x in m1], [x["loss"] for x in m], rtol=1e-5)


def test_sharded_fsdp_diffusion_step_matches_one_device(tmp_path, helpers):
  """Per-example noise, timesteps and condition dropout do not depend on the sharding."""
  _, one, m1 = _two_steps(helpers, tmp_path / "a", 1, "replicated", kind="planner")
  _, eight, m8 = _two_steps(helpers, tmp_path / "b", 8, "fsdp", kind="planner")
  jax.tree.map(lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6),
               jax.device_get(one.params), jax.device_get(eight.params))
  np.testing.assert_allclose([x["loss"] for x in m1], [x["loss"] for x in m8], rtol=1e-5)


def test_data_order_is_a_function_of_seed_and_step(helpers):
  c = helpers.idm_cfg(batch_size=4)
  a = batches.step_indices(c, 5, num_episodes=10, episode_len=8)
  b = batches.step_indices(c, 5, num_episodes=10, episode_len=8)
  np.testing.assert_array_equal(a["episode"], b["episode"])
  np.testing.assert_array_equal(a["start"], b["start"])
  # 5 steps of 4 = 2 epochs of 10: every episode exactly twice.
  seen = np.concatenate([batches.step_indices(c, s, 10, 8)["episode"] for s in range(5)])
  np.testing.assert_array_equal(np.bincount(seen, minlength=10), np.full(10, 2))
  assert not np.array_equal(seen[:10], seen[10:])   # a fresh permutation each epoch
