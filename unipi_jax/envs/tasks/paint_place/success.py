"""Success checkers of the paint-and-place task, pure functions of arrays.

Frames. The box frame has its origin at the centre of the box floor's top
surface, x/y along the box's edges (the box is yawed about world z). The
relation frame lies in the table plane and is defined by the camera: ``right``
is the camera's image-right direction projected onto the table, ``back`` the
camera's viewing direction projected onto the table. So "left of" means "to
the left in the rendered image" and "behind" means "further from the camera".

Tolerances (``SuccessConfig``; lengths in metres):
  In box: the block centre's xy, in box coordinates, lies inside the interior
    shrunk by ``edge_margin``, and its height above the floor's top is within
    ``z_tol`` of the block half-size (resting on the floor, not held or
    stacked). A held block is never "in the box" (the caller passes
    ``resting=False`` for it).
  Relation A <rel> B: both blocks are in the box; the displacement A - B
    projected onto the relation's axis exceeds ``rel_margin`` and its
    projection onto the perpendicular in-plane axis is at most ``rel_lateral``.
"""
import dataclasses

import jax.numpy as jnp
import numpy as np

from unipi_jax.envs.tasks.paint_place import language

# Relation index -> (axis, sign): axis 0 = camera right, 1 = away from camera.
_REL_AXIS = np.array([0, 0, 1, 1], np.int32)    # left, right, in front of, behind
_REL_SIGN = np.array([-1.0, 1.0, -1.0, 1.0], np.float32)


@dataclasses.dataclass(frozen=True)
class SuccessConfig:
  """Static geometry and tolerances of the checkers.

  Attributes:
    box_half: interior half-extents (x, y) of the box in its own frame.
    block_half: half edge of a (cubic) block.
    edge_margin: how far inside the interior walls the block centre must be.
    z_tol: allowed deviation of the block centre from resting height.
    rel_margin: minimum displacement along the relation axis.
    rel_lateral: maximum displacement across the relation axis.
    right: unit xy vector of "right" as seen from the camera.
    back: unit xy vector of "behind" (away from the camera).
  """
  box_half: tuple = (0.09, 0.09)
  block_half: float = 0.02
  edge_margin: float = 0.005
  z_tol: float = 0.01
  rel_margin: float = 0.03
  rel_lateral: float = 0.03
  right: tuple = (1.0, 0.0)
  back: tuple = (0.0, 1.0)


def to_box_frame(pos, box_pos, box_yaw):
  """World points pos[..., 3] -> box-frame points (box floor top at z = 0)."""
  c, s = jnp.cos(box_yaw), jnp.sin(box_yaw)
  d = pos - box_pos
  return jnp.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1], d[..., 2]], -1)


def in_box(pos, resting, box_pos, box_yaw, cfg):
  """bool[...]: blocks at pos[..., 3] (not held where ``resting``) rest inside the box."""
  local = to_box_frame(pos, box_pos, box_yaw)
  hx, hy = cfg.box_half
  inside = ((jnp.abs(local[..., 0]) <= hx - cfg.edge_margin)
            & (jnp.abs(local[..., 1]) <= hy - cfg.edge_margin))
  on_floor = jnp.abs(local[..., 2] - cfg.block_half) <= cfg.z_tol
  return inside & on_floor & resting


def relation_holds(pos_a, pos_b, relation, cfg):
  """bool[...]: block A at pos_a is ``relation`` (int index) of block B at pos_b."""
  d = (pos_a - pos_b)[..., :2]
  along_right = d @ jnp.asarray(cfg.right, jnp.float32)
  along_back = d @ jnp.asarray(cfg.back, jnp.float32)
  axis = jnp.asarray(_REL_AXIS)[relation]
  along = jnp.where(axis == 0, along_right, along_back) * jnp.asarray(_REL_SIGN)[relation]
  across = jnp.where(axis == 0, along_back, along_right)
  return (along > cfg.rel_margin) & (jnp.abs(across) <= cfg.rel_lateral)


def place_success(block_pos, block_colour, resting, box_pos, box_yaw, colour, cfg):
  """Some block of ``colour`` rests in the box. Shapes: [N, 3], [N], [N] -> bool."""
  ok = in_box(block_pos, resting, box_pos, box_yaw, cfg) & (block_colour == colour)
  return jnp.any(ok)


def relation_success(block_pos, block_colour, resting, box_pos, box_yaw, goal, cfg):
  """Some block of goal colour stands in the goal relation to a block of reference colour."""
  inb = in_box(block_pos, resting, box_pos, box_yaw, cfg)
  a_ok = inb & (block_colour == goal[1])
  b_ok = inb & (block_colour == goal[3])
  rel = relation_holds(block_pos[:, None, :], block_pos[None, :, :], goal[2], cfg)
  n = block_pos.shape[0]
  distinct = ~jnp.eye(n, dtype=bool)
  return jnp.any(a_ok[:, None] & b_ok[None, :] & rel & distinct)


def success(block_pos, block_colour, resting, box_pos, box_yaw, goal, cfg):
  """Goal int32[4] (see ``language``) achieved? Jittable, vmappable; returns bool[]."""
  place = place_success(block_pos, block_colour, resting, box_pos, box_yaw, goal[1], cfg)
  rel = relation_success(block_pos, block_colour, resting, box_pos, box_yaw,
                         jnp.maximum(goal, 0), cfg)
  return jnp.where(goal[0] == language.PLACE, place, rel)
