"""UR5e-like 6-DOF arm with a suction tool: kinematics, inverse kinematics, joint controller.

The arm follows the standard Denavit-Hartenberg convention of the UR5e
(frame i+1 = frame i * Rz(q_i) * Tz(d_i) * Tx(a_i) * Rx(alpha_i)). The MJCF body
chain in `arm_xml` is built from the same table, so `fk` agrees with MuJoCo's own
`site_xpos` / `site_xmat` of the tool tip to float precision (tested).

The base is mounted at `BASE_POS` rotated by pi about z so that q1 = 0 points the
arm along +x, toward the table workspace.

Arm links are visual only (contype = conaffinity = 0): the arm never collides
with anything. The joints are driven kinematically (`joint_path`), so arm dynamics
never feed back into the scene; a held block follows the tool through `core.py`.
"""
import jax
import jax.numpy as jnp
import numpy as np

from unipi_jax.envs.precision import full_precision

# UR5e Denavit-Hartenberg parameters (metres, radians).
D = (0.1625, 0.0, 0.0, 0.1333, 0.0997, 0.0996)
A = (0.0, -0.425, -0.3922, 0.0, 0.0, 0.0)
ALPHA = (np.pi / 2, 0.0, 0.0, np.pi / 2, -np.pi / 2, 0.0)

BASE_POS = (0.0, 0.0, 0.0)
BASE_YAW = np.pi
TOOL_LENGTH = 0.07  # flange to suction tip along the flange z axis
TOOL_RADIUS = 0.012
JOINT_NAMES = tuple(f"joint{i + 1}" for i in range(6))
TIP_SITE = "tool_tip"

# Elbow up, wrist down, tool pointing at the table near (0.45, 0, 0.25).
HOME_Q = (0.0, -1.9, 1.9, -1.5708, -1.5708, 0.0)
TOOL_YAW = -np.pi / 2  # the home pose's tool yaw (tool x along -y); demos keep it


def _rz(t):
  c, s = jnp.cos(t), jnp.sin(t)
  z, o = jnp.zeros_like(t), jnp.ones_like(t)
  return jnp.stack([jnp.stack([c, -s, z]), jnp.stack([s, c, z]), jnp.stack([z, z, o])])


def _rx_np(t):
  c, s = np.cos(t), np.sin(t)
  return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def link_frames(q):
  """World frames after each joint rotation (joint origins and axes) and the tip.

  Args:
    q: float[6] joint angles.

  Returns:
    (origins float[6, 3], axes float[6, 3], tip_pos float[3], tip_rot float[3, 3]):
    origin and z axis of each joint, then the suction tip pose.
  """
  q = jnp.asarray(q, jnp.float32)
  rot = _rz(jnp.float32(BASE_YAW))
  pos = jnp.asarray(BASE_POS, jnp.float32)
  origins, axes = [], []
  for i in range(6):
    origins.append(pos)
    axes.append(rot[:, 2])
    rot = rot @ _rz(q[i])
    pos = pos + rot @ jnp.asarray([A[i], 0.0, D[i]], jnp.float32)
    rot = rot @ jnp.asarray(_rx_np(ALPHA[i]), jnp.float32)
  tip = pos + rot[:, 2] * TOOL_LENGTH
  return jnp.stack(origins), jnp.stack(axes), tip, rot


def fk(q):
  """Suction tip pose: (pos float[3], rot float[3, 3]) for joint angles q float[6]."""
  _, _, tip, rot = link_frames(q)
  return tip, rot


def fk_np(q):
  """NumPy float64 version of `fk` for host-side reference code."""
  def rz(t):
    c, s = np.cos(t), np.sin(t)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
  rot, pos = rz(BASE_YAW), np.asarray(BASE_POS, float)
  for i in range(6):
    rot = rot @ rz(q[i])
    pos = pos + rot @ np.array([A[i], 0.0, D[i]])
    rot = rot @ _rx_np(ALPHA[i])
  return pos + rot[:, 2] * TOOL_LENGTH, rot


def jacobian(q):
  """Geometric 6x6 Jacobian of the tip (rows: linear velocity, angular velocity)."""
  origins, axes, tip, _ = link_frames(q)
  jv = jnp.cross(axes, tip[None] - origins)
  return jnp.concatenate([jv.T, axes.T], axis=0)


def top_down_rot(yaw):
  """Tool rotation pointing straight down (tool z = -world z), tool x at angle yaw."""
  c, s = jnp.cos(yaw), jnp.sin(yaw)
  z, o = jnp.zeros_like(c), jnp.ones_like(c)
  return jnp.stack([jnp.stack([c, s, z]), jnp.stack([s, -c, z]), jnp.stack([z, z, -o])])


def rot_error(rot_target, rot):
  """Rotation vector (world frame) taking rot to rot_target, float[3]."""
  r = rot_target @ rot.T
  v = 0.5 * jnp.stack([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
  cos = jnp.clip(0.5 * (jnp.trace(r) - 1.0), -1.0, 1.0)
  sin = jnp.linalg.norm(v)
  angle = jnp.arctan2(sin, cos)
  scale = jnp.where(sin > 1e-6, angle / jnp.maximum(sin, 1e-6), 1.0)
  return v * scale


def spd_solve(a, b):
  """x with a @ x = b for a small symmetric positive definite a float[n, n], b float[n].

  Cholesky factorisation and both triangular solves unrolled over n in Python:
  elementwise ops only, no LAPACK/cuSOLVER custom call and no inner pivoting loop,
  so it batches under vmap as plain vector arithmetic inside the env's scans.
  """
  n = a.shape[-1]
  low = [[None] * n for _ in range(n)]
  for i in range(n):
    for j in range(i + 1):
      s = a[i, j] - sum((low[i][k] * low[j][k] for k in range(j)), jnp.zeros((), a.dtype))
      low[i][j] = jnp.sqrt(jnp.maximum(s, 1e-30)) if i == j else s / low[j][j]
  y = []
  for i in range(n):
    y.append((b[i] - sum((low[i][k] * y[k] for k in range(i)), jnp.zeros((), a.dtype))) / low[i][i])
  x = [None] * n
  for i in reversed(range(n)):
    x[i] = (y[i] - sum((low[k][i] * x[k] for k in range(i + 1, n)), jnp.zeros((), a.dtype))) / low[i][i]
  return jnp.stack(x)


@full_precision
def ik(target_pos, target_rot, q_init, *, iterations=40, damping=1e-3, max_step=0.4):
  """Damped least-squares IK with a fixed number of iterations (jittable, vmappable).

  Args:
    target_pos: float[3] tip position.
    target_rot: float[3, 3] tip rotation (e.g. `top_down_rot(yaw)`).
    q_init: float[6] seed; the solution stays on the seed's branch (elbow/wrist).
    iterations: Gauss-Newton steps.
    damping: DLS damping lambda (rad/m units mixed; small = close to Gauss-Newton).
    max_step: joint step norm cap per iteration (rad), for robustness far from target.

  Returns:
    float[6] joint angles.
  """
  target_pos = jnp.asarray(target_pos, jnp.float32)
  target_rot = jnp.asarray(target_rot, jnp.float32)

  def body(_, q):
    pos, rot = fk(q)
    err = jnp.concatenate([target_pos - pos, rot_error(target_rot, rot)])
    jac = jacobian(q)
    jjt = jac @ jac.T + (damping ** 2) * jnp.eye(6)
    dq = jac.T @ spd_solve(jjt, err)
    norm = jnp.linalg.norm(dq)
    return q + dq * jnp.minimum(1.0, max_step / jnp.maximum(norm, 1e-9))

  return jax.lax.fori_loop(0, iterations, body, jnp.asarray(q_init, jnp.float32))


def joint_path(q_now, q_target, max_delta, substeps):
  """Joint-space controller for one control step.

  Moves in a straight line in joint space toward q_target, scaled so that no
  joint moves more than max_delta (rad) in the control step; what is left of an
  infeasible move at the end of the step is dropped (a one-step time-out).

  Returns:
    float[substeps, 6] joint positions at the end of each substep (the last row is
    where the control step ends).
  """
  delta = q_target - q_now
  scale = jnp.minimum(1.0, max_delta / jnp.maximum(jnp.max(jnp.abs(delta)), 1e-9))
  frac = jnp.arange(1, substeps + 1, dtype=jnp.float32) / substeps
  return q_now[None] + frac[:, None] * (delta * scale)[None]


def _capsule(name, p0, p1, r, rgba):
  return (f'<geom name="{name}" type="capsule" fromto="{_v(p0)} {_v(p1)}" size="{r}" '
          f'rgba="{_v(rgba)}" contype="0" conaffinity="0" mass="0.5"/>')


def _cyl(name, p0, p1, r, rgba):
  return (f'<geom name="{name}" type="cylinder" fromto="{_v(p0)} {_v(p1)}" size="{r}" '
          f'rgba="{_v(rgba)}" contype="0" conaffinity="0" mass="0.5"/>')


def _v(x):
  return " ".join(f"{float(e):.6g}" for e in x)


def arm_xml():
  """MJCF worldbody fragment of the arm (bodies link1..link6, tool, site tool_tip)."""
  grey, blue, dark = (0.16, 0.16, 0.17, 1), (0.2, 0.2, 0.22, 1), (0.1, 0.1, 0.11, 1)
  geoms = [
      [_cyl("shoulder", (0, 0, 0), (0, 0, D[0] - 0.02), 0.06, dark)],
      [_capsule("upper_arm", (0, 0, 0.07), (A[1], 0, 0.07), 0.05, grey)],
      [_capsule("forearm", (0, 0, 0.01), (A[2], 0, 0.01), 0.04, blue)],
      [_cyl("wrist1", (0, 0, 0), (0, 0, D[3] - 0.04), 0.035, grey)],
      [_cyl("wrist2", (0, 0, 0), (0, 0, D[4] - 0.035), 0.035, grey)],
      [_cyl("wrist3", (0, 0, 0), (0, 0, D[5] - 0.005), 0.035, dark)],
  ]
  xml = [f'<body name="base" pos="{_v(BASE_POS)}" euler="0 0 {BASE_YAW:.9g}">',
         _cyl("base_geom", (0, 0, 0), (0, 0, 0.04), 0.075, dark)]
  for i in range(6):
    xml.append(f'<body name="link{i + 1}"{_child_pose(i)}>')
    xml.append(f'<joint name="{JOINT_NAMES[i]}" type="hinge" axis="0 0 1" '
               f'armature="0.1" damping="0"/>')
    xml += geoms[i]
  xml.append(f'<body name="tool" pos="0 0 {D[5]:.9g}">')
  xml.append(_cyl("tool_body", (0, 0, 0), (0, 0, TOOL_LENGTH - 0.006), TOOL_RADIUS,
                  (0.12, 0.12, 0.13, 1)))
  xml.append(_cyl("tool_cup", (0, 0, TOOL_LENGTH - 0.008), (0, 0, TOOL_LENGTH), 0.016,
                  (0.05, 0.05, 0.05, 1)))
  xml.append(f'<site name="{TIP_SITE}" pos="0 0 {TOOL_LENGTH:.9g}" size="0.005" group="4"/>')
  xml.append("</body>" * 8)
  return "\n".join(xml)


def _child_pose(i):
  """Pose of body link(i+1) in the frame of link(i) (after joint i's rotation)."""
  if i == 0:
    return ""
  d, a, alpha = D[i - 1], A[i - 1], ALPHA[i - 1]
  return f' pos="{a:.9g} 0 {d:.9g}" euler="{alpha:.9g} 0 0"'


# ---- quaternions (w, x, y, z), as in MuJoCo ---------------------------------

def quat_mul(a, b):
  """Hamilton product a * b."""
  w1, x1, y1, z1 = a[0], a[1], a[2], a[3]
  w2, x2, y2, z2 = b[0], b[1], b[2], b[3]
  return jnp.stack([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
                    w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                    w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
                    w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2])


def quat_to_mat(q):
  """Rotation matrix float[3, 3] of a (not necessarily unit) quaternion."""
  w, x, y, z = q / jnp.linalg.norm(q)
  return jnp.stack([
      jnp.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)]),
      jnp.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)]),
      jnp.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)])])


def mat_to_quat(r):
  """Unit quaternion (w >= 0) of a rotation matrix; branch-free (Shepperd's method)."""
  t = jnp.trace(r)
  cands = jnp.stack([
      jnp.stack([1 + t, r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]]),
      jnp.stack([r[2, 1] - r[1, 2], 1 + 2 * r[0, 0] - t, r[0, 1] + r[1, 0], r[0, 2] + r[2, 0]]),
      jnp.stack([r[0, 2] - r[2, 0], r[0, 1] + r[1, 0], 1 + 2 * r[1, 1] - t, r[1, 2] + r[2, 1]]),
      jnp.stack([r[1, 0] - r[0, 1], r[0, 2] + r[2, 0], r[1, 2] + r[2, 1], 1 + 2 * r[2, 2] - t])])
  k = jnp.argmax(jnp.stack([t, r[0, 0], r[1, 1], r[2, 2]]))
  q = cands[k]
  q = q / jnp.linalg.norm(q)
  return jnp.where(q[0] < 0, -q, q)


def yaw_quat(yaw):
  """Quaternion of a rotation by yaw about +z."""
  h = 0.5 * yaw
  return jnp.stack([jnp.cos(h), jnp.zeros_like(h), jnp.zeros_like(h), jnp.sin(h)])
