"""packing-{seen,unseen}-google-objects-{seq,group}: goals, language, success, oracle, parity, pixels."""
import os
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

sys.path.insert(0, os.path.dirname(__file__))  # tests use --import-mode=importlib
from cliport_checks import object_pixels, oracle_episodes, parity, reset_states, unbatch  # noqa: E402
from unipi_jax.envs import registry, robot  # noqa: E402
from unipi_jax.envs.tasks.cliport import objects as O  # noqa: E402
from unipi_jax.envs.tasks.cliport import packing  # noqa: E402

SEQ, GROUP = "packing-unseen-google-objects-seq", "packing-seen-google-objects-group"


@pytest.fixture(scope="module")
def seq():
  return registry.make(SEQ)


@pytest.fixture(scope="module")
def group():
  return registry.make(GROUP)


@pytest.fixture(scope="module")
def states(seq, group):
  return {"seq": reset_states(seq, 6, seed=5), "group": reset_states(group, 6, seed=6)}


def test_object_set_and_split():
  assert len(O.NAMES) >= 20 and len(set(O.NAMES)) == len(O.NAMES)
  assert set(O.UNSEEN_TRAIN) | set(O.UNSEEN_TEST) == set(O.NAMES)
  assert not set(O.UNSEEN_TRAIN) & set(O.UNSEEN_TEST)
  for n, shape in O.SHAPES.items():
    e = shape.extents
    assert abs(e[2] - O.H) < 1e-9 and min(e[:2]) >= 0.02 - 1e-9, n  # 4 cm tall, >= 4 cm across
  assert O.object_names("seen", "test") == O.NAMES
  assert O.object_names("unseen", "val") == O.UNSEEN_TEST


def test_goals_and_language(seq, group):
  assert seq.goal_table().shape == (len(O.UNSEEN_TRAIN), 1) and seq.goal_size == 1
  assert {O.NAMES[i] for i in seq.goal_table("test").ravel()} == set(O.UNSEEN_TEST)
  assert group.goal_table("test").shape == (len(O.NAMES), 1)
  mug = O.NAMES.index("white mug")
  assert seq.instruction([mug]) == "pack the white mug in the brown box"
  assert group.instruction([mug]) == "pack all the white mug objects in the brown box"
  assert all(len(group.instruction(g)) < 96 for g in group.goal_table())
  np.testing.assert_array_equal(seq.demo_goals(1, np.arange(5))[3:], seq.demo_goals(1, [3, 4]))


def test_bad_goals_rejected(seq):
  test_only = O.NAMES.index(O.UNSEEN_TEST[0])
  with pytest.raises(ValueError, match=r"row 0 = \[%d\] is not a goal of split 'train'" % test_only):
    seq.check_goals(np.asarray([[test_only]]))
  with pytest.raises(ValueError, match="expected int"):
    seq.check_goals(np.asarray([[1, 2]]))
  with pytest.raises(ValueError, match="not a goal"):
    seq.reset(jax.random.PRNGKey(0), np.asarray([99], np.int32))
  with pytest.raises(ValueError, match="object_set"):
    registry.make(SEQ, object_set="novel")


def test_scenes(seq, group, states):
  s = states["seq"].task
  assert (s.extra["shown"][:, 0] == s.goal[:, 0]).all() and (s.pick[:, 0] == 0).all()
  assert all(len(set(r)) == 5 for r in s.extra["shown"])                 # seq: five names
  g = states["group"].task
  assert (g.extra["shown"][:, :2] == g.goal).all() and (g.extra["shown"][:, 2:] != g.goal).all()
  assert (g.extra["shown"][:, 2] == g.extra["shown"][:, 3]).all()        # a distractor kind, twice
  assert set(np.unique(s.extra["shown"])) <= {O.NAMES.index(n) for n in O.UNSEEN_TRAIN}
  for env, st in ((seq, states["seq"]), (group, states["group"])):
    px = object_pixels(env, jax.tree.map(jnp.asarray, st))
    assert px[px >= 0].min() >= 16, px


def _put(env, st, block, xy, yaw):
  q = st.data.qpos.at[env._bq[block, :2]].set(jnp.asarray(xy, jnp.float32))
  q = q.at[env._bq[block, 3:]].set(robot.yaw_quat(jnp.float32(yaw)))
  return st.replace(data=st.data.replace(qpos=q))


def test_success_true_and_false(group, seq, states):
  st = jax.tree.map(jnp.asarray, unbatch(states["group"], 0))
  box_pos, box_yaw = packing.box_pose(group, st)
  cells = packing.to_world(jnp.asarray(group._cells), box_pos, box_yaw)
  ok = jax.jit(group.success)
  assert not bool(ok(st))
  one = _put(group, st, 0, cells[0], box_yaw)
  assert not bool(ok(one))                                                # one of two named objects
  both = _put(group, one, 1, cells[3], box_yaw + np.pi / 2)
  assert bool(ok(both))
  assert bool(ok(_put(group, both, 2, cells[1], box_yaw)))               # a distractor inside: fine
  assert not bool(ok(_put(group, both, 1, box_pos[:2] + 0.2, box_yaw)))  # out of the box
  assert not bool(ok(both.replace(attached=jnp.int32(1))))
  s = jax.tree.map(jnp.asarray, unbatch(states["seq"], 0))
  seq_ok = jax.jit(seq.success)
  assert not bool(seq_ok(s))
  done = _put(seq, s, 0, s.task.place_pos[0, :2], packing.box_pose(seq, s)[1])  # the oracle's cell
  assert bool(seq_ok(done)) and bool(jax.jit(seq.pick_done)(done).all())


def test_parity_with_mujoco(seq, group, states):
  worst = parity(seq, states["seq"], 1)
  worst_g = parity(group, states["group"], 1)
  assert worst["box"] >= 0.9 and worst_g["box"] >= 0.9, (worst, worst_g)


@pytest.mark.slow
@pytest.mark.parametrize("which", ["seq", "group"])
def test_oracle_succeeds(seq, group, which):
  env = {"seq": seq, "group": group}[which]
  ok, prog, final = oracle_episodes(env, jax.random.split(jax.random.PRNGKey(13), 8))
  assert ok.all(), (ok, np.asarray(final.task.pick))
  assert prog.all()
