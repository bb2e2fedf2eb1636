"""Plan-level action spaces of the inverse dynamics, and their conversions.

The demos store, per control step, the oracle's 7-D env action (6 absolute
joint targets + suction 0/1). The IDM may be trained to output that action in
one of three spaces; labels are always derived from the stored demo actions,
so the dataset format does not depend on the space.

  * "joints_raw": the paper's A.2 output, the raw 7-D action regressed with MSE
    (contact included, executed as value > 0.5). The space of runs whose config
    names none.
  * "joints": the 6 joint targets, normalised by a fixed affine, plus a suction
    logit trained with sigmoid cross-entropy.
  * "tip": the tool-tip target position (x, y, z) in metres, normalised by a
    fixed affine of the workspace, plus a suction logit. The executor turns it
    into joint targets by IK with the tool pointing straight down at the
    oracle's yaw (`robot.TOOL_YAW`), as the demos keep it. Its label is
    `robot.fk(joint target)[0]`. The wrist roll, which the images cannot show
    (the tool is symmetric), is not part of this output.

Three representations of an action appear:
  demo action    float[..., 7]   what the dataset stores (joint targets + suction).
  target         float[..., dim] the physical value in the space, suction last
                                 (0/1 for labels; a probability for predictions).
  network output float[..., dim] the normalised position and the suction logit
                                 ("joints_raw": the raw action itself).
`decode` maps network outputs to targets; the executor (`planning.policy`)
consumes targets.

The normalisation constants are part of a space's definition (a restored run
denormalises with exactly the constants it was trained with); changing them
means defining a new space name.
"""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from unipi_jax.envs import robot

SPACES = ("joints_raw", "joints", "tip")
LEGACY_SPACE = "joints_raw"   # runs whose config has no idm.action_space

# "joints": centred on the home pose, 1 rad -> 1.
_JOINT_CENTER = tuple(float(q) for q in robot.HOME_Q)
_JOINT_SCALE = (1.0,) * 6
# "tip": the object region x in [0.30, 0.70], y in [-0.30, 0.30] (SceneConfig) and
# tip heights from the table (z = 0) to above the home pose (z = 0.40) map to
# about [-1, 1].
_TIP_CENTER = (0.50, 0.0, 0.20)
_TIP_SCALE = (0.25, 0.35, 0.22)


@dataclasses.dataclass(frozen=True)
class ActionSpace:
  """One plan-level action space (static, hashable).

  Attributes:
    name: one of SPACES.
  """
  name: str = LEGACY_SPACE

  def __post_init__(self):
    if self.name not in SPACES:
      raise ValueError(f"action space {self.name!r}; expected one of {SPACES}")

  @property
  def dim(self) -> int:
    """Size of a target / network output (suction last)."""
    return 4 if self.name == "tip" else 7

  @property
  def is_tip(self) -> bool:
    return self.name == "tip"

  @property
  def suction_logit(self) -> bool:
    """Whether the network's last output is a logit (else a raw 0/1 regression)."""
    return self.name != "joints_raw"

  @property
  def center(self) -> np.ndarray:
    if self.name == "tip":
      return np.asarray(_TIP_CENTER, np.float32)
    if self.name == "joints":
      return np.asarray(_JOINT_CENTER, np.float32)
    return np.zeros(6, np.float32)

  @property
  def scale(self) -> np.ndarray:
    if self.name == "tip":
      return np.asarray(_TIP_SCALE, np.float32)
    if self.name == "joints":
      return np.asarray(_JOINT_SCALE, np.float32)
    return np.ones(6, np.float32)

  def labels(self, demo_actions: jax.Array) -> jax.Array:
    """Demo actions float[..., 7] -> targets float[..., dim] (suction 0/1 last)."""
    return labels_from_demo_actions(demo_actions, self)

  def normalise(self, targets: jax.Array) -> jax.Array:
    """Targets -> regression targets of the network; the suction channel is kept as is."""
    pos, suction = targets[..., :-1], targets[..., -1:]
    pos = (pos - jnp.asarray(self.center)) / jnp.asarray(self.scale)
    return jnp.concatenate([pos, suction], axis=-1)

  def denormalise(self, values: jax.Array) -> jax.Array:
    """Inverse of `normalise` (suction channel unchanged)."""
    pos, suction = values[..., :-1], values[..., -1:]
    pos = pos * jnp.asarray(self.scale) + jnp.asarray(self.center)
    return jnp.concatenate([pos, suction], axis=-1)

  def decode(self, outputs: jax.Array) -> jax.Array:
    """Network outputs float[..., dim] -> targets, suction as a probability (> 0.5: on).

    "joints_raw" outputs are targets already (the contact value is thresholded at 0.5).
    """
    out = self.denormalise(outputs.astype(jnp.float32))
    if not self.suction_logit:
      return out
    return jnp.concatenate([out[..., :-1], jax.nn.sigmoid(out[..., -1:])], axis=-1)


def get_space(name) -> ActionSpace:
  return ActionSpace(str(name))


def space_of_config(config) -> ActionSpace:
  """The action space an IDM run's ConfigDict trains (LEGACY_SPACE where it names none)."""
  idm = config.get("idm", None)
  name = idm.get("action_space", LEGACY_SPACE) if idm is not None else LEGACY_SPACE
  return get_space(name)


def check_demo_actions(demo_actions):
  if demo_actions.shape[-1:] != (7,):
    raise ValueError(f"demo actions shape {demo_actions.shape}; expected [..., 7] "
                     "(6 joint targets + suction)")


def tip_of_joints(q: jax.Array) -> jax.Array:
  """Tool-tip position float[..., 3] of joint angles float[..., 6] (forward kinematics)."""
  flat = jnp.asarray(q, jnp.float32).reshape(-1, 6)
  tips = jax.vmap(lambda x: robot.fk(x)[0])(flat)
  return tips.reshape(q.shape[:-1] + (3,))


def labels_from_demo_actions(demo_actions: jax.Array, space: ActionSpace) -> jax.Array:
  """Per-frame labels: demo actions float[..., 7] -> targets float[..., space.dim].

  "tip": (fk(joint target) tip position, suction); the joint spaces: the action itself.
  """
  check_demo_actions(demo_actions)
  demo_actions = jnp.asarray(demo_actions, jnp.float32)
  if not space.is_tip:
    return demo_actions
  return jnp.concatenate([tip_of_joints(demo_actions[..., :6]), demo_actions[..., 6:7]], axis=-1)


def target_tip(targets: jax.Array, space: ActionSpace) -> jax.Array:
  """Tool-tip position float[..., 3] that targets of `space` command (fk for joint spaces)."""
  if targets.shape[-1:] != (space.dim,):
    raise ValueError(f"targets shape {targets.shape}; expected [..., {space.dim}] for the "
                     f"{space.name!r} space")
  return targets[..., :3] if space.is_tip else tip_of_joints(targets[..., :6])


def tip_error_cm(pred_targets: jax.Array, demo_actions: jax.Array, space) -> jax.Array:
  """Tool-tip error in cm, float[...], of predicted targets against demo actions.

  Args:
    pred_targets: float[..., space.dim] decoded predictions (`ActionSpace.decode`,
      what `policy.infer_actions` returns).
    demo_actions: float[..., 7] the stored demo actions (labels of the same frames).
    space: an `ActionSpace` or its name.

  Joint spaces: |fk(q_pred) - fk(q_label)|; "tip": |tip_pred - fk(q_label)|.
  """
  space = space if isinstance(space, ActionSpace) else get_space(space)
  check_demo_actions(demo_actions)
  label = tip_of_joints(jnp.asarray(demo_actions)[..., :6])
  return 100.0 * jnp.linalg.norm(target_tip(pred_targets, space) - label, axis=-1)


def suction_correct(pred_targets: jax.Array, demo_actions: jax.Array) -> jax.Array:
  """bool[...]: the predicted suction command (> 0.5) equals the demo's (> 0.5)."""
  check_demo_actions(demo_actions)
  return (pred_targets[..., -1] > 0.5) == (demo_actions[..., 6] > 0.5)


def suction_switches(suction: jax.Array) -> jax.Array:
  """bool[..., T]: frame t's suction command (> 0.5) differs from frame t-1's (False at t=0)."""
  on = suction > 0.5
  first = jnp.zeros_like(on[..., :1])
  return jnp.concatenate([first, on[..., 1:] != on[..., :-1]], axis=-1)
