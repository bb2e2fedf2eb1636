"""Scripted oracle: schedule arithmetic, and full MJX episodes on a small CPU batch."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from unipi_jax.data import generate
from unipi_jax.envs import registry, robot
from unipi_jax.envs.tasks.paint_place import language as L
from unipi_jax.envs.tasks.paint_place import oracle

LENGTH = 80
BATCH = 8


def test_schedule_fits_the_video_hierarchy():
  assert oracle.SCHEDULE_LENGTH <= LENGTH
  # 10 frames at stride 8 and 20 at stride 4 from frame 0 need frames 0..72 and 0..76;
  # the block is released in the box (end of "release") before frame 72
  release_end = int(oracle._END[[p[0] for p in oracle.PHASES].index("release")])
  assert release_end <= 9 * 8
  phase, frac = oracle.phase_at(jnp.array([0, 6, 7, oracle.SCHEDULE_LENGTH - 1, 200]))
  np.testing.assert_array_equal(phase, [0, 0, 1, len(oracle.PHASES) - 1, len(oracle.PHASES) - 1])
  np.testing.assert_allclose(frac, [1 / 7, 1.0, 0.2, 1.0, 1.0], rtol=1e-6)
  # suction switches only on plan frames (stride 4) and every grasp, regrasp and release dwell
  # lasts one plan stride, so the IDM's per-frame-pair labels carry every one of them
  suction = np.repeat(oracle._SUCTION, oracle._DUR)
  switches = np.flatnonzero(np.diff(suction)) + 1
  np.testing.assert_array_equal(switches, [12, 36, 40, 64])
  names = [p[0] for p in oracle.PHASES]
  for dwell in ("grasp", "release_paint", "regrasp", "release"):
    assert oracle._DUR[names.index(dwell)] >= 4, dwell
  assert (suction[36:40] == 0).all() and (suction[64:68] == 0).all()
  with pytest.raises(ValueError, match="episode_length=60 is shorter"):
    oracle.check_episode_length(60)


@pytest.fixture(scope="module")
def episodes():
  """Oracle episodes (rendered at 24x32) for 8 seen and 8 novel instructions; one compile."""
  env = registry.make("paint_place", split="all", height=24, width=32)
  fn = generate.make_batch_fn(env, LENGTH)
  out = {}
  for i, name in enumerate(("seen", "novel")):
    idx = np.arange(BATCH, dtype=np.int32)
    goals = env.demo_goals(11 + i, idx, split=name)
    out[name] = (goals, jax.device_get(fn(jax.random.key(5 + i), jnp.asarray(idx), jnp.asarray(goals))))
  return env, out


@pytest.mark.slow
@pytest.mark.parametrize("split", ["seen", "novel"])
def test_oracle_succeeds(episodes, split):
  env, out = episodes
  goals, ep = out[split]
  split_set = {tuple(g) for g in env.split.goals(split)}
  assert all(tuple(g) in split_set for g in goals)
  assert set(goals[:, 0]) == {L.PLACE, L.RELATION}
  np.testing.assert_array_equal(ep["goal"], goals)
  assert ep["success"].all(), (goals, ep["success"])


@pytest.mark.slow
def test_episode_arrays(episodes):
  env, out = episodes
  _, ep = out["seen"]
  assert ep["frames"].shape == (BATCH, LENGTH + 1, 24, 32, 3) and ep["frames"].dtype == np.uint8
  assert ep["actions"].shape == (BATCH, LENGTH, 7) and ep["qpos"].shape == (BATCH, LENGTH + 1, 6)
  expected_suction = np.concatenate([np.repeat(oracle._SUCTION, oracle._DUR),
                                     np.zeros(LENGTH - oracle.SCHEDULE_LENGTH)])
  np.testing.assert_array_equal(ep["actions"][:, :, 6], np.broadcast_to(expected_suction, (BATCH, LENGTH)))
  np.testing.assert_allclose(ep["qpos"][:, 0], np.broadcast_to(robot.HOME_Q, (BATCH, 6)), atol=1e-5)
  # one control step = one frame: the joints reach each commanded target within the 0.3 rad limit
  np.testing.assert_allclose(ep["qpos"][:, 1:], ep["actions"][:, :, :6], atol=2e-3)
  # padding after the schedule is a no-op: the arm holds still at home
  tail = ep["actions"][:, oracle.SCHEDULE_LENGTH:, :6]
  np.testing.assert_allclose(tail, np.broadcast_to(tail[:, :1], tail.shape), atol=1e-4)
  tip = jax.vmap(lambda q: robot.fk(q)[0])(jnp.asarray(ep["qpos"][:, -1]))
  np.testing.assert_allclose(tip, np.broadcast_to(robot.fk(jnp.asarray(robot.HOME_Q))[0], (BATCH, 3)),
                             atol=5e-3)
  assert (np.abs(ep["frames"][:, -1].astype(int) - ep["frames"][:, 0]).sum(-1) > 30).any(axis=(1, 2)).all()
