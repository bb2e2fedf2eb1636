"""packing-boxes-pairs-{seen,unseen}-colors: goals, language, success, oracle, parity, pixel sizes."""
import os
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

sys.path.insert(0, os.path.dirname(__file__))  # tests use --import-mode=importlib
from cliport_checks import object_pixels, oracle_episodes, parity, reset_states, unbatch  # noqa: E402
from unipi_jax.envs import registry, robot  # noqa: E402
from unipi_jax.envs.tasks.cliport import colours as C  # noqa: E402
from unipi_jax.envs.tasks.cliport import packing  # noqa: E402

NAME = "packing-boxes-pairs-unseen-colors"
BLUE, RED, PINK = (C.NAMES.index(n) for n in ("blue", "red", "pink"))


@pytest.fixture(scope="module")
def env():
  return registry.make(NAME)


@pytest.fixture(scope="module")
def states(env):
  return reset_states(env, 6, seed=4)


def test_goals_and_language(env):
  assert env.goal_table().shape == (42, 2) and env.goal_size == 2
  assert {C.NAMES[i] for i in env.goal_table("val").ravel()} == set(C.EVAL)
  seen = registry.make("packing-boxes-pairs-seen-colors", split="test")
  assert {C.NAMES[i] for i in seen.goal_table().ravel()} == set(C.TRAIN)
  assert env.instruction([BLUE, RED]) == "pack all the blue and red blocks into the brown box"
  assert all(len(env.instruction(g)) < 96 for g in env.goal_table("all"))
  np.testing.assert_array_equal(env.demo_goals(3, np.arange(6))[2:4], env.demo_goals(3, [2, 3]))


@pytest.mark.parametrize("goal,match", [([BLUE, BLUE], "is not a goal"), ([PINK, RED], "split 'train'"),
                                        ([[BLUE]], "expected int")])
def test_bad_goals_rejected(env, goal, match):
  with pytest.raises(ValueError, match=match):
    env.check_goals(np.asarray(goal))
  with pytest.raises(ValueError, match="colour_set"):
    registry.make(NAME, colour_set="novel")


def _put(env, st, block, xy, yaw):
  q = st.data.qpos.at[env._bq[block, :2]].set(jnp.asarray(xy, jnp.float32))
  q = q.at[env._bq[block, 3:]].set(robot.yaw_quat(jnp.float32(yaw)))
  return st.replace(data=st.data.replace(qpos=q))


def test_success_true_and_false(env, states):
  st = jax.tree.map(jnp.asarray, unbatch(states, 0))
  box_pos, box_yaw = packing.box_pose(env, st)
  cells = packing.to_world(jnp.asarray(env._cells), box_pos, box_yaw)
  a, b = np.asarray(st.task.pick)
  success = jax.jit(env.success)
  assert not bool(success(st))
  one = _put(env, st, a, cells[0], box_yaw)
  assert not bool(success(one)) and bool(jax.jit(env.pick_done)(one)[0])
  both = _put(env, one, b, cells[1], box_yaw + np.pi / 2)
  assert bool(success(both))
  hx = env.config.box_inner_half[0]
  edge = packing.to_world(jnp.asarray([[hx, 0.0]]), box_pos, box_yaw)[0]
  assert not bool(success(_put(env, both, b, edge, box_yaw)))             # half over the wall
  hy_b = float(env.block_extents()[b, 1])
  snug = packing.to_world(jnp.asarray([[hx / 2, env.config.box_inner_half[1] - hy_b]]), box_pos, box_yaw)[0]
  assert bool(success(_put(env, both, b, snug, box_yaw)))                  # touching the wall, inside
  assert not bool(success(_put(env, both, b, snug, box_yaw + np.pi / 4)))  # turned: corners poke out
  assert not bool(success(both.replace(attached=jnp.int32(a))))            # held
  # a distractor in the box changes nothing; a block of a named colour outside fails
  c = int([i for i in range(6) if i not in (a, b)][0])
  assert bool(success(_put(env, both, c, cells[0], box_yaw)))
  st2 = both.replace(task=both.task.replace(colour=both.task.colour.at[c].set(both.task.goal[0])))
  assert not bool(success(st2))


def test_scene(env, states):
  t = states.task
  for k in range(len(t.goal)):
    col = t.colour[k]
    assert set(col[t.pick[k]]) == set(t.goal[k])
    others = np.delete(col, t.pick[k])
    assert not np.isin(others, t.goal[k]).any() and np.isin(others, C.index(C.TRAIN)).all()
  px = object_pixels(env, jax.tree.map(jnp.asarray, states))
  assert px[px >= 0].min() >= 16, px


def test_parity_with_mujoco(env, states):
  worst = parity(env, states, 1)
  assert worst["box"] >= 0.9, worst


@pytest.mark.slow
def test_oracle_succeeds(env):
  ok, prog, final = oracle_episodes(env, jax.random.split(jax.random.PRNGKey(12), 8))
  assert ok.all(), (ok, np.asarray(final.task.pick))
  assert prog.all()
