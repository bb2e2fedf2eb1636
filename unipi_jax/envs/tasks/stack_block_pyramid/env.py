"""stack-block-pyramid-seq-{seen,unseen}-colors (CLIPort, after Ravens' stack-block-pyramid).

Scene: a stand of three square tiles in a row (lightest, middle and darkest
brown; 15 x 5 cm, CLIPort's stand size) at a random pose, and six 4 cm blocks of
distinct colours from the task's colour set. CLIPort builds the pyramid in six
language steps (see `language`); an episode here is one of them: the blocks of
the earlier steps already stand at their pyramid places (bottom row on the
tiles, middle row on the bottom row, top on the middle), the rest lie at random
poses on the table, and the instruction asks for the step's block. The step
and the colours come from the goal; the colours no instruction names are drawn
per episode.

Success (`success`; CLIPort's "pose" metric, tightened): every block placed so
far, the new one included, rests (not held) with its centre within `pos_eps`
(1 cm, CLIPort's) of its pyramid place in xy and `z_tol` in height, and its yaw
within `rot_eps` (15 degrees, CLIPort's) of the stand's, modulo the cube's
quarter-turn symmetry.

The oracle (`pick_place_oracle`) takes the block named by the instruction,
turns it by the smallest angle that squares it with the stand, and sets it
down on its place: every choice follows from the first frame and the text.

Where we differ from CLIPort: one step per episode, the earlier ones done at
reset (CLIPort runs the whole sequence in one episode); the stand is a flat
visual marker 2 mm high and the bottom row rests on the table, so the rows sit
at block-height steps without CLIPort's 1 cm vertical gaps; the success check
also asks that the earlier blocks still stand and that heights match;
`split` picks the colour set as CLIPort's train/test modes do (see `SPLITS`).
"""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from mujoco import mjx

from unipi_jax.envs import core, robot
from unipi_jax.envs.precision import full_precision
from unipi_jax.envs.scene import sample_positions
from unipi_jax.envs.tasks import colours
from unipi_jax.envs.tasks import pick_place_oracle as ppo
from unipi_jax.envs.tasks.stack_block_pyramid import language

PROGRESS_STAGES = ("grasped", "placed", "success")
SPLITS = ("train", "test", "all")
# pyramid places in the stand frame (x across the stand, y along it), in block half edges
_PLACES = np.array([[0, -0.05, 1], [0, 0.0, 1], [0, 0.05, 1],
                    [0, -0.025, 3], [0, 0.025, 3], [0, 0.0, 5]], np.float32)
TILE_HALF = 0.025       # half edge of a stand tile (m)
SHADES = (1.3, 1.0, 0.7)  # lightest, middle, darkest: factors on Ravens' brown


@dataclasses.dataclass(frozen=True)
class StackBlockPyramidConfig(core.EnvConfig):
  """Scene/control fields (see EnvConfig) plus the task's.

  Attributes:
    colours: the task's colour set: "seen" (CLIPort's train colours in every split) or
      "unseen" (train colours in split "train", the held-out colours in "test").
    split: "train", "test" or "all" (the union of both colour sets, CLIPort's "full").
    episode_length: control steps per episode.
    pos_eps: xy tolerance of a block at its place (m).
    z_tol: height tolerance of a block at its place (m).
    rot_eps: yaw tolerance (rad), modulo a quarter turn.

  Solver: 4 Newton iterations with 8 line-search steps (the scene's default is 2 and 4): with
  five blocks standing in the pyramid MJX's solver diverged within three control steps at 2
  iterations in every scene tried (the C engine held them), and held them at 3 or more.
  """
  num_blocks: int = language.NUM_BLOCKS
  num_bowls: int = 0
  with_box: bool = False
  block_block_collision: bool = True
  iterations: int = 4
  ls_iterations: int = 8
  colours: str = "seen"
  split: str = "train"
  episode_length: int = 80
  pos_eps: float = 0.01
  z_tol: float = 0.01
  rot_eps: float = float(np.deg2rad(15))

  def validate(self):
    super().validate()
    name = type(self).__name__
    if self.colours not in ("seen", "unseen"):
      raise ValueError(f"{name}.colours={self.colours!r}: expected 'seen' or 'unseen'")
    if self.split not in SPLITS:
      raise ValueError(f"{name}.split={self.split!r}: expected one of {SPLITS}")
    if self.num_blocks != language.NUM_BLOCKS or self.with_box or not self.block_block_collision:
      raise ValueError(f"{name}: the pyramid needs num_blocks={language.NUM_BLOCKS}, with_box=False "
                       f"and block_block_collision=True (got {self.num_blocks}, {self.with_box}, "
                       f"{self.block_block_collision})")


def colour_set(config):
  """Colour indices (into colours.COLOUR_NAMES) of a config's colour set and split."""
  if config.split == "all":
    return tuple(sorted(set(colours.SEEN) | set(colours.UNSEEN)))
  return colours.UNSEEN if (config.colours == "unseen" and config.split == "test") else colours.SEEN


@struct.dataclass
class PyramidTask:
  """Task part of EnvState.

  Attributes:
    goal: int32[4] [step, colour, colour a, colour b] (see language).
    block_colour: int32[6] colour index of each block (block i is the block of step i).
    base_pos: float[3] centre of the stand (on the table).
    base_yaw: float yaw of the stand.
    places: float[6, 3] pyramid place of each block (world).
    plan: PickPlacePlan of the oracle (block `goal[0]` to its place).
    progress: bool[len(PROGRESS_STAGES)] stages reached so far.
  """
  goal: jax.Array
  block_colour: jax.Array
  base_pos: jax.Array
  base_yaw: jax.Array
  places: jax.Array
  plan: ppo.PickPlacePlan
  progress: jax.Array


class StackBlockPyramidEnv(core.Env):
  """One step of building a six-block pyramid on a three-shade stand."""
  config_cls = StackBlockPyramidConfig
  PROGRESS_STAGES = PROGRESS_STAGES
  GOAL_KINDS = language.GOAL_KINDS
  goal_size = language.GOAL_SIZE

  def __init__(self, config=None):
    super().__init__(config)
    self._colours = colour_set(self.config)
    self._goals = language.goal_table(self._colours)
    self._colour_rgb = jnp.asarray(colours.COLOUR_RGB)
    self._block_geom = np.asarray(self.scene.block_geom)

  # ---- goals (host) -------------------------------------------------------

  def goal_table(self, split=None):
    """int32[K, 4] every goal of ``split`` (None: config.split)."""
    if split is None:
      return self._goals.copy()
    if split not in SPLITS:
      raise ValueError(f"split={split!r}: expected one of {SPLITS}")
    return language.goal_table(colour_set(dataclasses.replace(self.config, split=split)))

  def goal_kinds(self, goals):
    """int32[B] index into GOAL_KINDS of goals int32[B, 4]."""
    self.check_goals(goals)
    return language.goal_kinds(goals)

  def demo_goals(self, seed, indices):
    """int32[B, 4] goals of demo episodes ``indices``: uniform over the goal table,
    deterministic per (seed, index)."""
    out = np.empty((len(indices), self.goal_size), np.int32)
    for j, i in enumerate(np.asarray(indices).tolist()):
      out[j] = self._goals[np.random.default_rng([int(seed), int(i), 3]).integers(len(self._goals))]
    return out

  def instruction(self, goal):
    """Instruction text of one goal (CLIPort's template)."""
    goal = np.asarray(goal)
    self.check_goals(goal[None])
    return language.instruction_text(goal)

  def check_goals(self, goals):
    """ValueError naming the first goal row that is not a goal of this env's colour set."""
    language.check_goals(goals, self._colours)

  def check_demo_length(self, length):
    """ValueError if an episode of `length` control steps cannot hold the oracle's schedule."""
    ppo.check_episode_length(length)

  # ---- reset --------------------------------------------------------------

  def sample_goal(self, rng):
    """A uniform goal of the goal table (jittable)."""
    return jnp.asarray(self._goals)[jax.random.randint(rng, (), 0, len(self._goals))]

  def reset(self, rng, goal=None):
    """A fresh episode; with ``goal`` int32[4] that step and those colours."""
    rng, k_goal, k_xy, k_yaw, k_col = jax.random.split(rng, 5)
    goal = self.sample_goal(k_goal) if goal is None else jnp.asarray(goal, jnp.int32)
    c = self.config
    step = goal[0]
    base_r = float(np.hypot(TILE_HALF + c.block_half, 0.05 + TILE_HALF + c.block_half))
    radii = jnp.asarray([base_r] + [np.sqrt(2) * c.block_half] * c.num_blocks, jnp.float32)
    xy = sample_positions(k_xy, radii, c.region_lo, c.region_hi, c.placement_attempts,
                          c.placement_margin)
    yaw = jax.random.uniform(k_yaw, (1 + c.num_blocks,), minval=-np.pi, maxval=np.pi)
    base_pos = jnp.concatenate([xy[0], jnp.zeros(1)])
    places = self.places(base_pos, yaw[0])
    placed = jnp.arange(c.num_blocks) < step
    table = jnp.concatenate([xy[1:], jnp.full((c.num_blocks, 1), c.block_half)], axis=1)
    pos = jnp.where(placed[:, None], places, table)
    block_yaw = jnp.where(placed, yaw[0], yaw[1:])
    state = self.blank_state(rng)
    qpos = state.data.qpos.at[self._bq].set(
        jnp.concatenate([pos, jax.vmap(robot.yaw_quat)(block_yaw)], axis=1))
    plan = ppo.PickPlacePlan(pick_pos=pos[step], half_height=jnp.float32(c.block_half),
                             place_pos=places[step],
                             turn=ppo.wrap_turn(yaw[0] - block_yaw[step], np.pi / 2))
    task = PyramidTask(goal=goal, block_colour=self._block_colours(k_col, goal),
                       base_pos=base_pos, base_yaw=yaw[0], places=places, plan=plan,
                       progress=jnp.zeros(len(PROGRESS_STAGES), bool))
    state = state.replace(data=state.data.replace(qpos=qpos), task=task)
    state = state.replace(geom_rgba=self._colour_geoms(state))
    return state.replace(data=mjx.kinematics(self.mjx_model, state.data))

  def blank_state(self, rng):
    """EnvState with the arm at home, every block active, nothing held (before the layout)."""
    qpos = self._data0.qpos.at[self._arm].set(jnp.asarray(robot.HOME_Q, jnp.float32))
    return core.EnvState(
        data=self._data0.replace(qpos=qpos), rng=rng, step=jnp.int32(0), attached=jnp.int32(-1),
        attach_pos=jnp.zeros(3), attach_quat=jnp.array([1.0, 0, 0, 0]),
        suction=jnp.bool_(False), geom_rgba=jnp.asarray(self._rgba0),
        block_active=jnp.ones(self.config.num_blocks, bool))

  def places(self, base_pos, base_yaw):
    """float[6, 3] world pyramid places of a stand at (base_pos, base_yaw)."""
    local = jnp.asarray(_PLACES) * jnp.asarray([1.0, 1.0, self.config.block_half])
    cy, sy = jnp.cos(base_yaw), jnp.sin(base_yaw)
    x = base_pos[0] + cy * local[:, 0] - sy * local[:, 1]
    y = base_pos[1] + sy * local[:, 0] + cy * local[:, 1]
    return jnp.stack([x, y, local[:, 2]], axis=1)

  def _block_colours(self, rng, goal):
    """int32[6]: the goal's colours at their blocks, the others distinct from the colour set."""
    step = goal[0]
    sup = jnp.asarray([[-1, -1]] * 3 + [list(language.SUPPORTS[s]) for s in (3, 4, 5)], jnp.int32)[step]
    fixed = jnp.full(language.NUM_BLOCKS, -1, jnp.int32).at[step].set(goal[1])
    upper = step >= 3
    fixed = fixed.at[jnp.where(upper, sup[0], language.NUM_BLOCKS)].set(goal[2], mode="drop")
    fixed = fixed.at[jnp.where(upper, sup[1], language.NUM_BLOCKS)].set(goal[3], mode="drop")
    pool = jnp.asarray(self._colours, jnp.int32)
    used = jnp.any(pool[:, None] == fixed[None, :], axis=1)
    order = jnp.argsort(jax.random.uniform(rng, pool.shape) + 2.0 * used)
    free = fixed < 0
    rest = pool[order][jnp.cumsum(free) - 1]
    return jnp.where(free, rest, fixed)

  def _colour_geoms(self, state):
    rgb = self._colour_rgb[state.task.block_colour]
    return state.geom_rgba.at[self._block_geom, :3].set(rgb)

  # ---- success, progress, oracle -------------------------------------------

  def placed_ok(self, state):
    """bool[6]: each block rests at its pyramid place (pos_eps, z_tol, rot_eps)."""
    c, t = self.config, state.task
    q = state.data.qpos[self._bq]
    err = q[:, :3] - t.places
    rot = jax.vmap(robot.quat_to_mat)(q[:, 3:])
    yaw = jnp.arctan2(rot[:, 1, 0], rot[:, 0, 0])
    turn = jnp.abs(ppo.wrap_turn(yaw - t.base_yaw, np.pi / 2))
    resting = jnp.arange(c.num_blocks) != state.attached
    return (resting & (jnp.linalg.norm(err[:, :2], axis=1) < c.pos_eps)
            & (jnp.abs(err[:, 2]) < c.z_tol) & (turn < c.rot_eps))

  def success(self, state):
    """bool[]: the step's block and every block before it stand at their places (vmappable)."""
    step = state.task.goal[0]
    return jnp.all(self.placed_ok(state) | (jnp.arange(self.config.num_blocks) > step))

  def task_step(self, prev, state, action):
    """Updates the progress flags (grasped, placed, success)."""
    del action
    t = state.task
    step = t.goal[0]
    near = (jnp.linalg.norm(self.block_pos(state)[step, :2] - t.places[step, :2])
            < 2 * self.config.pos_eps) & (state.attached != step)
    now = jnp.stack([state.attached == step, near & prev.task.progress[0], self.success(state)])
    return state.replace(task=t.replace(progress=prev.task.progress | now))

  def progress(self, state):
    """bool[..., len(PROGRESS_STAGES)] stages reached so far (works on batched states)."""
    return state.task.progress

  @full_precision
  def oracle_action(self, state):
    """float[7] action of the scripted oracle for one unbatched state."""
    return ppo.oracle_action(state.task.plan, state.step, self.arm_qpos(state))


@dataclasses.dataclass(frozen=True)
class SeenColoursConfig(StackBlockPyramidConfig):
  """stack-block-pyramid-seq-seen-colors: CLIPort's train colours in every split."""
  colours: str = "seen"


@dataclasses.dataclass(frozen=True)
class UnseenColoursConfig(StackBlockPyramidConfig):
  """stack-block-pyramid-seq-unseen-colors: the held-out colours in split "test"."""
  colours: str = "unseen"


class StackBlockPyramidSeqSeenColors(StackBlockPyramidEnv):
  """stack-block-pyramid-seq-seen-colors."""
  config_cls = SeenColoursConfig


class StackBlockPyramidSeqUnseenColors(StackBlockPyramidEnv):
  """stack-block-pyramid-seq-unseen-colors."""
  config_cls = UnseenColoursConfig
