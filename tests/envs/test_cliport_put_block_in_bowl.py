"""put-block-in-bowl-{seen,unseen}-colors: goals, language, success, oracle, parity, pixel sizes."""
import os
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

sys.path.insert(0, os.path.dirname(__file__))  # tests use --import-mode=importlib
from cliport_checks import object_pixels, oracle_episodes, parity, reset_states, unbatch  # noqa: E402
from unipi_jax.envs import registry  # noqa: E402
from unipi_jax.envs.tasks.cliport import colours as C  # noqa: E402

NAME = "put-block-in-bowl-unseen-colors"
RED, GREEN, ORANGE = (C.NAMES.index(n) for n in ("red", "green", "orange"))


@pytest.fixture(scope="module")
def env():
  return registry.make(NAME)


@pytest.fixture(scope="module")
def states(env):
  return reset_states(env, 6, seed=3)


def test_goals_and_language(env):
  seen = registry.make("put-block-in-bowl-seen-colors", split="test")
  assert env.goal_table().shape == (42, 2) and env.goal_size == 2 and env.GOAL_KINDS == ("all",)
  assert {C.NAMES[i] for i in env.goal_table("test").ravel()} == set(C.EVAL)
  assert {C.NAMES[i] for i in env.goal_table("train").ravel()} == set(C.TRAIN)
  assert {C.NAMES[i] for i in seen.goal_table().ravel()} == set(C.TRAIN)  # seen: train colours always
  assert env.instruction([RED, GREEN]) == "put the red blocks in a green bowl"
  assert all(len(env.instruction(g)) < 96 for g in env.goal_table("all"))
  a = env.demo_goals(7, np.arange(10))
  np.testing.assert_array_equal(a[4:6], env.demo_goals(7, [4, 5]))  # independent of batching
  assert not np.array_equal(a, env.demo_goals(8, np.arange(10)))
  np.testing.assert_array_equal(env.goal_kinds(a), np.zeros(10))
  assert env.config.episode_length == 80
  env.check_demo_length(80)


@pytest.mark.parametrize("goal,match", [([RED, RED], r"row 0 = \[2, 2\]|row 0 = \[1, 1\]"),
                                        ([ORANGE, RED], "not a goal of split 'train'"),
                                        ([[RED, GREEN, 0]], "expected int")])
def test_bad_goals_rejected(env, goal, match):
  with pytest.raises(ValueError, match=match):
    env.check_goals(np.asarray(goal))
  with pytest.raises(ValueError):
    env.reset(jax.random.PRNGKey(0), np.asarray(goal, np.int32).reshape(-1)[:2] if len(np.shape(goal)) == 1
              else np.asarray(goal))
  with pytest.raises(ValueError, match="split"):
    registry.make(NAME, split="novel")
  with pytest.raises(ValueError, match="episode_length"):
    env.check_demo_length(60)


def _place(state, block, xy, env):
  qpos = state.data.qpos.at[env._bq[block, :2]].set(jnp.asarray(xy, jnp.float32))
  return state.replace(data=state.data.replace(qpos=qpos))


def test_success_true_and_false(env, states):
  st = jax.tree.map(jnp.asarray, unbatch(states, 0))
  st = st.replace(block_active=st.block_active.at[1].set(True))  # two goal blocks
  bowl_active = st.task.extra["bowl_active"].at[1].set(True)
  st = st.replace(task=st.task.replace(extra=dict(st.task.extra, bowl_active=bowl_active)))
  m = np.asarray(env.scene.bowl_mocap)
  bowls = np.array(st.data.mocap_pos[m])
  bowls[:, :2] = [[0.4, -0.15], [0.4, 0.15], [0.6, -0.15], [0.6, 0.15]]
  st = st.replace(data=st.data.replace(mocap_pos=st.data.mocap_pos.at[m].set(bowls)))
  success = jax.jit(env.success)
  assert not bool(success(st))
  one = _place(st, 0, bowls[0, :2] + [0.02, 0.0], env)
  assert not bool(success(one))                                       # the second block is out
  both = _place(one, 1, bowls[1, :2] - [0.0, 0.02], env)
  assert bool(success(both))
  assert not bool(success(_place(both, 1, bowls[0, :2] - [0.02, 0.0], env)))  # two in one bowl
  assert not bool(success(_place(both, 1, bowls[1, :2] + [0.035, 0.0], env)))  # beyond pos_eps
  assert not bool(success(_place(both, 0, bowls[2, :2], env)))         # in a distractor bowl
  assert not bool(success(both.replace(attached=jnp.int32(0))))        # held, not resting
  lifted = both.replace(data=both.data.replace(qpos=both.data.qpos.at[env._bq[1, 2]].add(0.03)))
  assert not bool(success(lifted))
  np.testing.assert_array_equal(jax.jit(env.pick_done)(both.replace(
      task=both.task.replace(pick=jnp.asarray([1, -1], jnp.int32)))), [True, True])


def test_scene(env, states):
  t = states.task
  assert (t.colour[:, :2] == t.goal[:, :1]).all() and (t.extra["bowl_colour"][:, :2] == t.goal[:, 1:]).all()
  others = np.concatenate([t.colour[:, 2:], t.extra["bowl_colour"][:, 2:]], 1)
  assert not (others[:, :, None] == t.goal[:, None, :]).any()             # distractors: unnamed colours
  assert (states.block_active[:, 1] <= t.extra["bowl_active"][:, 1]).all()  # blocks <= bowls
  px = object_pixels(env, jax.tree.map(jnp.asarray, states))
  assert px[px >= 0].min() >= 16, px


def test_parity_with_mujoco(env, states):
  worst = parity(env, states, 1)
  assert worst["box"] >= 0.9 and worst["cylinder"] >= 0.9, worst


@pytest.mark.slow
def test_oracle_succeeds(env):
  keys = jax.random.split(jax.random.PRNGKey(11), 8)
  ok, prog, final = oracle_episodes(env, keys)
  assert ok.all(), (ok, np.asarray(final.task.pick))
  assert prog.all()
