"""Shared base of the CLIPort-suite tasks: config, the two-pick oracle and the task interface.

Every CLIPort task here is "pick an object, place it at a target pose", at
most twice per episode: all tasks share one episode length (80 control
steps, one video length for one mixed dataset), and two pick-and-places fill
it, as in paint-and-place. A task subclass (`CliportEnv`) fills in:

  * `goal_size` and `_goal_table(split)`: the int32 goal vectors of a split;
  * `instruction(goal)`: CLIPort's language template filled from the goal;
  * `task_setup(rng, state, layout, goal)`: the scene of the goal (which
    objects are active, their poses and colours) and the oracle's plan,
    written into a task state with the fields of `PickPlaceTask`;
  * `pick_done(state)`: whether each planned pick is where the goal wants it,
    and `success(state)` when the goal is more than "both picks done".

Splits. `CliportConfig.split` is CLIPort's mode ("train", "val", "test"), the
instruction split of the task: the task name fixes the colour or object set
("seen" / "unseen", see `colours` and `objects`), and the mode picks the list
inside it. "all" is the union of the three modes.

The oracle (`oracle_action`) follows a fixed schedule (`PHASES`): approach
and descend onto pick 1, grasp, lift, carry (turning the tool by the plan's
`place_dyaw`, so a packed object lines up with its box), lower, release; the
same for pick 2; then home. Suction switches only on plan frames (steps 12,
32, 48 and 68: multiples of the 4-step plan stride of paper A.1) and every
grasp and release dwell lasts one stride. A pick of -1 (a one-pick episode)
keeps the arm at home with suction off during its cycle. Waypoints come from
quantities fixed at reset (`PickPlaceTask`), so the action at step t depends
only on the state, and every choice is made by a rule on the first frame and
the instruction (each task's docstring states its rule).
"""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from mujoco import mjx

from unipi_jax.envs import core, robot
from unipi_jax.envs.precision import full_precision
from unipi_jax.envs.tasks.cliport import colours

SPLITS = colours.MODES + ("all",)
HOVER = 0.12          # tip height while carrying (m)
GRASP_GAP = 0.003     # tip above the object's top face when grasping (m)
RELEASE_GAP = 0.008   # tip above the object's resting top face when releasing (m)
IK_ITERATIONS = 12

# (name, duration in control steps, waypoint index at the phase's end, suction on)
# waypoints: 0 home, then per pick k (k = 0, 1): 1+4k hover over the pick, 2+4k grasp,
# 3+4k hover over the place, 4+4k release
PHASES = (
    ("approach_1", 8, 1, False), ("descend_1", 4, 2, False), ("grasp_1", 4, 2, True),
    ("lift_1", 4, 1, True), ("carry_1", 8, 3, True), ("lower_1", 4, 4, True),
    ("release_1", 4, 4, False),
    ("approach_2", 8, 5, False), ("descend_2", 4, 6, False), ("grasp_2", 4, 6, True),
    ("lift_2", 4, 5, True), ("carry_2", 8, 7, True), ("lower_2", 4, 8, True),
    ("release_2", 4, 8, False),
    ("home", 8, 0, False),
)
_DUR = np.array([p[1] for p in PHASES], np.int32)
_END = np.cumsum(_DUR)
SCHEDULE_LENGTH = int(_END[-1])
_TO = np.array([p[2] for p in PHASES], np.int32)
_FROM = np.concatenate([[0], _TO[:-1]]).astype(np.int32)
_SUCTION = np.array([p[3] for p in PHASES], np.float32)
_CYCLE = np.array([0 if p[0].endswith("_1") else 1 if p[0].endswith("_2") else -1 for p in PHASES],
                  np.int32)  # which pick a phase serves (-1: home)
PROGRESS_STAGES = ("grasped", "one_placed", "success")


@dataclasses.dataclass(frozen=True)
class CliportConfig(core.EnvConfig):
  """Scene/control fields (see EnvConfig) plus the suite's.

  Attributes:
    split: CLIPort's mode "train", "val" or "test" (or "all", their union): which colours or
      objects of the task's set instructions and scenes draw from.
    episode_length: control steps per episode (video frames - 1); 80 for every task.
    z_tol: a resting object's centre is within this of its resting height (m).
  """
  with_box: bool = False
  num_bowls: int = 0
  split: str = "train"
  episode_length: int = 80
  z_tol: float = 0.01

  def validate(self):
    super().validate()
    if self.split not in SPLITS:
      raise ValueError(f"{type(self).__name__}.split={self.split!r}: expected one of {SPLITS}")
    colour_set = getattr(self, "colour_set", None)   # the tasks whose instructions name colours
    if colour_set is not None and colour_set not in colours.COLOUR_SETS:
      raise ValueError(f"{type(self).__name__}.colour_set={colour_set!r}: expected one of "
                       f"{colours.COLOUR_SETS}")
    if self.episode_length < SCHEDULE_LENGTH:
      raise ValueError(f"{type(self).__name__}.episode_length={self.episode_length}: expected >= "
                       f"{SCHEDULE_LENGTH} (the oracle's schedule)")


@struct.dataclass
class PickPlaceTask:
  """Task part of EnvState shared by the suite (tasks add fields in `extra`).

  Attributes:
    goal: int32[G] the goal vector.
    pick: int32[2] block index of each of the oracle's picks, -1 for none.
    pick_pos: float[2, 3] initial centre of each picked object.
    place_pos: float[2, 3] centre the oracle leaves each picked object at (resting).
    place_dyaw: float[2] yaw the oracle turns each object by while carrying it (rad).
    colour: int32[N] colour index (into colours.NAMES) of each block, -1 for its own colours.
    extra: task-specific arrays (a dict), e.g. bowl colours or the objects shown.
    progress: bool[len(PROGRESS_STAGES)] stages reached so far.
  """
  goal: jax.Array
  pick: jax.Array
  pick_pos: jax.Array
  place_pos: jax.Array
  place_dyaw: jax.Array
  colour: jax.Array
  extra: dict
  progress: jax.Array


class CliportEnv(core.Env):
  """Base of the CLIPort tasks (see the module docstring); subclasses fill in the task."""
  config_cls = CliportConfig
  GOAL_KINDS = ("all",)
  EVAL_SPLIT = "test"
  PROGRESS_STAGES = PROGRESS_STAGES
  goal_size = 0

  def __init__(self, config=None):
    super().__init__(config)
    self._goals = self.goal_table(self.config.split)
    if not len(self._goals):
      raise ValueError(f"{type(self).__name__}: split {self.config.split!r} has no goals")
    self._colour_rgb = jnp.asarray(colours.RGB)

  # ---- goals (host) ---------------------------------------------------------

  def goal_table(self, split=None):
    """int32[K, goal_size]: every goal of `split` (None: config.split), in a fixed order."""
    split = self.config.split if split is None else split
    if split not in SPLITS:
      raise ValueError(f"split={split!r}: expected one of {SPLITS}")
    if split == "all":
      rows = {tuple(r) for m in colours.MODES for r in self._goal_table(m).tolist()}
      return np.asarray(sorted(rows), np.int32).reshape(-1, self.goal_size)
    return np.asarray(self._goal_table(split), np.int32).reshape(-1, self.goal_size)

  def _goal_table(self, split):
    """Hook every task subclass defines: np.int32[K, goal_size] goals of mode `split`."""
    raise NotImplementedError(f"{type(self).__name__} must define _goal_table(split), a CliportEnv hook")

  def goal_kinds(self, goals):
    """int32[B]: index into GOAL_KINDS of each goal (one kind, "all")."""
    return np.zeros(len(np.asarray(goals)), np.int32)

  def demo_goals(self, seed, indices):
    """int32[B, G]: a goal of config.split for each demo index, fixed by (seed, index) alone."""
    idx = np.asarray(indices).reshape(-1)
    rows = [np.random.default_rng([int(seed), int(i)]).integers(len(self._goals)) for i in idx]
    return self._goals[np.asarray(rows, np.int64)].reshape(len(idx), self.goal_size)

  def check_goals(self, goals):
    """ValueError naming the first goal row that is not a goal of config.split."""
    g = np.asarray(goals)
    if g.ndim == 1:
      g = g[None]
    if g.ndim != 2 or g.shape[1] != self.goal_size or not np.issubdtype(g.dtype, np.integer):
      raise ValueError(f"{type(self).__name__} goals of shape {g.shape} and dtype {g.dtype}: expected "
                       f"int[B, {self.goal_size}]")
    known = {tuple(r) for r in self._goals.tolist()}
    for i, row in enumerate(g.tolist()):
      if tuple(row) not in known:
        raise ValueError(f"{type(self).__name__} goal row {i} = {row} is not a goal of split "
                         f"{self.config.split!r}; expected {self._goal_doc()}")

  def _goal_doc(self):
    return f"a row of goal_table({self.config.split!r})"

  def check_demo_length(self, length):
    """ValueError if demos of `length` control steps cannot hold the oracle's schedule."""
    if length < SCHEDULE_LENGTH:
      raise ValueError(f"episode_length={length} is shorter than the oracle schedule "
                       f"({SCHEDULE_LENGTH} control steps)")

  # ---- reset ------------------------------------------------------------------

  def sample_goal(self, rng):
    """A uniformly drawn goal of config.split (jittable)."""
    table = jnp.asarray(self._goals)
    return table[jax.random.randint(rng, (), 0, table.shape[0])]

  def reset(self, rng, goal=None):
    """A fresh episode; with `goal` int32[G] (a row of goal_table) that instruction."""
    if goal is not None and not isinstance(goal, jax.core.Tracer):
      self.check_goals(np.asarray(goal)[None])
    rng, k_layout, k_goal, k_task = jax.random.split(rng, 4)
    goal = self.sample_goal(k_goal) if goal is None else jnp.asarray(goal, jnp.int32)
    c = self.config
    state = core.EnvState(
        data=self._data0, rng=rng, step=jnp.int32(0), attached=jnp.int32(-1),
        attach_pos=jnp.zeros(3), attach_quat=jnp.array([1.0, 0, 0, 0]),
        suction=jnp.bool_(False), geom_rgba=jnp.asarray(self._rgba0),
        block_active=jnp.ones(c.num_blocks, bool))
    state = self.task_setup(k_task, state, self.sample_layout(k_layout), goal)
    return state.replace(data=mjx.kinematics(self.mjx_model, state.data))

  def task_setup(self, rng, state, layout, goal):
    """The goal's scene: returns the state with layout applied, colours and `PickPlaceTask`."""
    raise NotImplementedError(f"{type(self).__name__} must define task_setup, a CliportEnv hook")

  def make_task(self, goal, pick, pick_pos, place_pos, place_dyaw, colour, extra):
    """A PickPlaceTask with no progress yet."""
    f = lambda x: jnp.asarray(x, jnp.float32)
    return PickPlaceTask(goal=jnp.asarray(goal, jnp.int32), pick=jnp.asarray(pick, jnp.int32),
                         pick_pos=f(pick_pos), place_pos=f(place_pos), place_dyaw=f(place_dyaw),
                         colour=jnp.asarray(colour, jnp.int32), extra=extra,
                         progress=jnp.zeros(len(self.PROGRESS_STAGES), bool))

  def paint_blocks(self, rgba, colour):
    """geom_rgba with every part of block i in colours.RGB[colour[i]] (colour >= 0; alpha kept)."""
    for i, geoms in enumerate(self.scene.block_geoms):
      g = np.asarray(geoms, int)
      rgb = jnp.where(colour[i] >= 0, self._colour_rgb[jnp.maximum(colour[i], 0)], rgba[g, :3])
      rgba = rgba.at[g, :3].set(rgb)
    return rgba

  # ---- step, progress, success -------------------------------------------

  def task_step(self, prev, state, action):
    """Updates the progress flags (stages reached stay reached)."""
    del action
    return state.replace(task=state.task.replace(progress=self._progress_now(prev, state)))

  def _progress_now(self, prev, state):
    t = state.task
    holding = jnp.any((state.attached >= 0) & (t.pick == state.attached))
    done = self.pick_done(state) & (t.pick >= 0)
    now = jnp.stack([holding, jnp.any(done), self.success(state)])
    return prev.task.progress | now

  def progress(self, state):
    """bool[..., len(PROGRESS_STAGES)] stages reached so far (works on batched states)."""
    return state.task.progress

  def resting(self, state):
    """bool[N]: active blocks not held by the tool."""
    return state.block_active & (jnp.arange(self.config.num_blocks) != state.attached)

  def on_table(self, state):
    """bool[N]: resting blocks whose centre is within z_tol of its resting height."""
    z = self.block_pos(state)[:, 2]
    return self.resting(state) & (jnp.abs(z - jnp.asarray(self._half[:, 2])) <= self.config.z_tol)

  def pick_done(self, state):
    """bool[2]: each planned pick is where the goal wants it (True for a pick of -1)."""
    raise NotImplementedError(f"{type(self).__name__} must define pick_done, a CliportEnv hook")

  def success(self, state):
    """bool[]: the goal holds (default: both planned picks done)."""
    return jnp.all(self.pick_done(state))

  # ---- oracle -------------------------------------------------------------------

  def waypoints(self, state):
    """float[9, 4] tip targets (x, y, z, tool yaw): home, then per pick hover, grasp, place
    hover, release; a pick of -1 gets home for all four."""
    t = state.task
    home, _ = robot.fk(jnp.asarray(robot.HOME_Q, jnp.float32))
    home4 = jnp.concatenate([home, jnp.full(1, robot.TOOL_YAW, jnp.float32)])
    half_z = jnp.asarray(self._half[:, 2])
    rows = [home4]
    for k in range(2):
      hz = half_z[jnp.maximum(t.pick[k], 0)]
      yaw0 = jnp.float32(robot.TOOL_YAW)
      yaw1 = yaw0 + t.place_dyaw[k]
      at = lambda xy, z, yaw: jnp.stack([xy[0], xy[1], jnp.float32(z), yaw])
      cyc = [at(t.pick_pos[k], HOVER, yaw0),
             at(t.pick_pos[k], t.pick_pos[k, 2] + hz + GRASP_GAP, yaw0),
             at(t.place_pos[k], HOVER, yaw1),
             at(t.place_pos[k], t.place_pos[k, 2] + hz + RELEASE_GAP, yaw1)]
      rows += [jnp.where(t.pick[k] >= 0, w, home4) for w in cyc]
    return jnp.stack(rows)

  def tip_target(self, state):
    """(float[4] commanded tip position and yaw, float suction) at state.step."""
    wp = self.waypoints(state)
    step = jnp.asarray(state.step, jnp.int32)
    phase = jnp.minimum(jnp.sum(step >= jnp.asarray(_END)), len(PHASES) - 1)
    start = jnp.asarray(_END - _DUR)[phase]
    frac = jnp.clip((step + 1 - start) / jnp.asarray(_DUR)[phase], 0.0, 1.0)
    s = frac * frac * (3.0 - 2.0 * frac)
    target = (1.0 - s) * wp[jnp.asarray(_FROM)[phase]] + s * wp[jnp.asarray(_TO)[phase]]
    cycle = jnp.asarray(_CYCLE)[phase]
    used = jnp.where(cycle >= 0, state.task.pick[jnp.maximum(cycle, 0)] >= 0, True)
    suction = jnp.where((step >= SCHEDULE_LENGTH) | ~used, 0.0, jnp.asarray(_SUCTION)[phase])
    return target, suction

  @full_precision
  def oracle_action(self, state):
    """float[7] action (6 joint targets + suction) of the scripted oracle; vmap for batches."""
    target, suction = self.tip_target(state)
    rot = robot.top_down_rot(target[3])
    q = robot.ik(target[:3], rot, self.arm_qpos(state), iterations=IK_ITERATIONS)
    return jnp.concatenate([q, suction[None]])


def yaw_of(quat):
  """Yaw (rad) of a quaternion (w, x, y, z) of a rotation about z."""
  return 2.0 * jnp.arctan2(quat[..., 3], quat[..., 0])


def align_dyaw(obj_yaw, frame_yaw, period=np.pi / 2):
  """The smallest turn (in [-period/2, period/2)) that aligns obj_yaw with frame_yaw modulo period."""
  d = frame_yaw - obj_yaw
  return jnp.mod(d + period / 2, period) - period / 2


def rot2(yaw):
  """float[2, 2] rotation by yaw."""
  c, s = jnp.cos(yaw), jnp.sin(yaw)
  return jnp.stack([jnp.stack([c, -s]), jnp.stack([s, c])])


def to_frame(xy, origin, yaw):
  """World xy[..., 2] -> coordinates in the frame at origin[2] rotated by yaw."""
  d = xy - origin
  c, s = jnp.cos(yaw), jnp.sin(yaw)
  return jnp.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]], -1)


class LanguageGoals:
  """Host-side goals of a task whose own `language` module (the class attribute) defines them:
  `goal_table(colour_indices)`, `goal_kinds(goals)`, `check_goals(goals, colour_indices)` and
  `instruction_text(goal)`, over the colours of the task's `colour_set` (the seq tasks
  stack-block-pyramid and tower-of-hanoi). Listed before CliportEnv among the bases."""
  language = None

  def colour_list(self, split=None):
    """Colour indices (into colours.NAMES) instructions of `split` (None: config.split) name."""
    return colours.goal_indices(self.config.colour_set, self.config.split if split is None else split)

  def _goal_table(self, split):
    return self.language.goal_table(self.colour_list(split))

  def goal_kinds(self, goals):
    """int32[B] index into GOAL_KINDS of goals int32[B, goal_size]."""
    self.check_goals(goals)
    return self.language.goal_kinds(np.asarray(goals).reshape(-1, self.goal_size))

  def check_goals(self, goals):
    """ValueError naming the first goal row that is not a goal of config.split (and why)."""
    g = np.asarray(goals)
    self.language.check_goals(g[None] if g.ndim == 1 else g, self.colour_list())

  def instruction(self, goal):
    """Instruction text of one goal int[goal_size] (CLIPort's template)."""
    goal = np.asarray(goal)
    self.check_goals(goal)
    return self.language.instruction_text(goal)

  def demo_goals(self, seed, indices):
    """int32[B, G]: for each demo index a step (goal[0]) uniform over the steps, then a goal of
    that step uniform, fixed by (seed, index) alone. CLIPort's demos are whole sequences, so
    every step is equally frequent in them; goals uniform over the table would make steps
    with fewer colour combinations (the pyramid's bottom row: 3% of its table) rare."""
    idx = np.asarray(indices).reshape(-1)
    steps = np.unique(self._goals[:, 0])
    rows = []
    for i in idx:
      r = np.random.default_rng([int(seed), int(i)])
      of_step = np.flatnonzero(self._goals[:, 0] == steps[r.integers(len(steps))])
      rows.append(of_step[r.integers(len(of_step))])
    return self._goals[np.asarray(rows, np.int64)].reshape(len(idx), self.goal_size)


def variant(env_cls, name, doc, **defaults):
  """The registered task `name`: a subclass of `env_cls` whose config has other defaults.

  CLIPort's seen / unseen task pairs differ only in which colours or objects a
  mode draws from (e.g. `colour_set="seen"`). Returns the Env subclass `name`,
  defined in `env_cls`'s module, with `config_cls` the frozen subclass
  `{name}Config` of `env_cls.config_cls` with `defaults` as its field defaults.
  ValueError naming an unknown field.
  """
  base_cfg = env_cls.config_cls
  fields = {f.name: f for f in dataclasses.fields(base_cfg)}
  unknown = sorted(set(defaults) - set(fields))
  if unknown:
    raise ValueError(f"{name}: unknown config field(s) {unknown} of {base_cfg.__name__}; "
                     f"expected some of {sorted(fields)}")
  module = env_cls.__module__
  cfg = dataclasses.make_dataclass(
      f"{name}Config",
      [(k, fields[k].type, dataclasses.field(default=v)) for k, v in defaults.items()],
      bases=(base_cfg,), frozen=True, namespace={"__doc__": f"{doc}: {base_cfg.__name__} "
                                                 f"with {defaults}.", "__module__": module})
  return type(name, (env_cls,), {"__doc__": f"{doc}.", "config_cls": cfg, "__module__": module,
                                 "__qualname__": name})
