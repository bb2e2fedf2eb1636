"""CLIPort's packing-boxes-pairs, seen and unseen colours.

"pack all the {a} and {b} blocks into the brown box": every block of the two
named colours must lie inside the brown box.

Scene (CLIPort: a brown container of random size, cut by a k-d tree into
cells of at least 5 cm; one box-shaped block per cell, each in one of the two
named colours, moved out of the container; 4 distractor blocks sized like
random cells, in colours of the split's list the text does not name). Here:
a brown box of fixed inner size 17 x 10 cm (`box_inner_half`) at a random pose,
two goal blocks (one of each named colour) and four distractor blocks (colours
drawn with replacement from the split's other colours), all boxes 4 cm tall
with footprints from 4 x 4 to 7 x 4.4 cm: six block slots of fixed sizes
(`SIZES`), which slots are the goal blocks is random each episode.

Where this differs from CLIPort (also in BUILD.md, "The CLIPort suite: where
we differ"): two goal blocks (one per colour) instead of one per k-d cell, so
an episode is at most two pick-and-places; fixed box size and six fixed block
sizes instead of random ones; success asks each goal block's footprint inside
the box interior (grown by `wall_tol`) and resting on the table (CLIPort:
the block's points inside the container zone).

Oracle rule (from the first frame and the text): the box interior is cut in
two cells along its long side; the goal block nearest to a cell goes to that
cell first, turned to the box's axes; the other goal block goes to the other
cell.
"""
import dataclasses

import jax
import jax.numpy as jnp

from unipi_jax.envs import scene
from unipi_jax.envs.tasks.cliport import base, colours, packing
from unipi_jax.envs.tasks.packing_boxes_pairs import language

SIZES = ((0.02, 0.02), (0.03, 0.02), (0.02, 0.03), (0.035, 0.022), (0.025, 0.025), (0.022, 0.03))
HALF_Z = 0.02
N_BLOCKS = len(SIZES)


@dataclasses.dataclass(frozen=True)
class PackingBoxesPairsConfig(base.CliportConfig):
  """CliportConfig plus the task's fields.

  Attributes:
    colour_set: "seen" or "unseen" (from the task name; see cliport.colours).
    wall_tol: how far a goal block's footprint may reach past the box's inner edge (m).
  """
  num_blocks: int = N_BLOCKS
  with_box: bool = True
  box_inner_half: tuple = (0.085, 0.05)
  objects: tuple = tuple(scene.cube((hx, hy, HALF_Z), mass=0.05, name=f"box {i}")
                         for i, (hx, hy) in enumerate(SIZES))
  colour_set: str = "unseen"
  wall_tol: float = 0.005

  def validate(self):
    super().validate()
    if self.num_blocks != N_BLOCKS or not self.with_box or len(self.objects) != N_BLOCKS:
      raise ValueError(f"packing-boxes-pairs needs num_blocks={N_BLOCKS}, a box and its block sizes")
    cell = (self.box_inner_half[0] / 2, self.box_inner_half[1])
    big = max(max(o.extents[:2]) for o in self.objects)
    if big > min(cell):
      raise ValueError(f"box_inner_half={self.box_inner_half}: a cell {cell} must hold a block of "
                       f"half extent {big} either way round")


class PackingBoxesPairsEnv(packing.InBox, base.CliportEnv):
  """Pack the blocks of two named colours into the brown box (see the module docstring)."""
  config_cls = PackingBoxesPairsConfig
  goal_size = language.GOAL_SIZE

  def __init__(self, config=None):
    super().__init__(config)
    self._cells = packing.cell_centres(self.config.box_inner_half, 2, 1)
    c = self.config
    names = (colours.goal_colours(c.colour_set, c.split) if c.split != "all" else
             sorted({n for m in colours.MODES for n in colours.goal_colours(c.colour_set, m)}))
    self._split_colours = colours.index(names)  # distractors: the split's colours the text does not name

  def _goal_table(self, split):
    return language.goal_table(self.config.colour_set, split)

  def _goal_doc(self):
    names = sorted({colours.NAMES[i] for i in self._goals.ravel()})
    return f"[colour a, colour b], two different indices into colours.NAMES of {names}"

  def instruction(self, goal):
    """CLIPort's text of a goal int[2]."""
    return language.instruction(goal)

  def task_setup(self, rng, state, layout, goal):
    k_perm, k_col = jax.random.split(rng)
    slots = jax.random.permutation(k_perm, N_BLOCKS)       # slots[0], slots[1] are the goal blocks
    pool = jnp.asarray(self._split_colours)
    keep = (pool != goal[0]) & (pool != goal[1])
    pick_col = jax.random.choice(k_col, pool.shape[0], (N_BLOCKS,), p=keep / jnp.sum(keep))
    colour = pool[pick_col].at[slots[0]].set(goal[0]).at[slots[1]].set(goal[1]).astype(jnp.int32)
    state = self.apply_layout(state, layout)
    rgba = packing.paint_box(self, self.paint_blocks(state.geom_rgba, colour))
    box_pos, box_yaw = layout["box_pos"], layout["box_yaw"]
    cells = packing.to_world(jnp.asarray(self._cells), box_pos, box_yaw)
    goal_xy = layout["block_pos"][slots[:2], :2]
    order, cell = packing.assign_cells(goal_xy, jnp.ones(2, bool), jnp.ones(2, bool), cells)
    pick = slots[:2][order].astype(jnp.int32)
    place = jnp.concatenate([cells[cell], jnp.full((2, 1), HALF_Z)], axis=1)
    dyaw = base.align_dyaw(layout["block_yaw"][pick], box_yaw)
    task = self.make_task(goal, pick, layout["block_pos"][pick], place, dyaw, colour, {})
    return state.replace(task=task, geom_rgba=rgba)

  # ---- success --------------------------------------------------------------

  def footprint_half(self, state):
    return jnp.asarray(self._half[:, :2])

  def success(self, state):
    """bool[]: every active block of either named colour is inside the box."""
    t = state.task
    target = state.block_active & ((t.colour == t.goal[0]) | (t.colour == t.goal[1]))
    return jnp.all(jnp.where(target, self.in_box(state), True)) & jnp.any(target)


PackingBoxesPairsUnseenColours = base.variant(
    PackingBoxesPairsEnv, "PackingBoxesPairsUnseenColours",
    "packing-boxes-pairs-unseen-colors: train colours in mode 'train', eval colours otherwise",
    colour_set="unseen")
PackingBoxesPairsSeenColours = base.variant(
    PackingBoxesPairsEnv, "PackingBoxesPairsSeenColours",
    "packing-boxes-pairs-seen-colors: the train colours in every mode", colour_set="seen")
