"""assembling-kits-seq-{seen,unseen}-colors (CLIPort, after Ravens' assembling-kits).

Scene: a kit board (28 x 20 cm, CLIPort's) at a random pose with five shape
holes (dark outlines of kit shapes, `shapes`) at CLIPort's five kit positions,
each hole at its own random yaw, and five objects of the same five shapes in
distinct colours of the task's colour list. CLIPort puts the five objects into
their holes in five language steps,

  "put the <colour> <shape> in the <shape> hole";

an episode here is one of them: 0 to 4 of the other objects (drawn per episode)
already lie in their holes, the rest at random poses on the table. A goal is
int32[2] ``[colour, shape]`` (a colour index into `cliport.colours.NAMES`, a shape
index into `shapes.NAMES`); the other shapes and colours are drawn per episode.
The shapes come from CLIPort's sets: its train shapes (0..13) in mode "train",
its test shapes (14..19) in "val" and "test".

Slots. Object slot j (and hole marker j) can show the shapes j, j+5, j+10 and
j+15 (one at a time, by alpha; `kit_slot`), so a scene never shows one shape
twice, and slot j's hole lies at a random kit position. Each object collides
as one invisible 3 x 3 cm proxy box; objects never collide with each other
(the oracle never pushes one into another).

Success (`success`; CLIPort's "pose" metric): the object rests (not held) with
its centre within `pos_eps` (1 cm) of its hole's centre and its yaw within
`rot_eps` (15 degrees) of the hole's modulo the shape's symmetry (none for the
circle and the ring), and the objects already in their holes stay there.

The oracle (`CliportEnv`'s schedule, one pick) takes the object of the named
colour and shape, turns it by the smallest angle that lines it up with the
hole of that shape (modulo its symmetry) and sets it there.

Where we differ from CLIPort: one step per episode, earlier steps done at reset;
shapes are built from primitives (outlines for the triangle, diamond and
pentagon, an octagon for the ring); a scene never repeats a shape (CLIPort
draws five shapes with replacement and then says "the left letter R shape
hole"), as a slot shows one of four fixed shapes; the kit is a 2 mm marker
and objects lie on the table inside their holes (CLIPort's holes are recessed).
"""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from unipi_jax.envs import robot
from unipi_jax.envs.scene import Marker, ObjectShape, Part, sample_positions
from unipi_jax.envs.tasks.cliport import base, colours
from unipi_jax.envs.tasks.cliport.objects import VariantSlot
from unipi_jax.envs.tasks.assembling_kits import shapes as S

NUM_SLOTS = 5
GOAL_SIZE = 2
TEMPLATE = "put the {color} {obj} in the {loc}{obj} hole"
KIT_HOLES = ((-0.09, 0.045), (0.0, 0.045), (0.09, 0.045), (-0.045, -0.045), (0.045, -0.045))  # CLIPort's
BOARD_HALF = (0.14, 0.10, 0.001)
BOARD_RGBA = (0.82, 0.74, 0.6, 1.0)
HOLE_RGBA = (0.2, 0.2, 0.2, 1.0)    # CLIPort's hole colour
HOLE_HALF = 0.0005
PROXY_HALF = (0.015, 0.015, S.HZ)
SLOT_SHAPES = tuple(tuple(range(j, len(S.NAMES), NUM_SLOTS)) for j in range(NUM_SLOTS))
_SYM = np.asarray(S.SYMMETRY, np.float32)
# steps over which the tool turns the held object: lift, carry and lower of the base's first pick
TURN_STEPS = (int(base._END[2]), int(base._END[5]))


def kit_slot(j):
  """VariantSlot of object slot j: the invisible proxy box, then the parts of SLOT_SHAPES[j]."""
  parts = [Part("box", PROXY_HALF, collide=True, visible=False, rgba=(0.5, 0.5, 0.5, 0.0))]
  ranges = []
  for s in SLOT_SHAPES[j]:
    ranges.append((len(parts), len(parts) + len(S.parts(s))))
    parts += list(S.parts(s))
  shape = ObjectShape(name=f"kit slot {j}", parts=tuple(parts), mass=0.05)
  return VariantSlot(shape=shape, names=tuple(S.NAMES[s] for s in SLOT_SHAPES[j]), ranges=tuple(ranges))


def hole_marker(j):
  """Marker of hole j: flat dark copies of the shapes of SLOT_SHAPES[j] on the board's top."""
  z = 2 * BOARD_HALF[2] + HOLE_HALF
  parts = tuple(Part(p.kind, p.size, pos=p.pos, euler=p.euler, collide=False, rgba=HOLE_RGBA)
                for s in SLOT_SHAPES[j] for p in S.parts(s, hz=HOLE_HALF, z=z, step=0.0001))
  return Marker(parts=parts, mocap=True)


def board_marker():
  return Marker(parts=(Part("box", BOARD_HALF, pos=(0.0, 0.0, BOARD_HALF[2]), collide=False,
                            rgba=BOARD_RGBA),), mocap=True)


@dataclasses.dataclass(frozen=True)
class AssemblingKitsConfig(base.CliportConfig):
  """CLIPort-suite fields (see CliportConfig) plus the task's.

  Attributes:
    colour_set: "seen" or "unseen" (CLIPort's colour lists; fixed by the task's name).
    pos_eps: xy tolerance of an object in its hole (m).
    rot_eps: yaw tolerance (rad), modulo the shape's symmetry.
  """
  num_blocks: int = NUM_SLOTS
  objects: tuple = tuple(kit_slot(j).shape for j in range(NUM_SLOTS))
  markers: tuple = (board_marker(),) + tuple(hole_marker(j) for j in range(NUM_SLOTS))
  colour_set: str = "seen"
  pos_eps: float = 0.01
  rot_eps: float = float(np.deg2rad(15))

  def validate(self):
    super().validate()
    name = type(self).__name__
    if self.num_blocks != NUM_SLOTS or len(self.objects) != NUM_SLOTS or len(self.markers) != 1 + NUM_SLOTS:
      raise ValueError(f"{name}: the kit needs its {NUM_SLOTS} slots as objects and the board and "
                       f"{NUM_SLOTS} holes as markers (got num_blocks={self.num_blocks}, "
                       f"{len(self.objects)} objects, {len(self.markers)} markers)")


def shape_set(split):
  """Shape indices a mode draws from (CLIPort's train / test sets); "all" is both."""
  return {"train": S.TRAIN, "val": S.TEST, "test": S.TEST}.get(split, S.TRAIN + S.TEST)


class AssemblingKitsEnv(base.CliportEnv):
  """One step of assembling a five-piece kit."""
  config_cls = AssemblingKitsConfig
  goal_size = GOAL_SIZE

  def __init__(self, config=None):
    super().__init__(config)
    s = self.scene
    self._board_mocap = int(s.marker_mocap[0])
    self._hole_mocap = np.asarray(s.marker_mocap[1:], int)
    slots = [kit_slot(j) for j in range(NUM_SLOTS)]
    self._obj_geoms = [np.asarray(g, int) for g in s.block_geoms]
    self._obj_alpha = [jnp.asarray(v.part_alpha()) for v in slots]           # [4, parts]
    self._hole_geoms = [np.asarray(g, int) for g in s.marker_geoms[1:]]
    self._hole_alpha = [a[:, 1:] for a in self._obj_alpha]                    # no proxy in a hole
    allowed = set(shape_set(self.config.split))
    self._allowed = jnp.asarray([[sh in allowed for sh in SLOT_SHAPES[j]] for j in range(NUM_SLOTS)])

  # ---- goals (host) -------------------------------------------------------

  def colour_list(self, split=None):
    """Colour indices (into colours.NAMES) instructions of `split` (None: config.split) name."""
    return colours.goal_indices(self.config.colour_set, self.config.split if split is None else split)

  def _goal_table(self, split):
    return np.asarray([(c, sh) for c in self.colour_list(split) for sh in shape_set(split)],
                      np.int32).reshape(-1, GOAL_SIZE)

  def _goal_doc(self):
    names = [colours.NAMES[c] for c in self.colour_list()]
    return (f"[colour, shape] with a colour of {names} and a shape of "
            f"{list(shape_set(self.config.split))} (shapes.NAMES)")

  def instruction(self, goal):
    """Instruction text of one goal int[2] (CLIPort's template; no location word, see above)."""
    goal = np.asarray(goal)
    self.check_goals(goal)
    c, sh = (int(v) for v in goal)
    return TEMPLATE.format(color=colours.NAMES[c], obj=S.NAMES[sh], loc="")

  # ---- reset --------------------------------------------------------------

  def task_setup(self, rng, state, layout, goal):
    """Kit, holes, the five objects (some already in their holes) and the plan of the goal's."""
    c = self.config
    k_xy, k_yaw, k_var, k_col, k_perm, k_done, k_n = jax.random.split(rng, 7)
    pick = goal[1] % NUM_SLOTS
    logits = jnp.where(self._allowed, 0.0, -jnp.inf)
    variant = jax.random.categorical(k_var, logits, axis=-1).astype(jnp.int32)
    variant = variant.at[pick].set(goal[1] // NUM_SLOTS)
    shape = jnp.asarray(SLOT_SHAPES, jnp.int32)[jnp.arange(NUM_SLOTS), variant]
    ext = self.block_extents()
    radii = [float(np.hypot(BOARD_HALF[0], BOARD_HALF[1]))] + [float(np.hypot(e[0], e[1])) for e in ext]
    xy = sample_positions(k_xy, jnp.asarray(radii, jnp.float32), c.region_lo, c.region_hi,
                          c.placement_attempts, c.placement_margin)
    yaw = jax.random.uniform(k_yaw, (1 + 2 * NUM_SLOTS,), minval=-np.pi, maxval=np.pi)
    kit_pos, kit_yaw = jnp.concatenate([xy[0], jnp.zeros(1)]), yaw[0]
    slot_of_hole = jax.random.permutation(k_perm, NUM_SLOTS)
    hole_xy = kit_pos[:2] + jnp.asarray(KIT_HOLES, jnp.float32)[slot_of_hole] @ base.rot2(kit_yaw).T
    hole_yaw = yaw[1:1 + NUM_SLOTS]
    hole_pos = jnp.concatenate([hole_xy, jnp.full((NUM_SLOTS, 1), S.HZ)], axis=1)
    n_done = jax.random.randint(k_n, (), 0, NUM_SLOTS)
    rank = jnp.argsort(jnp.argsort(jax.random.uniform(k_done, (NUM_SLOTS,)) + 2.0 * (jnp.arange(NUM_SLOTS) == pick)))
    done = rank < n_done
    table = jnp.concatenate([xy[1:], jnp.full((NUM_SLOTS, 1), S.HZ)], axis=1)
    layout = dict(layout, block_pos=jnp.where(done[:, None], hole_pos, table),
                  block_yaw=jnp.where(done, hole_yaw, yaw[1 + NUM_SLOTS:]))
    state = self.apply_layout(state, layout)
    d = state.data
    mpos = d.mocap_pos.at[self._board_mocap].set(kit_pos).at[self._hole_mocap].set(
        hole_pos.at[:, 2].set(0.0))
    mquat = d.mocap_quat.at[self._board_mocap].set(robot.yaw_quat(kit_yaw)).at[self._hole_mocap].set(
        jax.vmap(robot.yaw_quat)(hole_yaw))
    state = state.replace(data=d.replace(mocap_pos=mpos, mocap_quat=mquat))
    colour = self._colours(k_col, pick, goal[0])
    sym = jnp.asarray(_SYM)[goal[1]]
    turn = base.align_dyaw(layout["block_yaw"][pick], hole_yaw[pick], jnp.where(sym > 0, sym, 1.0))
    dyaw = jnp.where(sym > 0, turn, 0.0)
    pick_pos = layout["block_pos"][pick]
    task = self.make_task(goal, jnp.stack([pick, jnp.int32(-1)]), jnp.stack([pick_pos, pick_pos]),
                          jnp.stack([hole_pos[pick]] * 2), jnp.stack([dyaw, 0.0]), colour,
                          {"shape": shape, "hole_pos": hole_pos, "hole_yaw": hole_yaw, "done": done,
                           "kit_pos": kit_pos, "kit_yaw": kit_yaw})
    rgba = self.paint_blocks(state.geom_rgba, colour)
    return state.replace(task=task, geom_rgba=self._show(rgba, variant))

  def _colours(self, rng, pick, colour):
    """int32[5]: `colour` on the picked slot, the others distinct colours of the colour list."""
    pool = jnp.asarray(self.colour_list(), jnp.int32)
    others = pool[jnp.argsort(jax.random.uniform(rng, pool.shape) + 2.0 * (pool == colour))]
    idx = jnp.arange(NUM_SLOTS) - (jnp.arange(NUM_SLOTS) > pick)
    return jnp.where(jnp.arange(NUM_SLOTS) == pick, colour, others[idx]).astype(jnp.int32)

  def _show(self, rgba, variant):
    """geom_rgba with only the chosen shape of every object slot and hole visible."""
    for j in range(NUM_SLOTS):
      rgba = rgba.at[self._obj_geoms[j], 3].set(self._obj_alpha[j][variant[j]])
      rgba = rgba.at[self._hole_geoms[j], 3].set(self._hole_alpha[j][variant[j]])
    return rgba

  # ---- success ------------------------------------------------------------

  def in_hole(self, state):
    """bool[5]: each object rests in its hole (pos_eps, rot_eps modulo its symmetry)."""
    c, x = self.config, state.task.extra
    q = state.data.qpos[self._bq]
    rot = jax.vmap(robot.quat_to_mat)(q[:, 3:])
    yaw = jnp.arctan2(rot[:, 1, 0], rot[:, 0, 0])
    sym = jnp.asarray(_SYM)[x["shape"]]
    err = jnp.abs(base.align_dyaw(yaw, x["hole_yaw"], jnp.where(sym > 0, sym, 1.0)))
    near = jnp.linalg.norm(q[:, :2] - x["hole_pos"][:, :2], axis=1) < c.pos_eps
    flat = jnp.abs(q[:, 2] - S.HZ) < c.z_tol
    return self.resting(state) & near & flat & ((sym <= 0) | (err < c.rot_eps))

  def tip_target(self, state):
    """The base's target, the tool's turn spread evenly over lift, carry and lower (`TURN_STEPS`).

    A shape without symmetry may need half a turn; the base turns the tool during the 8-step
    carry, faster than the wrist's 0.24 rad per step, so the object was released short of its
    yaw. Linear over the 16 steps from the end of the grasp to the release, pi needs 0.2 rad
    per step.
    """
    target, suction = super().tip_target(state)
    lo, hi = TURN_STEPS
    frac = jnp.clip((state.step + 1 - lo) / (hi - lo), 0.0, 1.0)
    yaw = jnp.float32(robot.TOOL_YAW) + frac * state.task.place_dyaw[0]
    turning = (state.step >= lo) & (state.step < hi)
    return target.at[3].set(jnp.where(turning, yaw, target[3])), suction

  def pick_done(self, state):
    """bool[2]: the goal's object and those placed before it lie in their holes; True."""
    t = state.task
    want = t.extra["done"] | (jnp.arange(NUM_SLOTS) == t.pick[0])
    return jnp.stack([jnp.all(self.in_hole(state) | ~want), jnp.bool_(True)])


AssemblingKitsSeqSeenColors = base.variant(
    AssemblingKitsEnv, "AssemblingKitsSeqSeenColors",
    "assembling-kits-seq-seen-colors: CLIPort's train colours in every mode", colour_set="seen")
AssemblingKitsSeqUnseenColors = base.variant(
    AssemblingKitsEnv, "AssemblingKitsSeqUnseenColors",
    "assembling-kits-seq-unseen-colors: the eval colours in modes 'val' and 'test'",
    colour_set="unseen")
