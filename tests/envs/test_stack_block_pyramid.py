"""stack-block-pyramid-seq: goals and text, success on hand-built states, oracle episodes,
pixel sizes and renderer parity with MuJoCo GL."""
import copy
import os
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from unipi_jax.envs import registry, robot
from unipi_jax.data.generate import make_success_fn
from unipi_jax.envs.tasks.cliport import colours as C

SEEN, UNSEEN = "stack-block-pyramid-seq-seen-colors", "stack-block-pyramid-seq-unseen-colors"
RED, BLUE, GREEN, ORANGE = (C.NAMES.index(n) for n in ("red", "blue", "green", "orange"))


@pytest.fixture(scope="module")
def env():
  return registry.make(SEEN)


def test_goals_and_instructions(env):
  assert env.config.episode_length == 80 and env.goal_size == 4
  table = env.goal_table()
  assert table.dtype == np.int32 and table.shape == (3 * 7 + 3 * 7 * 6 * 5, 4)
  assert env.instruction([0, RED, -1, -1]) == "put the red block on the lightest brown block"
  assert env.instruction([2, BLUE, -1, -1]) == "put the blue block on the darkest brown block"
  assert env.instruction([5, RED, BLUE, GREEN]) == "put the red block on the blue and green blocks"
  assert max(len(env.instruction(g)) for g in table) < 96
  np.testing.assert_array_equal(env.goal_kinds(np.array([[1, RED, -1, -1], [4, RED, BLUE, GREEN],
                                                         [5, RED, BLUE, GREEN]])), [0, 1, 2])
  a, b = env.demo_goals(3, np.arange(10)), env.demo_goals(3, np.arange(5, 10))
  np.testing.assert_array_equal(a[5:], b)  # per (seed, index), independent of batching
  unseen = registry.make(UNSEEN)
  assert ORANGE not in unseen.goal_table()[:, 1] and ORANGE in unseen.goal_table("test")[:, 1]
  assert set(unseen.goal_table("all")[:, 1]) == set(C.index(C.TRAIN + C.EVAL).tolist())
  assert ORANGE not in env.goal_table("test")[:, 1]   # seen colours in every mode


@pytest.mark.parametrize("goal,match", [
    ([[6, RED, -1, -1]], "step 6"),
    ([[3, RED, RED, BLUE]], "distinct colours"),
    ([[0, ORANGE, -1, -1]], "distinct colours"),   # not a seen colour
    ([[1, RED, BLUE, -1]], "no supporting blocks"),
    ([[1, RED, -1]], "shape"),
])
def test_bad_goals_rejected(env, goal, match):
  with pytest.raises(ValueError, match=match):
    env.check_goals(np.asarray(goal, np.int32))
  with pytest.raises(ValueError, match=match):
    env.instruction(np.asarray(goal, np.int32)[0])


@pytest.fixture(scope="module")
def reset(env):
  return jax.jit(env.reset)


def _with_block(env, state, i, pos, yaw):
  qpos = state.data.qpos.at[env._bq[i]].set(jnp.concatenate([jnp.asarray(pos, jnp.float32),
                                                              robot.yaw_quat(jnp.float32(yaw))]))
  return state.replace(data=state.data.replace(qpos=qpos))


def test_success_true_and_false(env, reset):
  state = reset(jax.random.key(0), jnp.asarray([4, RED, BLUE, GREEN], jnp.int32))
  t = state.task
  places = t.extra["places"]
  np.testing.assert_array_equal(np.asarray(t.colour)[[1, 2, 4]], [BLUE, GREEN, RED])
  assert len(set(np.asarray(t.colour).tolist())) == 6
  success = jax.jit(env.success)
  assert not bool(success(state))                      # block 4 still on the table
  yaw = float(t.extra["stand_yaw"])
  done = _with_block(env, state, 4, places[4], yaw + np.pi / 2 + 0.1)  # a quarter turn is symmetric
  assert bool(success(done))
  assert not bool(success(done.replace(attached=jnp.int32(4))))       # still held
  assert not bool(success(_with_block(env, state, 4, places[4] + jnp.array([0.011, 0, 0]), yaw)))
  assert not bool(success(_with_block(env, state, 4, places[4], yaw + 0.3)))   # 17 degrees off
  assert not bool(success(_with_block(env, state, 4, places[4] - jnp.array([0, 0, 0.015]), yaw)))
  knocked = _with_block(env, done, 1, places[1] + jnp.array([0.0, 0.03, 0.0]), yaw)
  assert not bool(success(knocked))                    # an earlier block was knocked off its place


def test_reset_layout(env, reset):
  for k, step in enumerate(range(6)):
    goal = env.goal_table()[np.flatnonzero(env.goal_table()[:, 0] == step)[k]]
    state = reset(jax.random.key(k), jnp.asarray(goal))
    ok = np.asarray(env.placed_ok(state))
    assert ok[:step].all() and not ok[step:].any(), (step, ok)
    t = state.task
    assert int(t.pick[0]) == step and int(t.pick[1]) == -1
    np.testing.assert_allclose(t.pick_pos[0], env.block_pos(state)[step], atol=1e-6)
    np.testing.assert_allclose(t.place_pos[0], t.extra["places"][step], atol=1e-6)
    assert abs(float(t.place_dyaw[0])) <= np.pi / 4 + 1e-6


def test_object_pixels_at_48x64(env):
  """The block to move covers >= 16 px of the first frame at 48 x 64 in every scene tried."""
  fn = jax.jit(jax.vmap(lambda k, g: env.render_output(env.reset(k, g)).seg))
  goals = env.demo_goals(0, np.arange(16))
  seg = np.asarray(fn(jax.random.split(jax.random.key(1), 16), jnp.asarray(goals)))
  geoms = np.asarray(env.scene.block_geom)
  px = [(seg[i] == geoms[g[0]]).sum() for i, g in enumerate(goals)]
  assert min(px) >= 16, px


@pytest.mark.slow
def test_oracle_succeeds(env):
  goals = np.concatenate([env.goal_table()[env.goal_table()[:, 0] == s][:1] for s in range(6)]
                         + [env.demo_goals(0, np.arange(2))])
  fn = make_success_fn(env)
  ok = np.asarray(fn(jax.random.key(2), jnp.arange(len(goals)), jnp.asarray(goals)))
  assert ok.all(), goals[~ok]


def test_parity_with_mujoco(env, reset):
  sys.path.insert(0, os.path.dirname(__file__))  # tests use --import-mode=importlib
  from test_render import _parity
  states = []
  for k in range(3):
    s = reset(jax.random.key(10 + k), jnp.asarray(env.demo_goals(1, [k])[0]))
    states.append((np.asarray(s.data.qpos), np.asarray(s.data.mocap_pos),
                   np.asarray(s.data.mocap_quat), np.asarray(s.geom_rgba)))
  model = copy.copy(env.mj_model)
  _, _, worst = _parity(model, states, 240, 320, model.camera(env.scene.camera).name)
  assert "box" in worst


def test_demo_goals_take_every_step_equally_often():
  # CLIPort's demos are whole six-step sequences: each step is 1/6 of them, the bottom row half
  env = registry.make("stack-block-pyramid-seq-seen-colors")
  goals = env.demo_goals(0, np.arange(6000))
  env.check_goals(goals)
  np.testing.assert_allclose(np.bincount(goals[:, 0], minlength=6) / 6000, 1 / 6, atol=0.02)
  np.testing.assert_allclose(np.bincount(env.goal_kinds(goals)) / 6000, [0.5, 1 / 3, 1 / 6],
                             atol=0.02)
  np.testing.assert_array_equal(env.demo_goals(0, [17, 4]), goals[[17, 4]])
