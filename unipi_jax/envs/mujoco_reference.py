"""The C engine's version of `Env.step` (mujoco.mj_step on the host): a reference, not a simulator.

The physics parity test and the CPU env benchmark compare MJX against it.
"""
import mujoco
import numpy as np

from unipi_jax.envs import robot


def mujoco_step(env, m, d, action, attached=-1, attach_pos=None, attach_quat=None):
  """Host reference of `Env.step` in the C engine (mujoco.mj_step), in place on d.

  Same joint path and held-block overwrite as the MJX step, for a given held
  block (no attach search: suction tests cover that). Used by the parity test
  and the CPU benchmark.
  """
  c, s = env.config, env.scene
  arm = np.asarray(s.arm_qpos_adr)
  q_now = d.qpos[arm].copy()
  target = np.asarray(action[:6], np.float64)
  delta = target - q_now
  scale = min(1.0, c.max_joint_speed * c.control_dt / max(np.max(np.abs(delta)), 1e-9))
  vel = delta * scale / c.control_dt

  def hold(q):
    d.qpos[arm] = q
    if attached >= 0:
      tip, rot = robot.fk_np(q)
      adr, vadr = s.block_qpos_adr[attached], s.block_qvel_adr[attached]
      d.qpos[adr:adr + 3] = tip + rot @ np.asarray(attach_pos)
      d.qpos[adr + 2] = max(d.qpos[adr + 2], s.block_extents[attached][2])
      quat = np.zeros(4)
      mujoco.mju_mat2Quat(quat, rot.ravel())
      mujoco.mju_mulQuat(quat, quat, np.asarray(attach_quat, np.float64))
      d.qpos[adr + 3:adr + 7] = quat
      d.qvel[vadr:vadr + 6] = 0.0

  for k in range(c.substeps):
    q = q_now + (k + 1) / c.substeps * delta * scale
    d.qvel[np.asarray(s.arm_qvel_adr)] = vel
    hold(q)
    mujoco.mj_step(m, d)
  hold(q_now + delta * scale)
  mujoco.mj_kinematics(m, d)
