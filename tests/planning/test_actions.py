"""Plan-level action spaces: labels by forward kinematics, normalisation, decoding,
the tip-error and suction metrics, and the IK executor of tool-tip actions."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from unipi_jax.envs import robot

from unipi_jax.envs.tasks.paint_place import oracle
from unipi_jax.planning import actions as A
from unipi_jax.planning import policy as Pol

HOME = np.asarray(robot.HOME_Q, np.float32)


def _home_tip_by_hand():
  """HOME_Q = (0, -1.9, 1.9, -pi/2, -pi/2, 0): q2 + q3 = 0 keeps the forearm level and
  q2 + q3 + q4 = -pi/2 points d5 horizontally and d6 + tool straight down; the base yaw
  of pi mirrors x."""
  a2, a3 = robot.A[1], robot.A[2]
  d1, d4, d5, d6 = robot.D[0], robot.D[3], robot.D[4], robot.D[5]
  x = -(a2 * np.cos(-1.9) + a3) + d5
  z = d1 + a2 * np.sin(-1.9) - d6 - robot.TOOL_LENGTH
  return np.array([x, d4, z])


def test_tip_labels_match_forward_kinematics_by_hand():
  want = _home_tip_by_hand()
  np.testing.assert_allclose(want, [0.35450, 0.13330, 0.39508], atol=1e-4)
  demo = jnp.asarray(np.stack([np.r_[HOME, 1.0], np.r_[HOME, 0.0]]))[None]      # [1, 2, 7]
  lab = A.labels_from_demo_actions(demo, A.get_space("tip"))
  assert lab.shape == (1, 2, 4)
  np.testing.assert_allclose(lab[0, :, :3], [want, want], atol=1e-5)
  np.testing.assert_array_equal(lab[0, :, 3], [1.0, 0.0])
  joints = A.labels_from_demo_actions(demo, A.get_space("joints"))
  np.testing.assert_array_equal(joints, demo)
  with pytest.raises(ValueError, match=r"expected \[..., 7\]"):
    A.labels_from_demo_actions(demo[..., :6], A.get_space("tip"))


@pytest.mark.parametrize("name", A.SPACES)
def test_normalise_round_trip(name):
  space = A.get_space(name)
  x = jax.random.normal(jax.random.key(0), (5, space.dim))
  np.testing.assert_allclose(space.denormalise(space.normalise(x)), x, atol=1e-6)
  np.testing.assert_array_equal(space.normalise(x)[:, -1], x[:, -1])   # suction untouched


def test_normalisation_constants():
  tip = A.get_space("tip")
  # (0.5, 0, 0.2) is the centre; x 0.75 is +1 (half range 0.25 m)
  np.testing.assert_allclose(tip.normalise(jnp.array([[0.5, 0.0, 0.2, 1.0], [0.75, 0.35, 0.42, 0.0]])),
                             [[0, 0, 0, 1], [1, 1, 1, 0]], atol=1e-6)
  np.testing.assert_allclose(A.get_space("joints").normalise(jnp.asarray(np.r_[HOME, 1.0])),
                             np.r_[np.zeros(6), 1.0], atol=1e-6)


def test_decode_suction_logit_and_raw():
  out = jnp.array([[0.0, 0.0, 0.0, 0.0], [1.0, 0.0, 0.0, -2.0]])
  dec = A.get_space("tip").decode(out)
  np.testing.assert_allclose(dec[:, :3], [[0.5, 0.0, 0.2], [0.75, 0.0, 0.2]], atol=1e-6)
  np.testing.assert_allclose(dec[:, 3], [0.5, 1 / (1 + np.exp(2.0))], atol=1e-6)
  raw = jnp.arange(7.0)[None]
  np.testing.assert_array_equal(A.get_space("joints_raw").decode(raw), raw)
  with pytest.raises(ValueError, match="action space 'xyz'"):
    A.get_space("xyz")


def test_space_of_config_defaults_to_the_paper_space():
  import ml_collections
  old = ml_collections.ConfigDict({"kind": "idm", "idm": {"frame_gap": 4}})
  assert A.space_of_config(old).name == "joints_raw"
  new = ml_collections.ConfigDict({"kind": "idm", "idm": {"action_space": "tip"}})
  assert A.space_of_config(new).dim == 4


def test_tip_error_and_suction_metrics():
  demo = jnp.asarray(np.r_[HOME, 1.0])[None].repeat(2, 0)               # [2, 7]
  tip = _home_tip_by_hand()
  pred_tip = jnp.asarray([np.r_[tip + [0.03, 0.04, 0.0], 0.9], np.r_[tip, 0.2]], jnp.float32)
  np.testing.assert_allclose(A.tip_error_cm(pred_tip, demo, "tip"), [5.0, 0.0], atol=2e-3)
  np.testing.assert_array_equal(A.suction_correct(pred_tip, demo), [True, False])
  # joints: an error of 0.1 rad in the base joint moves the tip on a circle of radius
  # |(x, y)|: chord 2 r sin(0.05)
  pred_q = demo.at[0, 0].add(0.1)
  r = np.hypot(tip[0], tip[1])
  np.testing.assert_allclose(A.tip_error_cm(pred_q, demo, "joints"),
                             [100 * 2 * r * np.sin(0.05), 0.0], atol=2e-3)
  with pytest.raises(ValueError, match=r"expected \[..., 4\]"):
    A.tip_error_cm(pred_q, demo, "tip")
  sw = A.suction_switches(jnp.array([[0.0, 1.0, 1.0, 0.0, 0.0]]))
  np.testing.assert_array_equal(sw, [[False, True, False, True, False]])


TARGETS = np.array([[0.45, 0.10, 0.05], [0.60, -0.20, 0.12], [0.35, 0.25, 0.02],
                    [0.65, 0.0, 0.25]], np.float32)


def test_ik_executor_reaches_the_commanded_tip_top_down():
  cfg = Pol.ExecutionConfig(frame_stride=4, action_space="tip")
  n = len(TARGETS)
  action = jnp.concatenate([jnp.asarray(TARGETS), jnp.full((n, 1), 0.8)], axis=-1)
  prev = jnp.broadcast_to(jnp.asarray(HOME), (n, 6))
  controls, q = jax.jit(lambda p, a: Pol.to_env_controls(p, a, cfg))(prev, action)
  assert controls.shape == (4, n, 7) and q.shape == (n, 6)
  tips, rots = jax.vmap(robot.fk)(q)
  err = np.linalg.norm(np.asarray(tips) - TARGETS, axis=-1)
  assert err.max() < 3e-3, err                                            # metres
  want_rot = np.asarray(robot.top_down_rot(jnp.float32(oracle.TOOL_YAW)))
  np.testing.assert_allclose(rots, np.broadcast_to(want_rot, (n, 3, 3)), atol=2e-2)
  # then the joint-space logic: interpolation from the previous target to the IK solution
  np.testing.assert_allclose(controls[-1, :, :6], q, atol=1e-6)
  np.testing.assert_allclose(controls[1, :, :6], prev + 0.5 * (q - prev), atol=1e-5)
  np.testing.assert_array_equal(controls[..., 6], np.ones((4, n)))
  with pytest.raises(ValueError, match=r"expected \[..., 4\] for the 'tip'"):
    Pol.to_env_controls(prev, jnp.zeros((n, 7)), cfg)
  with pytest.raises(ValueError, match="action space 'cartesian'"):
    Pol.ExecutionConfig(action_space="cartesian").validate()


def test_execute_tip_actions_warm_starts_from_the_previous_target():
  """A toy env that tracks the joint target exactly: after each tip action the arm's tip
  is at the commanded tip, and the executor's carried target is the IK solution."""
  cfg = Pol.ExecutionConfig(frame_stride=2, action_space="tip")
  acts = jnp.concatenate([jnp.asarray(TARGETS[:3]), jnp.array([[1.0], [0.0], [1.0]])], -1)[None]
  step = lambda st, a: a[:, :6]
  observe = lambda st: jax.vmap(lambda q: robot.fk(q)[0])(st)
  state = jnp.asarray(HOME)[None]
  final, target, obs, controls = jax.jit(
      lambda s: Pol.execute_actions(step, s, s, acts, cfg, observe))(state)
  assert obs.shape == (1, 3, 3) and controls.shape == (1, 6, 7)
  np.testing.assert_allclose(obs[0], TARGETS[:3], atol=3e-3)
  np.testing.assert_allclose(target, final, atol=1e-6)
  np.testing.assert_array_equal(controls[0, :, 6], [1, 1, 0, 0, 1, 1])
