"""tower-of-hanoi-seq: moves, goals and text, success on hand-built states, oracle episodes,
pixel sizes and renderer parity with MuJoCo GL."""
import copy
import os
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from unipi_jax.data.generate import make_success_fn
from unipi_jax.envs import registry
from unipi_jax.envs.tasks.cliport import colours as C
from unipi_jax.envs.tasks.tower_of_hanoi import language as L

SEEN, UNSEEN = "towers-of-hanoi-seq-seen-colors", "towers-of-hanoi-seq-unseen-colors"  # CLIPort's names
RED, BLUE, ORANGE = (C.NAMES.index(n) for n in ("red", "blue", "orange"))


@pytest.fixture(scope="module")
def env():
  return registry.make(SEEN)


def test_moves_are_the_optimal_solution():
  # CLIPort's order: small to the darker side, medium to the middle, small onto it, large across, ...
  np.testing.assert_array_equal(L.MOVES, [[0, 0, 2], [1, 0, 1], [0, 2, 1], [2, 0, 2], [0, 1, 0],
                                          [1, 1, 2], [0, 0, 2]])
  np.testing.assert_array_equal(L.RODS_BEFORE[3], [1, 1, 0])
  for step, (disk, src, _) in enumerate(L.MOVES):  # the moved disk is the top one of its rod
    rods = L.RODS_BEFORE[step]
    assert rods[disk] == src and not (rods[:disk] == src).any()


def test_goals_and_instructions(env):
  assert registry.BUILTIN["tower-of-hanoi-seq-seen-colors"] is type(env)   # the paper's spelling
  assert env.config.episode_length == 80 and env.goal_size == 2
  assert env.goal_table().shape == (7 * 7, 2)
  assert env.instruction([0, RED]) == "move the red ring to the darker brown side"
  assert env.instruction([1, BLUE]) == "move the blue ring to the middle of the stand"
  assert env.instruction([4, RED]) == "move the red ring to the lighter brown side"
  np.testing.assert_array_equal(env.goal_kinds(np.array([[0, RED], [1, RED], [3, RED]])), [0, 1, 2])
  a, b = env.demo_goals(3, np.arange(10)), env.demo_goals(3, np.arange(5, 10))
  np.testing.assert_array_equal(a[5:], b)
  unseen = registry.make(UNSEEN, split="test")
  assert ORANGE in unseen.goal_table()[:, 1] and ORANGE not in env.goal_table()[:, 1]


@pytest.mark.parametrize("goal,match", [
    ([[7, RED]], "step 7"), ([[0, ORANGE]], "not one of this task's colours"), ([[0, RED, 1]], "shape")])
def test_bad_goals_rejected(env, goal, match):
  with pytest.raises(ValueError, match=match):
    env.check_goals(np.asarray(goal, np.int32))
  with pytest.raises(ValueError, match=match):
    env.reset(jax.random.key(0), np.asarray(goal, np.int32)[0])


@pytest.fixture(scope="module")
def reset(env):
  return jax.jit(env.reset)


def _move(env, state, i, pos):
  qpos = state.data.qpos.at[env._bq[i, :3]].set(jnp.asarray(pos, jnp.float32))
  return state.replace(data=state.data.replace(qpos=qpos))


def test_success_true_and_false(env, reset):
  state = reset(jax.random.key(0), jnp.asarray([3, RED], jnp.int32))  # the large disk to the far side
  t = state.task
  assert int(t.pick[0]) == 2 and int(t.colour[2]) == RED and len(set(np.asarray(t.colour).tolist())) == 3
  target = np.asarray(t.extra["target"])
  np.testing.assert_allclose(target[2, 2], 0.0075, atol=1e-6)             # onto the empty rod
  np.testing.assert_allclose(target[0], target[1] + [0, 0, 0.015], atol=1e-6)  # small on medium
  success = jax.jit(env.success)
  assert not bool(success(state))
  done = _move(env, state, 2, target[2])
  assert bool(success(done))
  assert not bool(success(done.replace(attached=jnp.int32(2))))
  assert not bool(success(_move(env, state, 2, target[2] + [0.0, 0.011, 0.0])))
  assert not bool(success(_move(env, state, 2, target[2] + [0.0, 0.0, 0.015])))  # not down
  assert not bool(success(_move(env, done, 0, target[0] + [0.03, 0.0, -0.015])))  # small knocked off


def test_disk_pixels_at_48x64(env):
  """The disk to move (always the top of its rod) covers >= 16 px of the first frame."""
  fn = jax.jit(jax.vmap(lambda k, g: env.render_output(env.reset(k, g)).seg))
  goals = np.asarray([[s, RED] for s in range(7)] * 2, np.int32)
  seg = np.asarray(fn(jax.random.split(jax.random.key(1), len(goals)), jnp.asarray(goals)))
  px = [(seg[i] == env.scene.block_geom[L.MOVES[g[0], 0]]).sum() for i, g in enumerate(goals)]
  assert min(px) >= 16, px


@pytest.mark.slow
def test_oracle_succeeds(env):
  goals = np.asarray([[s, RED] for s in range(7)] + [[0, BLUE]], np.int32)
  ok = np.asarray(make_success_fn(env)(jax.random.key(2), jnp.arange(8), jnp.asarray(goals)))
  assert ok.all(), goals[~ok]


def test_parity_with_mujoco(env, reset):
  sys.path.insert(0, os.path.dirname(__file__))  # tests use --import-mode=importlib
  from test_render import _parity
  states = []
  for k in range(3):
    s = reset(jax.random.key(10 + k), jnp.asarray([2 * k, RED], jnp.int32))
    states.append((np.asarray(s.data.qpos), np.asarray(s.data.mocap_pos),
                   np.asarray(s.data.mocap_quat), np.asarray(s.geom_rgba)))
  model = copy.copy(env.mj_model)
  _, _, worst = _parity(model, states, 240, 320, model.camera(env.scene.camera).name)
  assert "cylinder" in worst and "box" in worst


def test_demo_goals_take_every_move_equally_often():
  env = registry.make("tower-of-hanoi-seq-seen-colors")
  goals = env.demo_goals(1, np.arange(7000))
  env.check_goals(goals)
  np.testing.assert_allclose(np.bincount(goals[:, 0], minlength=7) / 7000, 1 / 7, atol=0.02)
  np.testing.assert_array_equal(env.demo_goals(1, [9, 2]), goals[[9, 2]])
