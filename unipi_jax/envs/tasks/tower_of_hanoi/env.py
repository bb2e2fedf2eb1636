"""tower-of-hanoi-seq-{seen,unseen}-colors (CLIPort, after Ravens' towers-of-hanoi).

Scene: a stand of three 12 cm tiles in a row (lighter brown, middle, darker
brown; 36 x 12 cm, CLIPort's stand size; a visual marker with a peg dot at
each of the three rods, 12 cm apart as in CLIPort) at a random pose, and three
disks of distinct colours of the task's colour list. CLIPort stacks the disks
on the lighter side and gives the seven moves of the optimal solution one
instruction each (see `language`); an episode here is one move: the disks
stand where the earlier moves left them and the instruction names the disk
to move and its rod. The goal fixes the move and the moved disk's colour; the
other two colours are drawn per episode.

Disks look like disks and collide as boxes: each is a visual cylinder over an
invisible box collider inscribed in it (MJX has no cylinder-box collision,
FACTS.md), 1.5 cm thick (CLIPort's disk spacing), of radius 2.7, 3.4 and 4.1 cm
(the smallest covers at least 16 px at 48x64; tested).

Success (`success`): the moved disk rests (not held) within `pos_eps` (1 cm,
CLIPort's) of its rod in xy and within `z_tol` of its height on that rod's
stack, and the other two disks still stand on their rods the same way. No yaw
condition: a disk is round (CLIPort's symmetry 0).

The oracle (`CliportEnv`'s schedule, one pick) lifts the disk of the named
colour and sets it on the named rod's stack: both follow from the first frame
and the text.

Where we differ from CLIPort: one move per episode, the earlier moves done at
reset (CLIPort plays all seven in one episode); the rods are flat peg dots
and the disks solid (CLIPort threads rings on upright pegs), so nothing guides
a disk but the place the oracle chooses; the stand is a 2 mm marker and the
disks rest on the table; disk sizes are ours (above); success also checks the
disks that do not move and the height.
"""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from unipi_jax.envs import robot
from unipi_jax.envs.scene import Marker, ObjectShape, Part, sample_positions
from unipi_jax.envs.tasks.cliport import base, colours
from unipi_jax.envs.tasks.tower_of_hanoi import language

ROD_Y = (-0.12, 0.0, 0.12)          # rods along the stand's y axis (CLIPort's)
TILE_HALF = 0.06                    # half edge of a stand tile (m)
STAND_HALF_HEIGHT = 0.001
PEG_RADIUS = 0.008
DISK_RADII = (0.027, 0.034, 0.041)  # small, medium, large
DISK_HALF = 0.0075                  # half thickness of a disk
COLLIDER = 0.7                      # collider box half edge / disk radius (inscribed: < 1/sqrt(2))
BROWN = np.asarray(colours.COLOURS["brown"], np.float32) / 255.0
SHADES = (1.35, 1.0, 0.65)          # lighter, middle, darker


def disk_shape(radius, name):
  """A disk: visual cylinder over an invisible inscribed box collider."""
  return ObjectShape(name=name, mass=0.05, parts=(
      Part("cylinder", (radius, DISK_HALF), collide=False),
      Part("box", (COLLIDER * radius, COLLIDER * radius, DISK_HALF), collide=True, visible=False,
           rgba=(0.5, 0.5, 0.5, 0.0))))


def stand_marker():
  """The three-tile stand with a dark peg dot at each rod (a mocap marker)."""
  rgba = lambda f: tuple(np.clip(BROWN * f, 0, 1).tolist()) + (1.0,)
  tiles = tuple(Part("box", (TILE_HALF, TILE_HALF, STAND_HALF_HEIGHT), pos=(0.0, y, STAND_HALF_HEIGHT),
                     collide=False, rgba=rgba(f)) for y, f in zip(ROD_Y, SHADES))
  pegs = tuple(Part("cylinder", (PEG_RADIUS, 0.0005), pos=(0.0, y, 2 * STAND_HALF_HEIGHT + 0.0005),
                    collide=False, rgba=(0.2, 0.15, 0.12, 1.0)) for y in ROD_Y)
  return Marker(parts=tiles + pegs, mocap=True)


@dataclasses.dataclass(frozen=True)
class TowerOfHanoiConfig(base.CliportConfig):
  """CLIPort-suite fields (see CliportConfig) plus the task's.

  Attributes:
    colour_set: "seen" or "unseen" (CLIPort's colour lists; fixed by the task's name).
    pos_eps: xy tolerance of a disk on its rod (m).

  Solver: 4 Newton iterations with 8 line-search steps (the scene's default is 2 and 4): at 2,
  MJX's solver threw stacked disks off the table within a few control steps.
  """
  num_blocks: int = language.NUM_DISKS
  block_block_collision: bool = True
  iterations: int = 4
  ls_iterations: int = 8
  objects: tuple = tuple(disk_shape(r, n) for r, n in zip(DISK_RADII, ("small disk", "medium disk",
                                                                        "large disk")))
  markers: tuple = (stand_marker(),)
  colour_set: str = "seen"
  pos_eps: float = 0.01

  def validate(self):
    super().validate()
    name = type(self).__name__
    if (self.num_blocks != language.NUM_DISKS or len(self.objects) != language.NUM_DISKS
        or not self.block_block_collision or len(self.markers) != 1):
      raise ValueError(f"{name}: Hanoi needs its {language.NUM_DISKS} disks as objects, "
                       f"block_block_collision=True and the stand as its one marker (got "
                       f"num_blocks={self.num_blocks}, {len(self.objects)} objects, "
                       f"block_block_collision={self.block_block_collision}, {len(self.markers)} markers)")


class TowerOfHanoiEnv(base.LanguageGoals, base.CliportEnv):
  """One move of the three-disk tower of Hanoi."""
  config_cls = TowerOfHanoiConfig
  language = language
  GOAL_KINDS = language.GOAL_KINDS
  goal_size = language.GOAL_SIZE

  def __init__(self, config=None):
    super().__init__(config)
    self._stand_mocap = int(self.scene.marker_mocap[0])
    self._disk_half = np.asarray(self.block_extents()[:, 2], np.float32)

  # ---- reset --------------------------------------------------------------

  def task_setup(self, rng, state, layout, goal):
    """The disks where the earlier moves left them; the plan of this move."""
    c = self.config
    k_xy, k_yaw, k_col = jax.random.split(rng, 3)
    step = goal[0]
    stand_r = float(np.hypot(TILE_HALF, ROD_Y[2] + TILE_HALF))
    xy = sample_positions(k_xy, jnp.asarray([stand_r], jnp.float32), c.region_lo, c.region_hi,
                          c.placement_attempts, c.placement_margin)
    yaw = jax.random.uniform(k_yaw, (1 + language.NUM_DISKS,), minval=-np.pi, maxval=np.pi)
    stand_pos, stand_yaw = jnp.concatenate([xy[0], jnp.zeros(1)]), yaw[0]
    move = jnp.asarray(language.MOVES)[step]
    before = jnp.asarray(language.RODS_BEFORE)[step]
    after = before.at[move[0]].set(move[2])
    pos_before = self.stacked(stand_pos, stand_yaw, before)
    target = self.stacked(stand_pos, stand_yaw, after)
    layout = dict(layout, block_pos=pos_before, block_yaw=yaw[1:])
    state = self.apply_layout(state, layout)
    d = state.data
    state = state.replace(data=d.replace(
        mocap_pos=d.mocap_pos.at[self._stand_mocap].set(stand_pos),
        mocap_quat=d.mocap_quat.at[self._stand_mocap].set(robot.yaw_quat(stand_yaw))))
    colour = self._disk_colours(k_col, move[0], goal[1])
    disk = move[0]
    task = self.make_task(goal, jnp.stack([disk, jnp.int32(-1)]),
                          jnp.stack([pos_before[disk]] * 2), jnp.stack([target[disk]] * 2),
                          jnp.zeros(2), colour, {"stand_pos": stand_pos, "stand_yaw": stand_yaw,
                                                 "target": target})
    return state.replace(task=task, geom_rgba=self.paint_blocks(state.geom_rgba, colour))

  def rod_xy(self, stand_pos, stand_yaw):
    """float[3, 2] world xy of the three rods."""
    local = jnp.stack([jnp.zeros(3), jnp.asarray(ROD_Y, jnp.float32)], axis=1)
    return stand_pos[:2] + local @ base.rot2(stand_yaw).T

  def stacked(self, stand_pos, stand_yaw, rods):
    """float[3, 3] centres of the disks when disk i is on rod rods[i], larger disks below."""
    h = jnp.asarray(self._disk_half)
    below = (rods[None, :] == rods[:, None]) & (jnp.arange(3)[None, :] > jnp.arange(3)[:, None])
    z = h + jnp.sum(jnp.where(below, 2 * h[None, :], 0.0), axis=1)
    return jnp.concatenate([self.rod_xy(stand_pos, stand_yaw)[rods], z[:, None]], axis=1)

  def _disk_colours(self, rng, disk, colour):
    """int32[3]: `colour` on `disk`, the others distinct colours of the colour list."""
    pool = jnp.asarray(self.colour_list(), jnp.int32)
    order = jnp.argsort(jax.random.uniform(rng, pool.shape) + 2.0 * (pool == colour))
    others = pool[order]
    slot = jnp.arange(3) - (jnp.arange(3) > disk)
    return jnp.where(jnp.arange(3) == disk, colour, others[slot]).astype(jnp.int32)

  # ---- success ------------------------------------------------------------

  def disks_ok(self, state):
    """bool[3]: each disk rests on its rod after this move (pos_eps in xy, z_tol in height)."""
    c = self.config
    err = self.block_pos(state) - state.task.extra["target"]
    return (self.resting(state) & (jnp.linalg.norm(err[:, :2], axis=1) < c.pos_eps)
            & (jnp.abs(err[:, 2]) < c.z_tol))

  def pick_done(self, state):
    """bool[2]: every disk stands where the move leaves it; True."""
    return jnp.stack([jnp.all(self.disks_ok(state)), jnp.bool_(True)])


TowerOfHanoiSeqSeenColors = base.variant(
    TowerOfHanoiEnv, "TowerOfHanoiSeqSeenColors",
    "tower-of-hanoi-seq-seen-colors: CLIPort's train colours in every mode", colour_set="seen")
TowerOfHanoiSeqUnseenColors = base.variant(
    TowerOfHanoiEnv, "TowerOfHanoiSeqUnseenColors",
    "tower-of-hanoi-seq-unseen-colors: the eval colours in modes 'val' and 'test'",
    colour_set="unseen")
