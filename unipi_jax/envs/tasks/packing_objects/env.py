"""CLIPort's packing-{seen,unseen}-google-objects-{seq,group}, with primitive-built objects.

seq   "pack the {obj} in the brown box": one language step of CLIPort's
      sequence; the named object must lie inside the brown box.
group "pack all the {obj} objects in the brown box": both objects of the named
      kind must lie inside the box.

Objects are the 24 named primitive-built shapes of `cliport.objects` (Google
Scanned Objects are not available here), split seen / unseen as CLIPort splits
its objects: the seen tasks draw from all 24 names in every mode, the unseen
tasks from 16 names in mode "train" and the 8 others in "val" / "test". The
model has five object slots (`objects.variant_slot`): each can show any name of
the split, one at a time (alpha per part), over one invisible box collider,
so which objects appear changes per episode at the physics cost of five blocks.

Scenes (CLIPort: a brown container of random size 20-35 cm; as many objects as
a k-d tree of >= 8 cm cells suggests, about 4-6, distinct names for seq; for
group two of the named kind, two of a distractor kind, the rest random; seq
packs a random number of them one step each). Here: a brown box of fixed inner
size 18 x 18 cm cut into 2 x 2 cells, at a random pose, and five objects:
  seq:   slot 0 shows the named object, on the table; 0-2 other objects
         already lie in random cells of the box (earlier steps of the sequence,
         done), the rest stand on the table; all five names distinct;
  group: slots 0-1 show the named kind, slots 2-3 a distractor kind, slot 4 a
         third name; all on the table, the box empty.

Where this differs from CLIPort (also in BUILD.md, "The CLIPort suite: where we
differ"): primitive shapes instead of scanned meshes (all 4 cm tall, flat on
the table, no initial tilt); a fixed box size and five objects; a seq episode is
one step of the sequence starting from a sampled partial packing; group has
exactly two named objects (CLIPort's random fill may add a third); success asks
the object's footprint inside the box interior grown by `wall_tol` and resting
on the table (CLIPort: the object's points inside the container zone).

Oracle rule (from the first frame and the text): a named object goes to the
free cell nearest to it (group: the named object nearest to a free cell goes
first, the other to the free cell nearest to it), turned to the box's axes.
"""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from unipi_jax.envs.tasks.cliport import base, objects, packing
from unipi_jax.envs.tasks.packing_objects import language

N_SLOTS = 5
CELLS = (2, 2)


@dataclasses.dataclass(frozen=True)
class PackingObjectsConfig(base.CliportConfig):
  """CliportConfig plus the task's fields.

  Attributes:
    object_set: "seen" or "unseen" (from the task name; see cliport.objects).
    wall_tol: how far an object's footprint may reach past the box's inner edge (m).
    packed_jitter: half range of the position offset of already-packed objects in their cell (m).
  """
  num_blocks: int = N_SLOTS
  with_box: bool = True
  box_inner_half: tuple = (0.09, 0.09)
  object_set: str = "seen"
  wall_tol: float = 0.005
  packed_jitter: float = 0.004

  def validate(self):
    super().validate()
    if self.object_set not in objects.OBJECT_SETS:
      raise ValueError(f"PackingObjectsConfig.object_set={self.object_set!r}: expected one of "
                       f"{objects.OBJECT_SETS}")
    if self.num_blocks != N_SLOTS or not self.with_box:
      raise ValueError(f"packing objects needs num_blocks={N_SLOTS} and a box")
    big = max(max(objects.footprint_half(n)) for n in objects.NAMES)
    if big > min(self.box_inner_half) / 2:
      raise ValueError(f"box_inner_half={self.box_inner_half}: a 2 x 2 cell must hold an object of "
                       f"half extent {big}")


def split_names(object_set, split):
  """Object names of a split ("all": every mode's)."""
  if split == "all":
    return tuple(n for n in objects.NAMES if any(n in objects.object_names(object_set, m)
                                                 for m in objects.MODES))
  return objects.object_names(object_set, split)


class PackingObjectsEnv(packing.InBox, base.CliportEnv):
  """Shared scene of the packing-objects tasks (see the module docstring)."""
  config_cls = PackingObjectsConfig
  goal_size = language.GOAL_SIZE
  KIND = "seq"

  def __init__(self, config=None):
    config = self.config_cls() if config is None else config
    config.validate()
    self.names = split_names(config.object_set, config.split)
    if len(self.names) < N_SLOTS:
      raise ValueError(f"split {config.split!r} of {config.object_set!r} objects has {len(self.names)} "
                       f"names; expected >= {N_SLOTS}")
    self.slot = objects.variant_slot(self.names)
    if not config.objects:
      config = dataclasses.replace(config, objects=(self.slot.shape,) * N_SLOTS)
    super().__init__(config)
    self._name_index = jnp.asarray([objects.NAMES.index(n) for n in self.names], jnp.int32)
    self._variant_alpha = jnp.asarray(self.slot.part_alpha())
    self._variant_half = jnp.asarray([objects.footprint_half(n) for n in self.names], jnp.float32)
    self._cells = packing.cell_centres(config.box_inner_half, *CELLS)

  def _goal_table(self, split):
    return language.goal_table(self.config.object_set, split)

  def _goal_doc(self):
    return f"[object], an index into objects.NAMES of one of {list(self.names)}"

  def instruction(self, goal):
    """CLIPort's text of a goal int[1]."""
    return language.instruction(self.KIND, goal)

  def show(self, rgba, variant):
    """geom_rgba with slot i showing object variant[i] (an index into self.names)."""
    for i, geoms in enumerate(self.scene.block_geoms):
      rgba = rgba.at[np.asarray(geoms, int), 3].set(self._variant_alpha[variant[i]])
    return rgba

  def _variant_of(self, goal):
    return jnp.argmax(self._name_index == goal[0]).astype(jnp.int32)

  def _others(self, rng, exclude):
    """A random permutation of the variant indices with `exclude` moved to the end."""
    perm = jax.random.permutation(rng, len(self.names))
    return perm[jnp.argsort(perm == exclude)]

  def _finish(self, state, layout, goal, variant, pick_slots, pick_ok, free):
    """Applies layout and variants; plans the picks of pick_slots (bool pick_ok) into free cells."""
    state = self.apply_layout(state, layout)
    rgba = packing.paint_box(self, self.show(state.geom_rgba, variant))
    box_pos, box_yaw = layout["box_pos"], layout["box_yaw"]
    cells = packing.to_world(jnp.asarray(self._cells), box_pos, box_yaw)
    xy = layout["block_pos"][pick_slots, :2]
    order, cell = packing.assign_cells(xy, pick_ok, free, cells)
    pick = jnp.where(pick_ok[order], pick_slots[order], -1).astype(jnp.int32)
    place = jnp.concatenate([cells[cell], jnp.full((2, 1), float(self._half[0, 2]))], axis=1)
    dyaw = base.align_dyaw(layout["block_yaw"][jnp.maximum(pick, 0)], box_yaw)
    task = self.make_task(goal, pick, layout["block_pos"][jnp.maximum(pick, 0)], place, dyaw,
                          jnp.full(N_SLOTS, -1), {"variant": variant, "shown": self._name_index[variant]})
    return state.replace(task=task, geom_rgba=rgba)

  # ---- success --------------------------------------------------------------

  def footprint_half(self, state):
    """float[N, 2]: the half extents of the objects the scene shows."""
    return self._variant_half[state.task.extra["variant"]]

  def success(self, state):
    """bool[]: every active object of the named kind lies inside the box."""
    named = state.block_active & (state.task.extra["shown"] == state.task.goal[0])
    return jnp.all(jnp.where(named, self.in_box(state), True)) & jnp.any(named)


class PackingObjectsSeqEnv(PackingObjectsEnv):
  """pack the {obj} in the brown box (one step of the sequence; see the module docstring)."""
  KIND = "seq"

  def task_setup(self, rng, state, layout, goal):
    c = self.config
    k_names, k_n, k_cells, k_yaw, k_jit = jax.random.split(rng, 5)
    vg = self._variant_of(goal)
    variant = jnp.concatenate([vg[None], self._others(k_names, vg)[:N_SLOTS - 1]]).astype(jnp.int32)
    n_packed = jax.random.randint(k_n, (), 0, 3)
    cells = jax.random.permutation(k_cells, len(self._cells))[:2]
    box_pos, box_yaw = layout["box_pos"], layout["box_yaw"]
    jitter = jax.random.uniform(k_jit, (2, 2), minval=-c.packed_jitter, maxval=c.packed_jitter)
    xy = packing.to_world(jnp.asarray(self._cells)[cells] + jitter, box_pos, box_yaw)
    quarter = jax.random.randint(k_yaw, (2,), 0, 4) * (np.pi / 2)
    packed = jnp.arange(2) < n_packed                      # slots 1, 2 already in the box
    pos = layout["block_pos"].at[1:3, :2].set(jnp.where(packed[:, None], xy, layout["block_pos"][1:3, :2]))
    yaw = layout["block_yaw"].at[1:3].set(jnp.where(packed, box_yaw + quarter, layout["block_yaw"][1:3]))
    layout = dict(layout, block_pos=pos, block_yaw=yaw)
    free = ~jnp.zeros(len(self._cells), bool).at[cells].set(packed)
    return self._finish(state, layout, goal, variant, jnp.asarray([0, 1]), jnp.asarray([True, False]), free)


class PackingObjectsGroupEnv(PackingObjectsEnv):
  """pack all the {obj} objects in the brown box (see the module docstring)."""
  KIND = "group"

  def task_setup(self, rng, state, layout, goal):
    vg = self._variant_of(goal)
    others = self._others(rng, vg)
    variant = jnp.stack([vg, vg, others[0], others[0], others[1]]).astype(jnp.int32)
    free = jnp.ones(len(self._cells), bool)
    return self._finish(state, layout, goal, variant, jnp.asarray([0, 1]), jnp.asarray([True, True]), free)


PackingSeenObjectsSeq = base.variant(
    PackingObjectsSeqEnv, "PackingSeenObjectsSeq",
    "packing-seen-google-objects-seq", object_set="seen")
PackingUnseenObjectsSeq = base.variant(
    PackingObjectsSeqEnv, "PackingUnseenObjectsSeq",
    "packing-unseen-google-objects-seq", object_set="unseen")
PackingSeenObjectsGroup = base.variant(
    PackingObjectsGroupEnv, "PackingSeenObjectsGroup",
    "packing-seen-google-objects-group", object_set="seen")
PackingUnseenObjectsGroup = base.variant(
    PackingObjectsGroupEnv, "PackingUnseenObjectsGroup",
    "packing-unseen-google-objects-group", object_set="unseen")
