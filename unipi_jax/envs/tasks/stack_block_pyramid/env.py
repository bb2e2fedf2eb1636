"""stack-block-pyramid-seq-{seen,unseen}-colors (CLIPort, after Ravens' stack-block-pyramid).

Scene: a stand of three square tiles in a row (lightest, middle and darkest
brown; 15 x 5 cm, CLIPort's stand size; a visual marker) at a random pose, and
six 4 cm blocks (CLIPort's size) of distinct colours of the task's colour list.
CLIPort builds the pyramid in six language steps (see `language`); an episode
here is one of them: the blocks of the earlier steps already stand at their
pyramid places (bottom row on the tiles, middle row on the bottom row, top on
the middle), the others lie at random poses on the table, and the instruction
asks for the step's block. The goal fixes the step and the colours it names;
the other colours are drawn per episode.

Success (`success`; CLIPort's "pose" metric, tightened): every block placed so
far, the new one included, rests (not held) with its centre within `pos_eps`
(1 cm, CLIPort's) of its pyramid place in xy and `z_tol` in height, and its yaw
within `rot_eps` (15 degrees, CLIPort's) of the stand's, modulo the cube's
quarter-turn symmetry.

The oracle (`CliportEnv`'s schedule, one pick) takes the block whose colour
the instruction names, turns it by the smallest angle that squares it with the
stand, and sets it on its place, which the stand's shades (bottom row) or the
two named blocks (upper rows) show: every choice follows from the first frame
and the text. Its carry height clears the pyramid (`carry_height`).

Where we differ from CLIPort: one step per episode, the earlier ones done at
reset (CLIPort runs the whole sequence in one episode); the stand is a flat
marker 2 mm high and the bottom row rests on the table, so the rows stand
block on block without CLIPort's stand height and 1 cm vertical gaps; the
success check also asks that the earlier blocks still stand and that heights
match; MJX's solver runs 4 Newton iterations here (see the config).
"""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from unipi_jax.envs import robot
from unipi_jax.envs.scene import Marker, Part, sample_positions
from unipi_jax.envs.tasks.cliport import base, colours
from unipi_jax.envs.tasks.stack_block_pyramid import language

# pyramid places in the stand frame (x across the stand, y along it; z in block half edges)
_PLACES = np.array([[0, -0.05, 1], [0, 0.0, 1], [0, 0.05, 1],
                    [0, -0.025, 3], [0, 0.025, 3], [0, 0.0, 5]], np.float32)
TILE_HALF = 0.025                   # half edge of a stand tile (m)
STAND_HALF_HEIGHT = 0.001
BROWN = np.asarray(colours.COLOURS["brown"], np.float32) / 255.0
SHADES = (1.35, 1.0, 0.65)          # lightest, middle, darkest: factors on Ravens' brown
CLEARANCE = 0.03                    # a carried block's bottom passes this far above its place's top (m)


def stand_marker():
  """The three-tile stand (a mocap marker; tiles along its y axis, lightest at -y)."""
  parts = tuple(Part("box", (TILE_HALF, TILE_HALF, STAND_HALF_HEIGHT), pos=(0.0, y, STAND_HALF_HEIGHT),
                     collide=False, rgba=tuple(np.clip(BROWN * f, 0, 1).tolist()) + (1.0,))
                for y, f in zip((-0.05, 0.0, 0.05), SHADES))
  return Marker(parts=parts, mocap=True)


@dataclasses.dataclass(frozen=True)
class StackBlockPyramidConfig(base.CliportConfig):
  """CLIPort-suite fields (see CliportConfig) plus the task's.

  Attributes:
    colour_set: "seen" (CLIPort's train colours in every mode) or "unseen" (train colours in
      mode "train", the eval colours in "val" and "test"); fixed by the task's name.
    pos_eps: xy tolerance of a block at its place (m).
    rot_eps: yaw tolerance (rad), modulo a quarter turn.

  Solver: 4 Newton iterations with 8 line-search steps (the scene's default is 2 and 4): with
  five blocks standing in the pyramid, MJX's solver diverged within three control steps at 2
  iterations in every scene tried (the C engine held them), and held them at 3 or more.
  """
  num_blocks: int = language.NUM_BLOCKS
  block_block_collision: bool = True
  iterations: int = 4
  ls_iterations: int = 8
  markers: tuple = (stand_marker(),)
  colour_set: str = "seen"
  pos_eps: float = 0.01
  rot_eps: float = float(np.deg2rad(15))

  def validate(self):
    super().validate()
    name = type(self).__name__
    if (self.num_blocks != language.NUM_BLOCKS or self.objects or not self.block_block_collision
        or len(self.markers) != 1):
      raise ValueError(f"{name}: the pyramid needs num_blocks={language.NUM_BLOCKS} cubes (objects=()), "
                       f"block_block_collision=True and the stand as its one marker (got "
                       f"num_blocks={self.num_blocks}, {len(self.objects)} objects, "
                       f"block_block_collision={self.block_block_collision}, {len(self.markers)} markers)")


class StackBlockPyramidEnv(base.LanguageGoals, base.CliportEnv):
  """One step of building a six-block pyramid on a three-shade stand."""
  config_cls = StackBlockPyramidConfig
  language = language
  GOAL_KINDS = language.GOAL_KINDS
  goal_size = language.GOAL_SIZE

  def __init__(self, config=None):
    super().__init__(config)
    self._stand_mocap = int(self.scene.marker_mocap[0])

  # ---- reset --------------------------------------------------------------

  def task_setup(self, rng, state, layout, goal):
    """The step's scene: earlier blocks on their places, the rest on the table; the plan."""
    c = self.config
    k_xy, k_yaw, k_col = jax.random.split(rng, 3)
    step = goal[0]
    stand_r = float(np.hypot(TILE_HALF + c.block_half, 0.05 + TILE_HALF + c.block_half))
    radii = jnp.asarray([stand_r] + [np.sqrt(2) * c.block_half] * c.num_blocks, jnp.float32)
    xy = sample_positions(k_xy, radii, c.region_lo, c.region_hi, c.placement_attempts,
                          c.placement_margin)
    yaw = jax.random.uniform(k_yaw, (1 + c.num_blocks,), minval=-np.pi, maxval=np.pi)
    stand_pos, stand_yaw = jnp.concatenate([xy[0], jnp.zeros(1)]), yaw[0]
    places = self.places(stand_pos, stand_yaw)
    placed = jnp.arange(c.num_blocks) < step
    table = jnp.concatenate([xy[1:], jnp.full((c.num_blocks, 1), c.block_half)], axis=1)
    layout = dict(layout, block_pos=jnp.where(placed[:, None], places, table),
                  block_yaw=jnp.where(placed, stand_yaw, yaw[1:]))
    state = self.apply_layout(state, layout)
    d = state.data
    state = state.replace(data=d.replace(
        mocap_pos=d.mocap_pos.at[self._stand_mocap].set(stand_pos),
        mocap_quat=d.mocap_quat.at[self._stand_mocap].set(robot.yaw_quat(stand_yaw))))
    colour = self._block_colours(k_col, goal)
    pick_pos = layout["block_pos"][step]
    dyaw = base.align_dyaw(layout["block_yaw"][step], stand_yaw)
    task = self.make_task(goal, jnp.stack([step, jnp.int32(-1)]), jnp.stack([pick_pos, pick_pos]),
                          jnp.stack([places[step], places[step]]), jnp.stack([dyaw, 0.0]), colour,
                          {"stand_pos": stand_pos, "stand_yaw": stand_yaw, "places": places})
    return state.replace(task=task, geom_rgba=self.paint_blocks(state.geom_rgba, colour))

  def places(self, stand_pos, stand_yaw):
    """float[6, 3] world pyramid places of a stand at (stand_pos, stand_yaw)."""
    local = jnp.asarray(_PLACES) * jnp.asarray([1.0, 1.0, self.config.block_half])
    xy = stand_pos[:2] + local[:, :2] @ base.rot2(stand_yaw).T
    return jnp.concatenate([xy, local[:, 2:]], axis=1)

  def _block_colours(self, rng, goal):
    """int32[6]: the goal's colours at their blocks, the others distinct from the colour list."""
    step = goal[0]
    n = language.NUM_BLOCKS
    sup = jnp.asarray([[n, n]] * 3 + [list(language.SUPPORTS[s]) for s in (3, 4, 5)], jnp.int32)[step]
    fixed = jnp.full(n, -1, jnp.int32).at[step].set(goal[1])
    fixed = fixed.at[sup[0]].set(goal[2], mode="drop").at[sup[1]].set(goal[3], mode="drop")
    pool = jnp.asarray(self.colour_list(), jnp.int32)
    used = jnp.any(pool[:, None] == fixed[None, :], axis=1)
    order = jnp.argsort(jax.random.uniform(rng, pool.shape) + 2.0 * used)
    free = fixed < 0
    return jnp.where(free, pool[order][jnp.cumsum(free) - 1], fixed)

  # ---- success, oracle ----------------------------------------------------

  def placed_ok(self, state):
    """bool[6]: each block rests at its pyramid place (pos_eps, z_tol, rot_eps)."""
    c, x = self.config, state.task.extra
    q = state.data.qpos[self._bq]
    err = q[:, :3] - x["places"]
    rot = jax.vmap(robot.quat_to_mat)(q[:, 3:])
    yaw = jnp.arctan2(rot[:, 1, 0], rot[:, 0, 0])
    turn = jnp.abs(base.align_dyaw(yaw, x["stand_yaw"]))
    return (self.resting(state) & (jnp.linalg.norm(err[:, :2], axis=1) < c.pos_eps)
            & (jnp.abs(err[:, 2]) < c.z_tol) & (turn < c.rot_eps))

  def pick_done(self, state):
    """bool[2]: the step's block and every block before it stand at their places; True."""
    step = state.task.goal[0]
    ok = jnp.all(self.placed_ok(state) | (jnp.arange(self.config.num_blocks) > step))
    return jnp.stack([ok, jnp.bool_(True)])

  def carry_height(self, state):
    """Tip height while carrying: the base's, or higher so the block clears the pyramid."""
    place_z = state.task.place_pos[0, 2]
    return jnp.maximum(base.HOVER, place_z + 3 * self.config.block_half + CLEARANCE)

  def waypoints(self, state):
    """The base's waypoints with the hover rows of the pick raised to `carry_height`."""
    wp = super().waypoints(state)
    return wp.at[jnp.asarray([1, 3]), 2].set(self.carry_height(state))


StackBlockPyramidSeqSeenColors = base.variant(
    StackBlockPyramidEnv, "StackBlockPyramidSeqSeenColors",
    "stack-block-pyramid-seq-seen-colors: CLIPort's train colours in every mode", colour_set="seen")
StackBlockPyramidSeqUnseenColors = base.variant(
    StackBlockPyramidEnv, "StackBlockPyramidSeqUnseenColors",
    "stack-block-pyramid-seq-unseen-colors: the eval colours in modes 'val' and 'test'",
    colour_set="unseen")
