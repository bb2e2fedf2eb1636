"""Combinatorial paint-and-place task (paper 4.1, after PDSketch's painting factory).

Scene (all poses random each episode, sampled by `Env.sample_layout`): white
blocks on the table, coloured bowls, and a placement box. A white block resting
in a bowl (released, on the table inside the bowl's disc) takes the bowl's
colour: `task.block_colour` and `state.geom_rgba` are updated after every
control step.

Instructions (see `language`):
  Place     "put a red block in the box": some red block rests in the box.
  Relation  "put a red block left of the cyan block": some red block rests in
            the box, displaced from the cyan block in the named direction as
            seen from the camera (`success` holds the tolerances).

Relation episodes start with the reference block already painted and resting
in the box (block 0, at the box centre with a small random offset in the box
frame); in place episodes block 0 is parked off the table. This is the closest
single-demonstration form of the paper's task: the robot must paint a white
block and place it so that the relation to an existing block holds, and the
reference position does not reveal the relation. Every episode has a bowl of
the goal colour (bowl colours are distinct).

The oracle's choices follow from the first frame and the instruction alone:
  * it takes the white block nearest to the bowl of the goal colour
    (`PaintPlaceTask.pick_block`; blocks 1.. all start white);
  * Place: it puts the block at the box centre (`place_jitter`, default 0);
    Relation: at `relation_offset` from the reference block along the named
    direction (the reference block is visible in the box).

Progress (`PaintPlaceEnv.progress`, for failure breakdowns): flags that turn on
during an episode and stay on, in the order of the task (`PROGRESS_STAGES`):
a white block was grasped; a white block took some bowl's colour (the goal's or
another: "dipped" without "painted" is a wrong bowl); a block took the goal
colour; a block of the goal colour was grasped; a block of the goal colour rests
in the box; the goal holds.
"""
import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct
from mujoco import mjx

from unipi_jax.envs import core, robot
from unipi_jax.envs.tasks.paint_place import language, oracle
from unipi_jax.envs.tasks.paint_place import success as checks

SPLITS = ("seen", "novel", "all")
PROGRESS_STAGES = ("grasped", "dipped", "painted", "regrasped", "placed", "success")


@dataclasses.dataclass(frozen=True)
class PaintPlaceConfig(core.EnvConfig):
  """Scene/control fields (see EnvConfig) plus the task's.

  Attributes:
    split: instruction set reset samples from: "seen", "novel" or "all".
    split_seed: seed of the 70/30 language split.
    place_fraction: probability that reset draws a Place (vs Relation) goal.
    relation_offset: centre distance the oracle leaves along the relation axis (m).
    ref_jitter: half range of the reference block's offset from the box centre (m, box frame).
    place_jitter: half range of the oracle's Place target around the box centre (m, box frame);
      0 (default) keeps the target at the centre, so it can be inferred from the first frame.
    paint_z: a released block paints when its centre is below block_half + paint_z.
    episode_length: control steps per episode (video frames - 1).
    edge_margin, z_tol, rel_margin, rel_lateral: success tolerances (SuccessConfig).
  """
  num_blocks: int = 4
  num_bowls: int = 3
  box_inner_half: tuple = (0.10, 0.10)
  split: str = "seen"
  split_seed: int = language.DEFAULT_SPLIT_SEED
  place_fraction: float = 0.5
  relation_offset: float = 0.06
  ref_jitter: float = 0.015
  place_jitter: float = 0.0
  paint_z: float = 0.006
  episode_length: int = 80
  edge_margin: float = 0.005
  z_tol: float = 0.01
  rel_margin: float = 0.03
  rel_lateral: float = 0.03

  def validate(self):
    super().validate()
    if self.split not in SPLITS:
      raise ValueError(f"PaintPlaceConfig.split={self.split!r}: expected one of {SPLITS}")
    if not 0.0 <= self.place_fraction <= 1.0:
      raise ValueError(f"PaintPlaceConfig.place_fraction={self.place_fraction}: expected in [0, 1]")
    if self.num_blocks < 2 or not self.with_box:
      raise ValueError(f"paint_place needs num_blocks >= 2 (got {self.num_blocks}) and a box")
    if not 1 <= self.num_bowls <= len(language.COLOURS):
      raise ValueError(f"PaintPlaceConfig.num_bowls={self.num_bowls}: expected 1..{len(language.COLOURS)}")
    reach = self.relation_offset + self.ref_jitter + self.edge_margin
    if reach > min(self.box_inner_half) or self.relation_offset <= self.rel_margin:
      raise ValueError(f"relation_offset={self.relation_offset} must exceed rel_margin={self.rel_margin} "
                       f"and, with ref_jitter and edge_margin, fit box_inner_half={self.box_inner_half}")


@struct.dataclass
class PaintPlaceTask:
  """Task part of EnvState.

  Attributes:
    goal: int32[4] [kind, colour, relation, reference colour] (see language).
    block_colour: int32[num_blocks], colour index of each block, -1 = white.
    bowl_colour: int32[num_bowls], colour index of each bowl (distinct).
    goal_bowl: int32, the bowl of the goal colour.
    pick_block: int32, the oracle's block: the white block (index >= 1) nearest to the goal bowl.
    pick_pos: float[3], initial centre of the oracle's block.
    place_pos: float[3], where the oracle puts its block (satisfies the goal).
    progress: bool[len(PROGRESS_STAGES)], stages reached so far (see the module docstring).
  """
  goal: jax.Array
  block_colour: jax.Array
  bowl_colour: jax.Array
  goal_bowl: jax.Array
  pick_block: jax.Array
  pick_pos: jax.Array
  place_pos: jax.Array
  progress: jax.Array


class PaintPlaceEnv(core.Env):
  """Paint white blocks in bowls, then place them in the box as instructed."""
  config_cls = PaintPlaceConfig
  PROGRESS_STAGES = PROGRESS_STAGES
  GOAL_KINDS = language.KINDS   # goal[0]: PLACE, RELATION

  def __init__(self, config=None):
    super().__init__(config)
    c = self.config
    self.split = language.make_split(c.split_seed)
    goals = language.all_goals() if c.split == "all" else self.split.goals(c.split)
    self.goals = goals
    self._place_goals, self._rel_goals = language.by_kind(goals)
    right, back = camera_axes(self.mj_model, self.scene.camera)
    self.success_cfg = checks.SuccessConfig(
        box_half=tuple(c.box_inner_half), block_half=c.block_half, edge_margin=c.edge_margin,
        z_tol=c.z_tol, rel_margin=c.rel_margin, rel_lateral=c.rel_lateral,
        right=tuple(right), back=tuple(back))
    self._colour_rgba = jnp.asarray(language.COLOUR_RGBA)
    self._block_geom = np.asarray(self.scene.block_geom)
    self._bowl_geom = np.asarray(self.scene.bowl_geom)

  # ---- goals --------------------------------------------------------------

  def sample_goal(self, rng):
    """A goal of this env's split: Place with prob place_fraction, else Relation."""
    k_kind, k_p, k_r = jax.random.split(rng, 3)
    place = jnp.asarray(self._place_goals)[jax.random.randint(k_p, (), 0, len(self._place_goals))]
    rel = jnp.asarray(self._rel_goals)[jax.random.randint(k_r, (), 0, len(self._rel_goals))]
    if not len(self._rel_goals):
      return place
    if not len(self._place_goals):
      return rel
    return jnp.where(jax.random.uniform(k_kind) < self.config.place_fraction, place, rel)

  def reset(self, rng, goal=None):
    """A fresh episode; with ``goal`` int32[4] (e.g. ``language.parse(text)``) that goal."""
    state = super().reset(rng)
    if goal is None:
      return state
    goal = jnp.asarray(goal, jnp.int32)
    state = self._setup(jax.random.fold_in(state.rng, 1), state, goal, self.task_block_layout(state))
    return state.replace(data=mjx.kinematics(self.mjx_model, state.data))

  def task_block_layout(self, state):
    """Initial (pos, quat) of block 1..: the layout's, read back from the state."""
    return state.data.qpos[self._bq[1:]]

  def task_reset(self, rng, state):
    k_goal, k_setup = jax.random.split(rng)
    return self._setup(k_setup, state, self.sample_goal(k_goal), self.task_block_layout(state))

  def _setup(self, rng, state, goal, blocks_rest):
    """Colours, reference block and oracle targets for ``goal``; idempotent in ``state``."""
    c, s = self.config, self.scene
    k_bowl, k_ref, k_place, k_yaw = jax.random.split(rng, 4)
    relation = goal[0] == language.RELATION
    bowl_colour, goal_bowl = self._bowl_colours(k_bowl, goal[1])
    box_pos, box_yaw = self.box_pose(state)
    ref_local = jax.random.uniform(k_ref, (2,), minval=-c.ref_jitter, maxval=c.ref_jitter)
    ref_xy = box_pos[:2] + _rot2(box_yaw) @ ref_local
    park = jnp.asarray(s.park_block_pos[0], jnp.float32)
    ref_pos = jnp.where(relation, jnp.concatenate([ref_xy, jnp.full(1, c.block_half)]), park)
    yaw = jax.random.uniform(k_yaw, (), minval=-np.pi, maxval=np.pi)
    qpos = state.data.qpos.at[self._bq[0]].set(jnp.concatenate([ref_pos, robot.yaw_quat(yaw)]))
    qpos = qpos.at[self._bq[1:]].set(blocks_rest)
    active = state.block_active.at[0].set(relation)
    colour = jnp.full(c.num_blocks, -1, jnp.int32).at[0].set(jnp.where(relation, goal[3], -1))
    place_pos = self._place_target(k_place, goal, ref_pos, box_pos, box_yaw)
    bowl_xy = state.data.mocap_pos[np.asarray(s.bowl_mocap)][goal_bowl, :2]
    pick = 1 + jnp.argmin(jnp.linalg.norm(blocks_rest[:, :2] - bowl_xy, axis=1)).astype(jnp.int32)
    task = PaintPlaceTask(goal=goal, block_colour=colour, bowl_colour=bowl_colour,
                          goal_bowl=goal_bowl, pick_block=pick, pick_pos=blocks_rest[pick - 1, :3],
                          place_pos=place_pos, progress=jnp.zeros(len(PROGRESS_STAGES), bool))
    state = state.replace(data=state.data.replace(qpos=qpos), block_active=active, task=task)
    return state.replace(geom_rgba=self._colour_geoms(state))

  def _bowl_colours(self, rng, colour):
    """Distinct bowl colours, one of them ``colour``; returns (colours, its bowl index)."""
    n = len(language.COLOURS)
    others = jax.random.permutation(rng, n - 1)
    others = others + (others >= colour)  # skip ``colour``
    k = self.config.num_bowls
    goal_bowl = jax.random.randint(jax.random.fold_in(rng, 7), (), 0, k)
    colours = others[:k].at[goal_bowl].set(colour)
    return colours.astype(jnp.int32), goal_bowl.astype(jnp.int32)

  def _place_target(self, rng, goal, ref_pos, box_pos, box_yaw):
    cfg, c = self.success_cfg, self.config
    axes = jnp.asarray([[-cfg.right[0], -cfg.right[1]], list(cfg.right),
                        [-cfg.back[0], -cfg.back[1]], list(cfg.back)], jnp.float32)
    rel_xy = ref_pos[:2] + c.relation_offset * axes[jnp.maximum(goal[2], 0)]
    jitter = jax.random.uniform(rng, (2,), minval=-c.place_jitter, maxval=c.place_jitter)
    place_xy = box_pos[:2] + _rot2(box_yaw) @ jitter
    xy = jnp.where(goal[0] == language.RELATION, rel_xy, place_xy)
    return jnp.concatenate([xy, jnp.full(1, c.block_half)])

  # ---- painting -----------------------------------------------------------

  def _colour_geoms(self, state):
    """geom_rgba with block colours (alpha 0 for parked blocks) and bowl colours from the task."""
    t = state.task
    rgb = jnp.where(t.block_colour[:, None] >= 0, self._colour_rgba[jnp.maximum(t.block_colour, 0), :3],
                    jnp.asarray(language.WHITE_RGBA[:3]))
    alpha = state.block_active.astype(jnp.float32)[:, None]
    rgba = state.geom_rgba.at[self._block_geom].set(jnp.concatenate([rgb, alpha], axis=1))
    return rgba.at[self._bowl_geom, :3].set(self._colour_rgba[t.bowl_colour, :3])

  def task_step(self, prev, state, action):
    """Paints every released block resting inside a bowl with that bowl's colour; updates progress."""
    del action
    c = self.config
    pos = self.block_pos(state)
    bowls = state.data.mocap_pos[np.asarray(self.scene.bowl_mocap)]
    dist = jnp.linalg.norm(pos[:, None, :2] - bowls[None, :, :2], axis=-1)  # [N, M]
    resting = self.resting(state) & (pos[:, 2] < c.block_half + c.paint_z)
    inside = (dist <= c.bowl_radius) & resting[:, None]
    bowl = jnp.argmax(inside, axis=1)
    painted = jnp.any(inside, axis=1)
    colour = jnp.where(painted, state.task.bowl_colour[bowl], state.task.block_colour)
    state = state.replace(task=state.task.replace(block_colour=colour))
    state = state.replace(task=state.task.replace(progress=self._progress_now(prev, state)))
    return state.replace(geom_rgba=self._colour_geoms(state))

  def _progress_now(self, prev, state):
    """prev's progress flags or-ed with what holds after this step (see PROGRESS_STAGES)."""
    t = state.task
    goal_colour = t.block_colour == t.goal[1]
    held = jnp.maximum(state.attached, 0)
    holding = state.attached >= 0
    box_pos, box_yaw = self.box_pose(state)
    in_box = checks.in_box(self.block_pos(state), self.resting(state), box_pos, box_yaw,
                           self.success_cfg)
    now = jnp.stack([holding & (prev.task.block_colour[held] < 0),
                     jnp.any((prev.task.block_colour < 0) & (t.block_colour >= 0)),
                     jnp.any(goal_colour & state.block_active),
                     holding & goal_colour[held],
                     jnp.any(in_box & goal_colour),
                     self.success(state)])
    return prev.task.progress | now

  def progress(self, state):
    """bool[..., len(PROGRESS_STAGES)] stages reached so far (works on batched states)."""
    return state.task.progress

  # ---- queries ------------------------------------------------------------

  def box_pose(self, state):
    """(pos float[3], yaw float) of the box."""
    m = self.scene.box_mocap
    q = state.data.mocap_quat[m]
    return state.data.mocap_pos[m], 2.0 * jnp.arctan2(q[3], q[0])

  def resting(self, state):
    """bool[N]: active blocks not held by the tool."""
    return state.block_active & (jnp.arange(self.config.num_blocks) != state.attached)

  def success(self, state):
    """bool[]: the goal holds in ``state`` (vmappable)."""
    box_pos, box_yaw = self.box_pose(state)
    return checks.success(self.block_pos(state), state.task.block_colour, self.resting(state),
                          box_pos, box_yaw, state.task.goal, self.success_cfg)

  def oracle_action(self, state):
    """float[7] action of the scripted oracle (`oracle.oracle_action`) for one unbatched state."""
    return oracle.oracle_action(self, state)

  def check_demo_length(self, length):
    """ValueError if an episode of `length` control steps cannot hold the oracle's schedule."""
    oracle.check_episode_length(length)

  # ---- instruction choices (the diagnostic ladder's "choice" rung) --------

  CHOICE = "bowl"   # what the instruction picks among the scene's alternatives

  def choice_goals(self, state, goal):
    """(int32[K, 4], bool[K]): `goal` with its paint colour replaced by the colour of each of
    the scene's K bowls (row k names bowl k; row `state.task.goal_bowl` is `goal` itself),
    and which rows are goals of the language (a relation cannot paint the block the
    colour of its reference). Jittable, one scene."""
    goal = jnp.asarray(goal, jnp.int32)
    colours = state.task.bowl_colour
    rows = jnp.broadcast_to(goal, (colours.shape[0], goal.shape[0])).at[:, 1].set(colours)
    valid = (goal[0] != language.RELATION) | (colours != goal[3])
    return rows, valid

  def plan_choice(self, state, tips, label_steps):
    """int32[]: the bowl a plan's tool-tip path dips the block into. `tips` float[T, 3] holds
    one tip target per plan action, as the inverse dynamics reads them off a plan, and
    `label_steps` (host int[T]) the control step each one labels. The choice is the bowl
    nearest to the path's mean xy over the targets labelling the oracle's phases at the bowl
    (`oracle.BOWL_PHASES`). Jittable in state and tips."""
    at_bowl = np.isin(np.asarray(label_steps), oracle.phase_steps(oracle.BOWL_PHASES))
    if tips.shape[-2:] != (len(at_bowl), 3) or not at_bowl.any():
      raise ValueError(f"tips of shape {tips.shape} and label steps {np.asarray(label_steps).tolist()}: "
                       f"expected float[T, 3] with T = {len(at_bowl)} and some label step in the "
                       f"oracle's phases at the bowl {oracle.BOWL_PHASES} (control steps "
                       f"{oracle.phase_steps(oracle.BOWL_PHASES).tolist()})")
    xy = tips[np.flatnonzero(at_bowl), :2].mean(0)
    bowls = state.data.mocap_pos[np.asarray(self.scene.bowl_mocap), :2]
    return jnp.argmin(jnp.linalg.norm(bowls - xy, axis=-1)).astype(jnp.int32)

  # ---- the task interface (host side; see core.Env's task hooks) ----------

  @property
  def goal_size(self):
    """4: [kind, colour, relation, reference colour] (see language)."""
    return language.GOAL_SIZE

  def goal_table(self, split=None):
    """np.int32[K, 4] every goal of `split` ("seen", "novel", "all"; None: config.split),
    place goals first."""
    split = self.config.split if split is None else split
    if split not in SPLITS:
      raise ValueError(f"paint_place split {split!r}; expected one of {SPLITS}")
    goals = language.all_goals() if split == "all" else self.split.goals(split)
    return np.asarray(goals, np.int32)

  def goal_kinds(self, goals):
    """np.int32[B]: 0 (place) or 1 (relation) of int[B, 4] goals (goal[:, 0])."""
    return np.asarray(goals).reshape(-1, language.GOAL_SIZE)[:, 0].astype(np.int32)

  def demo_goals(self, seed, indices, split=None):
    """Goals of demo episodes `indices`: Place with prob place_fraction, uniform within a kind
    of `split`'s goals (None: config.split). Deterministic per (seed, episode index),
    independent of batching."""
    return language.sample_demo_goals(self.goal_table(split), self.config.place_fraction, seed,
                                      indices)

  def instruction(self, goal):
    """Host-side instruction text of a goal (numpy or jax int[4])."""
    return language.instruction_text(np.asarray(goal))

  def check_goals(self, goals):
    """ValueError naming the first row of int[4] / int[B, 4] `goals` that is not a goal of the
    language (`language.all_goals`)."""
    super().check_goals(goals)
    goals = np.asarray(goals).reshape(-1, language.GOAL_SIZE)
    known = {tuple(g) for g in language.all_goals().tolist()}
    for i, g in enumerate(goals.tolist()):
      if tuple(g) not in known:
        raise ValueError(f"goal row {i} = {g} is not a paint_place goal; expected [kind, colour, "
                         f"relation, reference colour] as language.parse gives, e.g. "
                         f"{language.parse('put a red block in the box').tolist()} or "
                         f"{language.parse('put a red block left of the cyan block').tolist()}")

  def split_info(self):
    """The seen/novel split (`language.Split.to_json`), a dataset's split.json."""
    return self.split.to_json()


def camera_axes(mj_model, camera):
  """Unit xy vectors of image-right and away-from-camera on the table plane."""
  d = mujoco.MjData(mj_model)
  mujoco.mj_forward(mj_model, d)
  mat = d.cam_xmat[camera].reshape(3, 3)
  right, back = mat[:2, 0], -mat[:2, 2]
  return (right / np.linalg.norm(right)).tolist(), (back / np.linalg.norm(back)).tolist()


def _rot2(yaw):
  c, s = jnp.cos(yaw), jnp.sin(yaw)
  return jnp.stack([jnp.stack([c, -s]), jnp.stack([s, c])])

