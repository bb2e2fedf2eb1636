"""One scripted pick-and-place in a fixed schedule: the oracle of the CLIPort "seq" tasks.

A "seq" episode is one language step of a CLIPort sequence (one pyramid block,
one Hanoi disk move, one kit piece), so its demonstration is a single
pick-and-place. The task fixes four quantities at reset, held in its task state
(``PickPlacePlan``): where the object's centre starts, its half height (the tip
grasps its top face), where its centre must come to rest, and the yaw turn that
aligns it with its target (taken modulo the object's symmetry, the smallest
turn). The action at step t is then a pure function of the state and
``state.step``, with no memory, as in the paint-and-place oracle:

  approach (8) -> descend (4) -> grasp (4, suction on) -> lift (6)
  -> carry (10, the tool turns by the plan's yaw) -> lower (8)
  -> release (4, suction off) -> retreat (6) -> home (8, the tool turns back)

58 control steps; an 80-step episode holds the home pose with suction off for
the rest (no-op padding). Within a phase the tip moves on a straight line
between the phase's waypoints (smoothstep in time) and the action is the IK
solution of that pose, warm-started from the current joints. Suction switches
only at steps 12 and 40, multiples of the 4-step plan-frame stride (paper A.1),
and the grasp and release dwells last one stride each, so the inverse dynamics'
per-frame-pair labels carry both. The carry height clears whatever stands at
the target: the held object's bottom passes at least ``CLEARANCE`` above the
target's resting top face.
"""
import numpy as np

import jax
import jax.numpy as jnp
from flax import struct

from unipi_jax.envs import robot
from unipi_jax.envs.precision import full_precision

HOVER = 0.12         # lowest tip height while moving between pick and place (m)
CLEARANCE = 0.03     # the carried object's bottom passes this far above the target's top (m)
GRASP_GAP = 0.003    # tip above the object's top face when grasping (m)
RELEASE_GAP = 0.006  # tip above the object's resting top face when releasing (m)
IK_ITERATIONS = 12

# (name, duration in control steps, waypoint at the phase's end, suction on, tool turn at the end)
PHASES = (
    ("approach", 8, "pick_hover", False, 0.0),
    ("descend", 4, "pick", False, 0.0),
    ("grasp", 4, "pick", True, 0.0),
    ("lift", 6, "pick_hover", True, 0.0),
    ("carry", 10, "place_hover", True, 1.0),
    ("lower", 8, "place_release", True, 1.0),
    ("release", 4, "place_release", False, 1.0),
    ("retreat", 6, "place_hover", False, 1.0),
    ("home", 8, "home", False, 0.0),
)
WAYPOINTS = ("home", "pick_hover", "pick", "place_hover", "place_release")
_DUR = np.array([p[1] for p in PHASES], np.int32)
_END = np.cumsum(_DUR)
SCHEDULE_LENGTH = int(_END[-1])
_TO = np.array([WAYPOINTS.index(p[2]) for p in PHASES], np.int32)
_FROM = np.concatenate([[WAYPOINTS.index("home")], _TO[:-1]]).astype(np.int32)
_SUCTION = np.array([p[3] for p in PHASES], np.float32)
_TURN_TO = np.array([p[4] for p in PHASES], np.float32)
_TURN_FROM = np.concatenate([[0.0], _TURN_TO[:-1]]).astype(np.float32)


@struct.dataclass
class PickPlacePlan:
  """What the oracle needs, fixed at reset (part of a task's state).

  Attributes:
    pick_pos: float[3] the object's centre at reset.
    half_height: float half height of the object (tip to centre when held).
    place_pos: float[3] where the object's centre comes to rest.
    turn: float yaw (rad) the tool turns between pick and place.
  """
  pick_pos: jax.Array
  half_height: jax.Array
  place_pos: jax.Array
  turn: jax.Array


def check_episode_length(length):
  """Raises ValueError if an episode of ``length`` steps cannot hold the schedule."""
  if length < SCHEDULE_LENGTH:
    raise ValueError(f"episode_length={length} is shorter than the oracle schedule "
                     f"({SCHEDULE_LENGTH} control steps)")


def wrap_turn(delta, symmetry):
  """The smallest turn equivalent to ``delta`` under a rotational ``symmetry`` (rad; 0 = no
  yaw constraint, the turn is 0)."""
  sym = jnp.where(symmetry > 0, symmetry, 1.0)
  wrapped = jnp.mod(delta + 0.5 * sym, sym) - 0.5 * sym
  return jnp.where(symmetry > 0, wrapped, 0.0)


def waypoints(plan):
  """float[len(WAYPOINTS), 3] tip targets of this plan (order of ``WAYPOINTS``)."""
  home, _ = robot.fk(jnp.asarray(robot.HOME_Q, jnp.float32))
  h = plan.half_height
  hover = jnp.maximum(HOVER, plan.place_pos[2] + 3 * h + CLEARANCE)
  at = lambda p, z: jnp.stack([p[0], p[1], jnp.asarray(z, jnp.float32)])
  return jnp.stack([home, at(plan.pick_pos, hover), at(plan.pick_pos, plan.pick_pos[2] + h + GRASP_GAP),
                    at(plan.place_pos, hover), at(plan.place_pos, plan.place_pos[2] + h + RELEASE_GAP)])


def phase_at(step):
  """(phase index, fraction of the phase elapsed after this step) for a control step."""
  step = jnp.asarray(step, jnp.int32)
  phase = jnp.minimum(jnp.sum(step[..., None] >= jnp.asarray(_END), axis=-1), len(PHASES) - 1)
  start = jnp.asarray(_END - _DUR)[phase]
  frac = jnp.clip((step + 1 - start) / jnp.asarray(_DUR)[phase], 0.0, 1.0)
  return phase, frac


def tip_target(plan, step):
  """(float[3] tip position, float tool yaw, float suction) commanded at ``step``."""
  wp = waypoints(plan)
  phase, frac = phase_at(step)
  s = frac * frac * (3.0 - 2.0 * frac)
  pos = (1.0 - s) * wp[jnp.asarray(_FROM)[phase]] + s * wp[jnp.asarray(_TO)[phase]]
  turn = (1.0 - s) * jnp.asarray(_TURN_FROM)[phase] + s * jnp.asarray(_TURN_TO)[phase]
  suction = jnp.where(step >= SCHEDULE_LENGTH, 0.0, jnp.asarray(_SUCTION)[phase])
  return pos, robot.TOOL_YAW + turn * plan.turn, suction


@full_precision
def oracle_action(plan, step, q_now):
  """float[7] action (6 joint targets + suction) at ``step`` from joints ``q_now``; vmap for batches."""
  pos, yaw, suction = tip_target(plan, step)
  q = robot.ik(pos, robot.top_down_rot(yaw), q_now, iterations=IK_ITERATIONS)
  return jnp.concatenate([q, suction[None]])


def make_success_fn(env, length):
  """``fn(seed_key, indices int32[B], goals int32[B, G]) -> bool[B]``, jitted: the oracle's
  episodes without rendering; episode i runs from ``fold_in(seed_key, i)`` (as in
  ``data.generate``)."""
  check_episode_length(length)

  def episode(key, goal):
    def body(s, _):
      return env.step(s, env.oracle_action(s)), None
    final, _ = jax.lax.scan(body, env.reset(key, goal), None, length=length)
    return env.success(final)

  def batch(key, indices, goals):
    keys = jax.vmap(lambda i: jax.random.fold_in(key, i))(indices)
    return jax.vmap(episode)(keys, goals)
  return jax.jit(batch)
