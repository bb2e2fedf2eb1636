"""Shared pieces of the packing tasks: the brown box, its cells, and "inside the box" checks.

Box frame: origin at the box centre on the table, x / y along the box's inner
edges (the box is yawed about world z). The box interior (`box_inner_half`) is
cut into `cells`: 2 x 1 (pairs) or 2 x 2 (objects) equal rectangles; the oracle
puts each object at the centre of a free cell, turned to the box's axes.
"""
import jax.numpy as jnp
import numpy as np

from unipi_jax.envs.tasks.cliport import base, colours

BROWN = colours.RGB[colours.NAMES.index("brown")]


def box_pose(env, state):
  """(pos float[3], yaw float) of the box mocap body."""
  m = env.scene.box_mocap
  return state.data.mocap_pos[m], base.yaw_of(state.data.mocap_quat[m])


class InBox:
  """Mixin of the packing envs: "inside the box" and its `pick_done` hook.

  The env gives `footprint_half(state)`, float[N, 2]: each block's half extent
  along its own x / y (the box check turns it by the block's yaw).
  """

  def in_box(self, state):
    """bool[N]: blocks resting on the table with their footprint inside the box."""
    c = self.config
    box_pos, box_yaw = box_pose(self, state)
    quat = state.data.qpos[self._bq[:, 3:]]
    inside = footprint_in_box(self.block_pos(state), base.yaw_of(quat), self.footprint_half(state),
                              box_pos, box_yaw, c.box_inner_half, c.wall_tol)
    return inside & self.on_table(state)

  def pick_done(self, state):
    t = state.task
    return jnp.where(t.pick >= 0, self.in_box(state)[jnp.maximum(t.pick, 0)], True)


def cell_centres(box_inner_half, nx, ny):
  """float[nx * ny, 2] cell centres in the box frame (row-major over x then y)."""
  hx, hy = box_inner_half
  xs = (np.arange(nx) + 0.5) * (2 * hx / nx) - hx
  ys = (np.arange(ny) + 0.5) * (2 * hy / ny) - hy
  return np.asarray([(x, y) for x in xs for y in ys], np.float32)


def to_world(local_xy, box_pos, box_yaw):
  """Box-frame xy[..., 2] -> world xy[..., 2]."""
  return box_pos[:2] + local_xy @ base.rot2(box_yaw).T


def footprint_in_box(pos, yaw, half_xy, box_pos, box_yaw, box_inner_half, tol):
  """bool[...]: the rectangle of half extents half_xy[..., 2] at pos[..., 3] with yaw[...] lies
  inside the box interior grown by tol (corners tested in the box frame)."""
  local = base.to_frame(pos[..., :2], box_pos[:2], box_yaw)
  rel = yaw - box_yaw
  c, s = jnp.abs(jnp.cos(rel)), jnp.abs(jnp.sin(rel))
  ex = c * half_xy[..., 0] + s * half_xy[..., 1]  # half extents of the rotated rectangle along box x
  ey = s * half_xy[..., 0] + c * half_xy[..., 1]
  hx, hy = box_inner_half
  return (jnp.abs(local[..., 0]) + ex <= hx + tol) & (jnp.abs(local[..., 1]) + ey <= hy + tol)


def paint_box(env, rgba):
  """geom_rgba with the box in CLIPort's brown."""
  g = np.asarray(env.scene.box_geoms, int)
  return rgba.at[g, :3].set(jnp.asarray(BROWN))


def assign_cells(obj_xy, order_ok, free, cells_world):
  """The oracle's rule for two objects: the one nearest to a free cell goes there first, the
  other to the free cell nearest to it. obj_xy float[2, 2], order_ok bool[2] (object exists),
  free bool[C], cells_world float[C, 2]. Returns (order int[2] object indices, cell int[2])."""
  d = jnp.linalg.norm(obj_xy[:, None] - cells_world[None], axis=-1)
  d = jnp.where(order_ok[:, None] & free[None], d, jnp.inf)
  first = jnp.argmin(d)
  n_cells = cells_world.shape[0]
  o0, c0 = first // n_cells, first % n_cells
  o1 = 1 - o0
  d1 = jnp.where(free & (jnp.arange(n_cells) != c0),
                 jnp.linalg.norm(obj_xy[o1][None] - cells_world, axis=-1), jnp.inf)
  c1 = jnp.argmin(d1)
  return jnp.stack([o0, o1]).astype(jnp.int32), jnp.stack([c0, c1]).astype(jnp.int32)
