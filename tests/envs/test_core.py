"""Env core: validation, reset layouts, suction attach/follow/release, resting drift, no NaN.

All MJX tests share one env (default "blocks" config), batch 4 and one jitted
reset and step, so the suite compiles each only once (the parity test uses the
same shapes and hits the persistent compile cache).
"""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from unipi_jax import envs
from unipi_jax.envs import robot

B = 4


@pytest.fixture(scope="module")
def start(fns):
  return fns[0](jax.random.split(jax.random.PRNGKey(0), B))


def _drive(step, state, q, suction, n):
  action = jnp.concatenate([jnp.asarray(q, jnp.float32), jnp.full((B, 1), float(suction))], axis=1)
  for _ in range(n):
    state = step(state, action)
  return state


def test_make_validates_overrides():
  with pytest.raises(ValueError, match="bogus"):
    envs.make("blocks", bogus=1)
  with pytest.raises(ValueError, match="no_such_env"):
    envs.make("no_such_env")
  with pytest.raises(ValueError, match="substeps"):
    envs.make_config("blocks", substeps=0)
  with pytest.raises(ValueError, match="timestep"):
    envs.make_config("blocks", timestep=-0.01)
  with pytest.raises(ValueError, match="region_lo"):
    envs.make_config("blocks", region_lo=(0.8, 0.0))
  assert "blocks" in envs.names()
  assert envs.make_config("blocks", num_blocks=2).num_blocks == 2


def test_reset_layout(env, start):
  c, s = env.config, env.scene
  assert start.data.qpos.shape == (B, 6 + 7 * c.num_blocks)
  assert start.geom_rgba.shape == (B, s.ngeom, 4)
  np.testing.assert_allclose(start.data.qpos[:, :6], np.tile(robot.HOME_Q, (B, 1)), atol=1e-6)
  blocks = np.asarray(env.block_pos(start))
  assert np.all(blocks[..., 0] >= c.region_lo[0]) and np.all(blocks[..., 0] <= c.region_hi[0])
  assert np.all(blocks[..., 1] >= c.region_lo[1]) and np.all(blocks[..., 1] <= c.region_hi[1])
  np.testing.assert_allclose(blocks[..., 2], c.block_half, atol=1e-6)
  bowls = np.asarray(start.data.mocap_pos[:, list(s.bowl_mocap), :2])
  box = np.asarray(start.data.mocap_pos[:, s.box_mocap, :2])
  box_r = np.hypot(*c.box_inner_half) + 2 * c.box_wall_half[0]
  for b in range(B):
    xy = np.concatenate([box[b][None], bowls[b], blocks[b, :, :2]])
    r = np.array([box_r] + [c.bowl_radius] * c.num_bowls + [np.sqrt(2) * c.block_half] * c.num_blocks)
    gap = np.linalg.norm(xy[:, None] - xy[None], axis=-1) - r[:, None] - r[None]
    assert np.all(gap[~np.eye(len(r), dtype=bool)] >= c.placement_margin - 1e-5)
  assert len({tuple(np.round(blocks[b, 0], 4)) for b in range(B)}) == B  # layouts differ
  np.testing.assert_allclose(np.asarray(start.data.geom_xpos[:, s.block_geom[0]]), blocks[:, 0], atol=1e-6)
  assert np.all(start.attached == -1) and np.all(start.step == 0)


def test_suction_attach_follow_release(env, fns, start):
  step = fns[1]
  h = env.config.block_half
  c = np.asarray(env.block_pos(start))[:, 0]
  rot = jax.vmap(robot.top_down_rot)(jnp.zeros(B))
  ik = jax.jit(jax.vmap(robot.ik))
  up = jnp.asarray([0, 0, h + 0.10])
  q_above = ik(c + up, rot, jnp.tile(jnp.asarray(robot.HOME_Q), (B, 1)))
  q_grasp = ik(c + jnp.asarray([0, 0, h + 0.003]), rot, q_above)
  q_lift = ik(c + jnp.asarray([0, 0, h + 0.15]), rot, q_above)
  s = _drive(step, start, q_above, 0, 14)
  assert np.all(s.attached == -1)
  s = _drive(step, s, q_grasp, 1, 3)
  np.testing.assert_array_equal(s.attached, 0)
  s = _drive(step, s, q_lift, 1, 3)
  np.testing.assert_array_equal(s.attached, 0)
  tip, trot = jax.vmap(robot.fk)(env.arm_qpos(s))
  held = np.asarray(env.block_pos(s))[:, 0]
  expect = np.asarray(tip + jnp.einsum("bij,bj->bi", trot, s.attach_pos))
  np.testing.assert_allclose(held, expect, atol=1e-3)
  assert np.all(held[:, 2] > h + 0.12)
  np.testing.assert_allclose(held[:, :2], c[:, :2], atol=2e-3)
  others = np.asarray(env.block_pos(s))[:, 1:]
  np.testing.assert_allclose(others, np.asarray(env.block_pos(start))[:, 1:], atol=1e-3)
  s = _drive(step, s, q_lift, 0, 10)
  assert np.all(s.attached == -1)
  dropped = np.asarray(env.block_pos(s))[:, 0]
  np.testing.assert_allclose(dropped[:, 2], h, atol=1e-3)
  np.testing.assert_allclose(dropped[:, :2], held[:, :2], atol=5e-3)
  qv = np.asarray(s.data.qvel)[:, env.scene.block_qvel_adr[0]:env.scene.block_qvel_adr[0] + 3]
  assert np.all(np.abs(qv) < 1e-2)


def test_resting_blocks_do_not_drift(env, fns, start):
  s = _drive(fns[1], start, np.tile(robot.HOME_Q, (B, 1)), 0, 200)
  moved = np.linalg.norm(np.asarray(env.block_pos(s)) - np.asarray(env.block_pos(start)), axis=-1)
  assert moved.max() < 1e-3, moved.max()
  np.testing.assert_allclose(env.arm_qpos(s), np.tile(robot.HOME_Q, (B, 1)), atol=1e-5)


def test_random_episodes_stay_finite(env, fns):
  reset, step = fns
  rng = np.random.default_rng(3)
  for episode in range(3):
    s = reset(jax.random.split(jax.random.PRNGKey(10 + episode), B))
    for _ in range(20):
      q = np.asarray(robot.HOME_Q) + rng.normal(0, 0.6, (B, 6))
      a = np.concatenate([q, rng.uniform(0, 1, (B, 1))], axis=1).astype(np.float32)
      s = step(s, a)
    qpos = np.asarray(s.data.qpos)
    assert np.all(np.isfinite(qpos)) and np.all(np.isfinite(np.asarray(s.data.geom_xpos)))
    blocks = np.asarray(env.block_pos(s))
    assert np.all(blocks[..., 2] > env.config.block_half - 3e-3)
    assert np.all(np.abs(blocks[..., :2]) < 2.0)


def test_render_hook_hides_parked_blocks(env, start):
  state = jax.tree.map(lambda x: x[0], start)
  state = env.apply_layout(state.replace(block_active=jnp.asarray([False, True, True, True])),
                           env.sample_layout(jax.random.PRNGKey(1)))
  from mujoco import mjx
  state = state.replace(data=mjx.kinematics(env.mjx_model, state.data))
  out = jax.jit(env.render_output)(state)
  assert out.rgb.shape == (env.config.height, env.config.width, 3) and out.rgb.dtype == jnp.uint8
  seg = np.asarray(out.seg)
  s = env.scene
  assert float(state.geom_rgba[s.block_geom[0], 3]) == 0.0
  np.testing.assert_allclose(env.block_pos(state)[0], s.park_block_pos[0], atol=1e-6)
  assert not np.any(seg == s.block_geom[0])
  assert any(np.any(seg == g) for g in s.block_geom[1:])
  assert np.any(seg == s.table_geom)  # the arm at home is above the frame (near-top-down camera)


def _dot_precisions(jaxpr, out):
  for eqn in jaxpr.eqns:
    if eqn.primitive.name == "dot_general":
      out.append(eqn.params["precision"])
    for value in eqn.params.values():
      for sub in value if isinstance(value, (tuple, list)) else [value]:
        inner = getattr(sub, "jaxpr", sub)
        if hasattr(inner, "eqns"):
          _dot_precisions(inner, out)
  return out


def test_physics_ik_and_oracle_matmuls_are_float32():
  """No TF32 in reset/step/IK/oracle, whatever the outer transformation (GPU default is TF32)."""
  from unipi_jax.envs.tasks.paint_place import oracle
  task = envs.make("paint_place", height=12, width=16)
  s = task.reset(jax.random.key(0))
  rot = robot.top_down_rot(0.0)
  traced = {
      "reset": jax.make_jaxpr(jax.vmap(task.reset))(jax.random.split(jax.random.key(0), 2)),
      "step": jax.make_jaxpr(task.step)(s, jnp.zeros(7)),
      "ik": jax.make_jaxpr(lambda t: robot.ik(t, rot, robot.HOME_Q))(jnp.zeros(3)),
      "oracle": jax.make_jaxpr(jax.jit(lambda st: oracle.oracle_action(task, st)))(s)}
  highest = (jax.lax.Precision.HIGHEST, jax.lax.Precision.HIGHEST)
  for name, closed in traced.items():
    found = _dot_precisions(closed.jaxpr, [])
    assert found, name
    assert all(p == highest for p in found), (name, set(found))
  plain = _dot_precisions(jax.make_jaxpr(lambda a: a @ a)(jnp.ones((2, 2))).jaxpr, [])
  assert plain == [None]  # the setting is scoped to the env, not global


def test_matmul_precision_is_configurable_and_validated():
  fast = envs.make("blocks", matmul_precision="default")
  s = fast.reset(jax.random.key(0))
  assert set(_dot_precisions(jax.make_jaxpr(fast.step)(s, jnp.zeros(7)).jaxpr, [])) == {None}
  with pytest.raises(ValueError, match="matmul_precision='fp64'"):
    envs.make("blocks", matmul_precision="fp64")


def test_contact_attaches_the_nearest_block_despite_tip_error(env, fns, start):
  """Paper A.4's contact rule: the nearest block attaches, centred under the tip, even when the
  tool is 1.5 cm off sideways and 1 cm high; a tip 4 cm above the block grasps nothing."""
  step = fns[1]
  h = env.config.block_half
  c = np.asarray(env.block_pos(start))[:, 0]
  rot = jax.vmap(robot.top_down_rot)(jnp.zeros(B))
  ik = jax.jit(jax.vmap(robot.ik))
  home = jnp.tile(jnp.asarray(robot.HOME_Q), (B, 1))
  q_above = ik(c + jnp.asarray([0.015, 0.0, h + 0.10]), rot, home)
  q_high = ik(c + jnp.asarray([0.015, 0.0, h + 0.04]), rot, q_above)
  q_off = ik(c + jnp.asarray([0.015, 0.0, h + 0.01]), rot, q_above)
  s = _drive(step, start, q_above, 0, 14)
  s = _drive(step, s, q_high, 1, 3)
  assert np.all(s.attached == -1)  # 4 cm above the top face: out of reach
  s = _drive(step, s, q_off, 1, 3)
  np.testing.assert_array_equal(s.attached, 0)
  tip, _ = jax.vmap(robot.fk)(env.arm_qpos(s))
  held = np.asarray(env.block_pos(s))[:, 0]
  np.testing.assert_allclose(held, np.asarray(tip) - np.asarray([0.0, 0.0, h]), atol=2e-3)
