"""MJX control step against the C engine (mujoco.mj_step) on the same scene and inputs.

`mujoco_reference.mujoco_step` runs the same kinematic joint path and held-block overwrite
with `mujoco.mj_step` in float64; the MJX step (float32) must agree on qpos.
Arm joints, a held block and a block in free fall agree to float32
precision. Blocks in contact agree to 2 mm: MJX's box-plane contact lets a
resting block sink 1.4 mm deeper than the C engine in the first control step
(measured; the same with 2 or 6 Newton iterations, so it is not solver
convergence) before it recovers. A block dropped level lands in both engines
and its rest height is compared (a block dropped on a corner, tilted 0.4 rad,
sank 9 mm in MJX against 3 mm in C and tumbled differently: not tested here).
"""
import jax
import jax.numpy as jnp
import numpy as np

from unipi_jax.envs import mujoco_reference, robot

B = 4


def _unbatch(tree, b):
  return jax.tree.map(lambda x: x[b], tree)


def _drop_block0(env, state):
  """Lifts block 0 of every scene 5 cm (level), so it falls during the test."""
  adr = env.scene.block_qpos_adr[0]
  qpos = state.data.qpos.at[:, adr + 2].add(0.05)
  return state.replace(data=state.data.replace(qpos=qpos))


def test_step_matches_mj_step(env, fns):
  reset, step = fns
  state = _drop_block0(env, reset(jax.random.split(jax.random.PRNGKey(5), B)))
  refs = [env.to_mujoco(_unbatch(state, b)) for b in range(B)]
  rng = np.random.default_rng(0)
  arm = list(env.scene.arm_qpos_adr)
  for k in range(6):
    q = np.asarray(robot.HOME_Q) + rng.normal(0, 0.3, (B, 6))
    action = np.concatenate([q, np.zeros((B, 1))], axis=1).astype(np.float32)
    state = step(state, action)
    for b, (m, d) in enumerate(refs):
      mujoco_reference.mujoco_step(env, m, d, action[b])
      qpos = np.asarray(state.data.qpos[b])
      np.testing.assert_allclose(qpos[arm], d.qpos[arm], atol=1e-5)
      arm_geoms = list(env.scene.arm_geoms)
      np.testing.assert_allclose(np.asarray(state.data.geom_xpos[b])[arm_geoms],
                                 d.geom_xpos[arm_geoms], atol=1e-5)
      if k == 0:  # block 0 is still in free fall (3 cm of its 5 cm drop)
        adr = env.scene.block_qpos_adr[0]
        assert d.qpos[adr + 2] > env.config.block_half + 0.01
        np.testing.assert_allclose(qpos[adr:adr + 7], d.qpos[adr:adr + 7], atol=1e-5)
      rest = slice(env.scene.block_qpos_adr[1], None)  # blocks 1.. rest on the table
      np.testing.assert_allclose(qpos[rest], d.qpos[rest], atol=2e-3, err_msg=f"step {k} scene {b}")
  # The dropped block has landed; both engines bring it to rest at the same height.
  adr = env.scene.block_qpos_adr[0]
  for b, (_, d) in enumerate(refs):
    mjx_z = float(state.data.qpos[b, adr + 2])
    assert abs(mjx_z - d.qpos[adr + 2]) < 3e-3, (b, mjx_z, d.qpos[adr + 2])
  falling = [d.qpos[env.scene.block_qpos_adr[0] + 2] for _, d in refs]
  np.testing.assert_allclose(falling, env.config.block_half, atol=2e-3)  # it did land


def test_held_block_matches_mj_step(env, fns):
  reset, step = fns
  state = reset(jax.random.split(jax.random.PRNGKey(6), B))
  apos = jnp.asarray([0.0, 0.0, env.config.block_half + 0.002])
  aquat = jnp.asarray(robot.yaw_quat(jnp.float32(0.4)))
  state = state.replace(attached=jnp.full(B, 1, jnp.int32), attach_pos=jnp.tile(apos, (B, 1)),
                        attach_quat=jnp.tile(aquat, (B, 1)))
  refs = [env.to_mujoco(_unbatch(state, b)) for b in range(B)]
  q = np.asarray(robot.HOME_Q) + np.array([0.2, 0.1, -0.1, 0.0, 0.0, 0.3])
  action = np.tile(np.concatenate([q, [1.0]]), (B, 1)).astype(np.float32)
  for _ in range(2):
    state = step(state, action)
    for b, (m, d) in enumerate(refs):
      mujoco_reference.mujoco_step(env, m, d, action[b], attached=1, attach_pos=np.asarray(apos),
                       attach_quat=np.asarray(aquat))
      held = slice(env.scene.block_qpos_adr[1], env.scene.block_qpos_adr[1] + 7)
      np.testing.assert_allclose(np.asarray(state.data.qpos[b])[:6], d.qpos[:6], atol=1e-5)
      np.testing.assert_allclose(np.asarray(state.data.qpos[b])[held], d.qpos[held], atol=5e-5)
      np.testing.assert_allclose(np.asarray(state.data.qpos[b]), d.qpos, atol=2e-3)
  np.testing.assert_array_equal(state.attached, 1)
  tip = np.asarray(jax.vmap(robot.fk)(env.arm_qpos(state))[0])
  held = np.asarray(env.block_pos(state))[:, 1]
  np.testing.assert_allclose(np.linalg.norm(held - tip, axis=1), float(apos[2]), atol=1e-5)
