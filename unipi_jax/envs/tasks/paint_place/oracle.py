"""Scripted waypoint oracle for paint-and-place, a pure function of the env state.

The plan is a fixed time schedule of tool-tip waypoints (``PHASES``): pick the
white block, lower it into the bowl of the goal colour, release it (it is
painted), grasp it again, carry it to the place target and release it, then
return home. Waypoints come from quantities fixed at reset (block start,
bowls, place target; see ``PaintPlaceTask``), so the action at step t is
``oracle_action(env, state)`` with no memory beyond ``state.step``. Within a
phase the tip moves on a straight line between the phase's start and end
waypoints (smoothstep in time); the action is the IK solution of the
interpolated pose, warm-started from the current joints, plus the phase's
suction command. One control step = one video frame. After the schedule the
oracle holds the home pose with suction off (no-op padding).

Every choice the oracle makes can be read off the first frame and the
instruction (``PaintPlaceTask`` documents the rule): it takes the white block
nearest to the bowl of the goal colour, and puts it at the box centre (Place) or
at ``relation_offset`` from the reference block along the named direction
(Relation).

Plan-frame alignment. The suction command switches only on plan frames (steps
12, 36, 40 and 64: multiples of the 4-step plan frame stride of paper A.1), and
every grasp, regrasp and release dwell lasts 4 steps, one plan stride: the
inverse dynamics' label of a plan frame pair (the action of the pair's last
control step) then carries every grasp and release. The lowering phases are 7
steps long, so a block arrives at its release height with the arm at rest.
"""
import numpy as np

import jax.numpy as jnp

from unipi_jax.envs import robot
from unipi_jax.envs.precision import full_precision

HOVER = 0.12        # tip height above the table while carrying (m)
GRASP_GAP = 0.003   # tip above the block's top face when grasping (m)
RELEASE_GAP = 0.008  # tip above the block's resting top face when releasing (m)
TOOL_YAW = robot.TOOL_YAW
IK_ITERATIONS = 12

# (name, duration in control steps, waypoint at the phase's end, suction on)
PHASES = (
    ("approach", 7, "pick_hover", False),
    ("descend", 5, "pick", False),
    ("grasp", 4, "pick", True),
    ("lift", 5, "pick_hover", True),
    ("carry_to_bowl", 8, "bowl_hover", True),
    ("lower_in_bowl", 7, "bowl_release", True),
    ("release_paint", 4, "bowl_release", False),
    ("regrasp", 4, "bowl_grasp", True),
    ("lift_from_bowl", 5, "bowl_hover", True),
    ("carry_to_box", 8, "place_hover", True),
    ("lower_in_box", 7, "place_release", True),
    ("release", 4, "place_release", False),
    ("retreat", 5, "place_hover", False),
    ("home", 6, "home", False),
)
WAYPOINTS = ("home", "pick_hover", "pick", "bowl_hover", "bowl_release", "bowl_grasp",
             "place_hover", "place_release")
_DUR = np.array([p[1] for p in PHASES], np.int32)
_END = np.cumsum(_DUR)
SCHEDULE_LENGTH = int(_END[-1])
_TO = np.array([WAYPOINTS.index(p[2]) for p in PHASES], np.int32)
_FROM = np.concatenate([[WAYPOINTS.index("home")], _TO[:-1]]).astype(np.int32)
_SUCTION = np.array([p[3] for p in PHASES], np.float32)
# the phases with the block at the paint bowl (lowered into it, let go, taken again)
BOWL_PHASES = ("lower_in_bowl", "release_paint", "regrasp")


def phase_steps(names) -> np.ndarray:
  """int32[]: the control steps of the named phases of the schedule (host)."""
  known = [p[0] for p in PHASES]
  bad = [n for n in names if n not in known]
  if bad:
    raise ValueError(f"phases {bad} are not in the oracle's schedule; expected names of {known}")
  return np.concatenate([np.arange(_END[i] - _DUR[i], _END[i]) for i in map(known.index, names)]
                        ).astype(np.int32)


def check_episode_length(length):
  """Raises ValueError if an episode of ``length`` steps cannot hold the schedule."""
  if length < SCHEDULE_LENGTH:
    raise ValueError(f"episode_length={length} is shorter than the oracle schedule "
                     f"({SCHEDULE_LENGTH} control steps)")


def waypoints(env, state):
  """float[len(WAYPOINTS), 3] tip targets of this episode (order of ``WAYPOINTS``)."""
  t = state.task
  h = env.config.block_half
  home, _ = robot.fk(jnp.asarray(robot.HOME_Q, jnp.float32))
  bowl = state.data.mocap_pos[np.asarray(env.scene.bowl_mocap)][t.goal_bowl]
  at = lambda xy, z: jnp.concatenate([xy[:2], jnp.full(1, z, jnp.float32)])
  return jnp.stack([
      home,
      at(t.pick_pos, HOVER),
      at(t.pick_pos, t.pick_pos[2] + h + GRASP_GAP),
      at(bowl, HOVER),
      at(bowl, 2 * h + RELEASE_GAP),
      at(bowl, 2 * h + GRASP_GAP),
      at(t.place_pos, HOVER),
      at(t.place_pos, 2 * h + RELEASE_GAP),
  ])


def phase_at(step):
  """(phase index, fraction of the phase elapsed after this step) for a control step."""
  step = jnp.asarray(step, jnp.int32)
  # the number of phase ends <= step (= searchsorted(_END, step, side="right"), without a loop)
  phase = jnp.minimum(jnp.sum(step[..., None] >= jnp.asarray(_END), axis=-1), len(PHASES) - 1)
  start = jnp.asarray(_END - _DUR)[phase]
  frac = jnp.clip((step + 1 - start) / jnp.asarray(_DUR)[phase], 0.0, 1.0)
  return phase, frac


def tip_target(env, state):
  """float[3] commanded tip position and float suction for ``state.step``."""
  wp = waypoints(env, state)
  phase, frac = phase_at(state.step)
  s = frac * frac * (3.0 - 2.0 * frac)
  target = (1.0 - s) * wp[jnp.asarray(_FROM)[phase]] + s * wp[jnp.asarray(_TO)[phase]]
  done = state.step >= SCHEDULE_LENGTH
  suction = jnp.where(done, 0.0, jnp.asarray(_SUCTION)[phase])
  return target, suction


@full_precision
def oracle_action(env, state):
  """float[7] action (6 joint targets + suction) for one unbatched state; vmap for batches."""
  target, suction = tip_target(env, state)
  rot = robot.top_down_rot(jnp.float32(TOOL_YAW))
  q = robot.ik(target, rot, env.arm_qpos(state), iterations=IK_ITERATIONS)
  return jnp.concatenate([q, suction[None]])
