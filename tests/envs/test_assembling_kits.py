"""assembling-kits-seq: shapes, goals and text, success on hand-built states, oracle episodes,
pixel sizes and renderer parity with MuJoCo GL."""
import os
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

sys.path.insert(0, os.path.dirname(__file__))  # tests use --import-mode=importlib
from unipi_jax.data.generate import make_success_fn  # noqa: E402
from unipi_jax.envs import registry, robot, scene  # noqa: E402
from unipi_jax.envs.tasks.assembling_kits import env as K  # noqa: E402
from unipi_jax.envs.tasks.assembling_kits import shapes as S  # noqa: E402
from unipi_jax.envs.tasks.cliport import colours as C  # noqa: E402

SEEN, UNSEEN = "assembling-kits-seq-seen-colors", "assembling-kits-seq-unseen-colors"
RED, BLUE, ORANGE = (C.NAMES.index(n) for n in ("red", "blue", "orange"))
PENTAGON, CIRCLE, LETTER_E = (S.NAMES.index(n) for n in ("pentagon", "circle", "letter E shape"))


@pytest.fixture(scope="module")
def env():
  return registry.make(SEEN)


def test_shapes_are_flat_centred_and_keep_their_symmetry():
  for i, name in enumerate(S.NAMES):
    lo, hi = scene.parts_bbox(S.parts(i))
    size = hi - lo
    assert abs(size[2] - 2 * S.HZ) < 1e-6 and 0.04 <= size[:2].min() and size[:2].max() <= 0.08, name
    np.testing.assert_allclose(lo + hi, 0.0, atol=1e-6, err_msg=name)
  assert len(S.TRAIN) == 14 and len(S.TEST) == 6 and len(S.SYMMETRY) == 20
  square = S.parts(S.NAMES.index("square"))[0]
  assert square.size[0] == square.size[1]   # a quarter turn maps it onto itself, as its symmetry says


def test_goals_and_instructions(env):
  assert env.config.episode_length == 80 and env.goal_size == 2
  assert env.goal_table().shape == (7 * 14, 2) and set(env.goal_table()[:, 1]) == set(S.TRAIN)
  assert set(env.goal_table("test")[:, 1]) == set(S.TEST)
  assert env.instruction([RED, PENTAGON]) == "put the red pentagon in the pentagon hole"
  every = registry.make(SEEN, split="all")
  assert max(len(every.instruction(g)) for g in every.goal_table()) < 96
  unseen = registry.make(UNSEEN, split="test")
  assert ORANGE in unseen.goal_table()[:, 0] and ORANGE not in env.goal_table()[:, 0]
  a, b = env.demo_goals(3, np.arange(10)), env.demo_goals(3, np.arange(5, 10))
  np.testing.assert_array_equal(a[5:], b)


@pytest.mark.parametrize("goal", [[[ORANGE, PENTAGON]], [[RED, LETTER_E]], [[RED, 20]], [[RED]]])
def test_bad_goals_rejected(env, goal):
  with pytest.raises(ValueError, match="goal|shape"):
    env.check_goals(np.asarray(goal, np.int32))


@pytest.fixture(scope="module")
def reset(env):
  return jax.jit(env.reset)


def _set(env, state, i, pos, yaw):
  qpos = state.data.qpos.at[env._bq[i]].set(jnp.concatenate([jnp.asarray(pos, jnp.float32),
                                                              robot.yaw_quat(jnp.float32(yaw))]))
  return state.replace(data=state.data.replace(qpos=qpos))


def test_reset_scene(env, reset):
  state = reset(jax.random.key(3), jnp.asarray([BLUE, PENTAGON], jnp.int32))
  x = state.task.extra
  pick = int(state.task.pick[0])
  assert pick == PENTAGON % K.NUM_SLOTS and int(x["shape"][pick]) == PENTAGON
  assert int(state.task.colour[pick]) == BLUE and len(set(np.asarray(state.task.colour).tolist())) == 5
  assert set(np.asarray(x["shape"]).tolist()) <= set(S.TRAIN) and not bool(x["done"][pick])
  np.testing.assert_array_equal(env.in_hole(state), x["done"])
  # only the shown shape of each slot and hole is visible
  shown = np.asarray(state.geom_rgba)[:, 3]
  for j in range(K.NUM_SLOTS):
    lo, hi = K.kit_slot(j).ranges[list(K.SLOT_SHAPES[j]).index(int(x["shape"][j]))]
    vis = shown[env._obj_geoms[j]]
    assert (vis[lo:hi] == 1).all() and vis[1:lo].sum() + vis[hi:].sum() == 0
    assert shown[env._hole_geoms[j]].sum() == hi - lo


def test_success_true_and_false(env, reset):
  state = reset(jax.random.key(4), jnp.asarray([RED, PENTAGON], jnp.int32))
  x, pick = state.task.extra, int(state.task.pick[0])
  hole, yaw = x["hole_pos"][pick], float(x["hole_yaw"][pick])
  success = jax.jit(env.success)
  assert not bool(success(state))
  assert bool(success(_set(env, state, pick, hole, yaw + 2 * np.pi / 5)))   # the pentagon's symmetry
  assert not bool(success(_set(env, state, pick, hole, yaw + np.pi / 5)))
  assert not bool(success(_set(env, state, pick, hole + jnp.array([0.011, 0, 0]), yaw)))
  assert not bool(success(_set(env, state, pick, hole, yaw).replace(attached=jnp.int32(pick))))
  circle = reset(jax.random.key(5), jnp.asarray([RED, CIRCLE], jnp.int32))
  p = int(circle.task.pick[0])
  assert bool(success(_set(env, circle, p, circle.task.extra["hole_pos"][p], 1.0)))   # any yaw


@pytest.mark.slow
def test_object_pixels_at_48x64(env):
  fn = jax.jit(jax.vmap(lambda k, g: env.render_output(env.reset(k, g)).seg))
  goals = env.demo_goals(0, np.arange(12))
  seg = np.asarray(fn(jax.random.split(jax.random.key(1), 12), jnp.asarray(goals)))
  px = [np.isin(seg[i], env._obj_geoms[g[1] % K.NUM_SLOTS]).sum() for i, g in enumerate(goals)]
  assert min(px) >= 16, px


@pytest.mark.slow
def test_oracle_succeeds(env):
  goals = env.demo_goals(7, np.arange(8))
  ok = np.asarray(make_success_fn(env)(jax.random.key(2), jnp.arange(8), jnp.asarray(goals)))
  assert ok.all(), goals[~ok]


def _owner_ids(env, seg):
  """seg with every part of an object slot or marker replaced by that body's first geom id."""
  out = seg.copy()
  for geoms in list(env.scene.block_geoms) + list(env.scene.marker_geoms):
    out[np.isin(seg, geoms)] = geoms[0]
  return out


def test_parity_with_mujoco(env):
  """Three kit scenes agree with MuJoCo GL per object and hole (at 480 x 640).

  Compared per body, not per part: the strokes of one shape overlap with tops 0.4 mm apart, which
  MuJoCo GL's depth buffer does not resolve at the camera's 2.5 m (its depth agrees with ours
  to ~5 mm), so inside one shape it may show either stroke.
  """
  import copy
  import mujoco
  from test_render import _mujoco_views
  from unipi_jax.envs import render
  states = jax.tree.map(np.asarray, jax.jit(jax.vmap(env.reset))(
      jax.random.split(jax.random.PRNGKey(10), 3), jnp.asarray(env.demo_goals(2, np.arange(3)))))
  h, w = 480, 640
  for k in range(3):
    model = copy.copy(env.mj_model)
    rgba = states.geom_rgba[k]
    model.geom_group[rgba[:, 3] <= 0] = 3   # MuJoCo's segmentation draws transparent geoms
    model.geom_rgba[:] = rgba
    d = mujoco.MjData(model)
    d.qpos[:], d.mocap_pos[:], d.mocap_quat[:] = (states.data.qpos[k], states.data.mocap_pos[k],
                                                 states.data.mocap_quat[k])
    mujoco.mj_forward(model, d)
    with mujoco.Renderer(model, h, w) as mr:
      _, seg_ref, depth_ref = _mujoco_views(mr, d, "front", with_rgb=False)
    r = render.make_renderer(model, render.RenderConfig(height=h, width=w, camera="front"))
    out = jax.jit(lambda p, m, c, r=r: render.render(r, p, m, c))(
        d.geom_xpos.astype(np.float32), d.geom_xmat.astype(np.float32), rgba)
    seg, seg_ref = _owner_ids(env, np.asarray(out.seg)), _owner_ids(env, seg_ref)
    bodies = [g[0] for g in list(env.scene.block_geoms) + list(env.scene.marker_geoms)]
    for g in bodies:
      a, b = seg_ref == g, seg == g
      if a.sum() >= 20:
        assert (a & b).sum() / (a | b).sum() >= 0.9, (k, model.geom(g).name)
    assert (seg == seg_ref).mean() > 0.98, k
    both = (seg >= 0) & (seg == seg_ref)
    assert np.quantile(np.abs(np.asarray(out.depth) - depth_ref)[both], 0.99) < 5e-3, k
