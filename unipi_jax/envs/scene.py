"""Table-top scene: UR5e-like arm, blocks, bowls and a placement box, as generated MJCF.

Every object count is fixed by `SceneConfig`, so all array shapes are static
under jit; objects an episode does not use are parked far off the table (and
made invisible through alpha 0 in `EnvState.geom_rgba`).

Geometry (world frame, metres): the table top is the plane z = 0; the arm base
stands at the origin; objects are placed in the workspace rectangle
`region_lo`..`region_hi` in front of it (+x).

Collision design (MJX cost grows with every candidate geom pair):
  * one infinite plane (contype 1) carries everything; the table itself is a
    visual box (contype 0) whose top face is that plane;
  * blocks are boxes (contype 2, conaffinity 1 [+2 block-block] [+4 box walls]);
  * the arm, the tool, bowls and the box floor never collide (contype 0): the
    suction tool moves a held block kinematically, and a block in a bowl or
    in the box rests on the table plane;
  * box walls collide with blocks only if `box_collision` (contype 4).
Bowls and the box are mocap bodies, so their poses live in `mjx.Data`
(`mocap_pos` / `mocap_quat`) and change per episode without any DOF.

Objects. By default every block is the same cube (`block_half`, `block_mass`).
`SceneConfig.objects` gives each block slot its own `ObjectShape` instead: a
free body made of several primitive `Part`s (a box, an L of two boxes, a disk
drawn as a visual cylinder over an invisible box collider, ...), with its own
mass and bounding-box half extents (`ObjectShape.extents`), which the suction
rule, the layout sampler and the resting height use. Only boxes, spheres and
capsules may collide (MJX's JAX collision has no cylinder-box pair), so a
cylinder or ellipsoid part is visual only, over a colliding proxy part that
may be invisible (`Part.visible=False` puts it in group 3, which neither
renderer draws). The default (`objects=()`) generates exactly the MJCF of the
uniform cubes.

Markers. `SceneConfig.markers` adds visual-only bodies (`Marker`: contype 0,
e.g. target outlines, a kit board, a pyramid base): fixed at a configured pose,
or mocap bodies that a task moves per episode (their mocap rows come after the
bowls' and the box's; parked off the table at qpos0).

Solver: Newton (resting blocks do not drift), timestep 0.02 s, 2 iterations,
4 line-search steps. With 4 blocks MJX allocates 16 contacts (64 constraint
rows) by default; block-block collision raises that to 40 (160 rows) and box
walls to 80 (320 rows), so both are off unless a task needs them (the
paint-and-place oracle never stacks or sweeps blocks). Measured on MJX: 1
Newton iteration at this timestep lets resting blocks jump off the table within
a few control steps (the C engine stays put), so 2 is the minimum; C-engine
runs were stable up to timestep 0.04 and unstable at 0.05.
"""
import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from unipi_jax.envs import robot


PART_KINDS = ("box", "sphere", "capsule", "cylinder", "ellipsoid")
COLLIDER_KINDS = ("box", "sphere", "capsule")  # what MJX's JAX impl collides with boxes and planes


@dataclasses.dataclass(frozen=True)
class Part:
  """One primitive geom of an object or a marker, in its body frame.

  Attributes:
    kind: geom type, one of PART_KINDS.
    size: MuJoCo geom size (box: half extents; sphere: (radius,); capsule, cylinder:
      (radius, half length along the part's z); ellipsoid: the three radii).
    pos: position in the body frame (m).
    euler: orientation in the body frame, MuJoCo's xyz Euler angles (radians).
    collide: the part collides like a block (table, and other blocks / box walls when those
      collisions are on); only COLLIDER_KINDS may.
    visible: drawn (group 0); False puts the part in group 3 (a hidden collision proxy).
    rgba: colour in the model (tasks usually set colours per episode in EnvState.geom_rgba).
  """
  kind: str
  size: tuple
  pos: tuple = (0.0, 0.0, 0.0)
  euler: tuple = (0.0, 0.0, 0.0)
  collide: bool = True
  visible: bool = True
  rgba: tuple = (1.0, 1.0, 1.0, 1.0)

  def validate(self, where):
    if self.kind not in PART_KINDS:
      raise ValueError(f"{where}: Part.kind={self.kind!r}: expected one of {PART_KINDS}")
    n = {"box": 3, "sphere": 1, "capsule": 2, "cylinder": 2, "ellipsoid": 3}[self.kind]
    if len(self.size) != n or any(not v > 0 for v in self.size):
      raise ValueError(f"{where}: Part.size={self.size!r} for a {self.kind}: expected {n} positive numbers")
    if self.collide and self.kind not in COLLIDER_KINDS:
      raise ValueError(f"{where}: a colliding {self.kind} part; MJX collides only {COLLIDER_KINDS} with "
                       f"boxes, so make it collide=False over a box/capsule/sphere proxy")

  def local_extents(self):
    """(hx, hy, hz) half extents of the part's own bounding box in its frame."""
    s = tuple(float(v) for v in self.size)
    if self.kind == "sphere":
      return (s[0],) * 3
    if self.kind == "capsule":
      return (s[0], s[0], s[0] + s[1])
    if self.kind == "cylinder":
      return (s[0], s[0], s[1])
    return s


def _euler_mat(euler):
  """Rotation matrix of MuJoCo's default xyz (intrinsic) Euler sequence."""
  out = np.eye(3)
  for axis, a in enumerate(euler):
    c, s = np.cos(a), np.sin(a)
    r = {0: [[1, 0, 0], [0, c, -s], [0, s, c]], 1: [[c, 0, s], [0, 1, 0], [-s, 0, c]],
         2: [[c, -s, 0], [s, c, 0], [0, 0, 1]]}[axis]
    out = out @ np.asarray(r)
  return out


def parts_bbox(parts):
  """(lo float[3], hi float[3]) of the axis-aligned bounding box of parts in their body frame."""
  los, his = [], []
  for p in parts:
    e = np.asarray(p.local_extents(), np.float64)
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * e
    pts = corners @ _euler_mat(p.euler).T + np.asarray(p.pos, np.float64)
    los.append(pts.min(0))
    his.append(pts.max(0))
  return np.min(los, 0), np.max(his, 0)


@dataclasses.dataclass(frozen=True)
class ObjectShape:
  """A free-body object made of primitive parts (body frame = its bounding box centre).

  Attributes:
    name: what the object is called (errors, language).
    parts: tuple of Part; at least one collides. Build them around the origin so that the
      bounding box is centred there (`centred` does it); the bottom of the box rests on the table.
    mass: kg (an explicit inertial of the bounding box, so parts need no masses).
  """
  name: str
  parts: tuple
  mass: float = 0.05

  @property
  def extents(self):
    """(hx, hy, hz) half extents of the bounding box (suction, placement, resting height)."""
    lo, hi = parts_bbox(self.parts)
    return tuple(float(v) for v in np.maximum(np.abs(lo), np.abs(hi)))

  def validate(self, where):
    if not self.parts:
      raise ValueError(f"{where}: object {self.name!r} has no parts")
    for k, p in enumerate(self.parts):
      p.validate(f"{where} object {self.name!r} part {k}")
    if not any(p.collide for p in self.parts):
      raise ValueError(f"{where}: object {self.name!r} has no colliding part (expected at least "
                       f"one box/sphere/capsule with collide=True)")
    if not self.mass > 0:
      raise ValueError(f"{where}: object {self.name!r} mass={self.mass!r}: expected > 0")
    lo, hi = parts_bbox(self.parts)
    if np.max(np.abs(lo + hi)) > 1e-6:
      raise ValueError(f"{where}: object {self.name!r} parts are not centred on the body origin "
                       f"(bounding box {lo.round(4)}..{hi.round(4)}); use scene.centred(parts)")


def centred(parts):
  """The parts shifted so that their bounding box is centred on the origin."""
  lo, hi = parts_bbox(parts)
  c = (lo + hi) / 2
  return tuple(dataclasses.replace(p, pos=tuple(float(v) for v in np.asarray(p.pos) - c)) for p in parts)


def cube(half, mass=0.05, name="block"):
  """ObjectShape of one box of half extents `half` (a float for a cube, or (hx, hy, hz))."""
  half = (half,) * 3 if np.isscalar(half) else tuple(half)
  return ObjectShape(name=name, parts=(Part("box", tuple(float(v) for v in half)),), mass=mass)


@dataclasses.dataclass(frozen=True)
class Marker:
  """A visual-only body (contype 0): a target outline, a kit board, a base.

  Attributes:
    parts: tuple of Part (collide must be False).
    mocap: a mocap body whose pose a task sets per episode (data.mocap_pos / mocap_quat);
      otherwise fixed in the world at pos / euler.
    pos: fixed position (ignored for mocap markers, parked off the table at qpos0).
    euler: fixed orientation (xyz Euler, radians).
  """
  parts: tuple
  mocap: bool = True
  pos: tuple = (0.0, 0.0, 0.0)
  euler: tuple = (0.0, 0.0, 0.0)

  def validate(self, where):
    if not self.parts:
      raise ValueError(f"{where}: a marker without parts")
    for k, p in enumerate(self.parts):
      p.validate(f"{where} part {k}")
      if p.collide:
        raise ValueError(f"{where} part {k}: markers are visual only; expected collide=False")


@dataclasses.dataclass(frozen=True)
class SceneConfig:
  """Static scene description.

  Attributes:
    num_blocks: blocks in the model (free bodies); an episode may park some.
    num_bowls: bowls in the model (mocap discs).
    with_box: whether the model has the placement box (mocap tray).
    block_half: half edge of the cubic blocks (m).
    block_mass: block mass (kg).
    bowl_radius: bowl disc radius (m).
    bowl_half_height: half height of the bowl disc (m).
    box_inner_half: (hx, hy) half extents of the box's inside (m).
    box_wall_half: (half thickness, half height) of the box walls (m).
    timestep: physics timestep (s).
    iterations: Newton solver iterations per substep.
    ls_iterations: line-search iterations per solver iteration.
    block_block_collision: blocks collide with each other.
    box_collision: box walls collide with blocks.
    region_lo: (x, y) lower corner of the workspace where objects are placed.
    region_hi: (x, y) upper corner of the workspace.
    camera_pos: "front" camera position.
    camera_target: point the "front" camera looks at.
    camera_fovy: vertical field of view (degrees).
    objects: () for num_blocks uniform cubes, else one ObjectShape per block slot.
    markers: tuple of Marker (visual-only bodies).
  """
  num_blocks: int = 4
  num_bowls: int = 3
  with_box: bool = True
  block_half: float = 0.02
  block_mass: float = 0.05
  bowl_radius: float = 0.045
  bowl_half_height: float = 0.003
  box_inner_half: tuple = (0.08, 0.08)
  box_wall_half: tuple = (0.006, 0.012)
  timestep: float = 0.02
  iterations: int = 2
  ls_iterations: int = 4
  block_block_collision: bool = False
  box_collision: bool = False
  region_lo: tuple = (0.30, -0.30)
  region_hi: tuple = (0.70, 0.30)
  camera_pos: tuple = (1.18, 0.0, 2.42)
  camera_target: tuple = (0.53, 0.0, 0.0)
  camera_fovy: float = 10.75
  objects: tuple = ()
  markers: tuple = ()

  def validate(self):
    """Raises ValueError naming the first bad value."""
    for name in ("num_blocks", "num_bowls", "iterations", "ls_iterations"):
      v = getattr(self, name)
      if not isinstance(v, (int, np.integer)) or v < 0 or (name.endswith("iterations") and v < 1):
        raise ValueError(f"SceneConfig.{name}={v!r}: expected a non-negative int (>= 1 for iterations)")
    for name in ("block_half", "block_mass", "bowl_radius", "bowl_half_height", "timestep"):
      v = getattr(self, name)
      if not isinstance(v, (int, float)) or v <= 0:
        raise ValueError(f"SceneConfig.{name}={v!r}: expected a positive number")
    if any(lo >= hi for lo, hi in zip(self.region_lo, self.region_hi)):
      raise ValueError(f"SceneConfig.region_lo={self.region_lo} must be below region_hi={self.region_hi}")
    if self.objects and len(self.objects) != self.num_blocks:
      raise ValueError(f"SceneConfig.objects has {len(self.objects)} shapes: expected () or one per "
                       f"block (num_blocks={self.num_blocks})")
    for i, o in enumerate(self.objects):
      if not isinstance(o, ObjectShape):
        raise ValueError(f"SceneConfig.objects[{i}]={o!r}: expected a scene.ObjectShape")
      o.validate(f"SceneConfig.objects[{i}]")
    for i, mk in enumerate(self.markers):
      if not isinstance(mk, Marker):
        raise ValueError(f"SceneConfig.markers[{i}]={mk!r}: expected a scene.Marker")
      mk.validate(f"SceneConfig.markers[{i}]")

  def object_extents(self):
    """((hx, hy, hz), ...) bounding-box half extents of each block slot."""
    if not self.objects:
      return ((self.block_half,) * 3,) * self.num_blocks
    return tuple(o.extents for o in self.objects)


@dataclasses.dataclass(frozen=True)
class SceneInfo:
  """Static index arrays into the compiled model (all plain ints / tuples).

  Attributes:
    config: the SceneConfig the model was built from.
    ngeom: number of geoms (rows of geom_rgba / geom_xpos).
    arm_qpos_adr: qpos addresses of the 6 arm joints.
    arm_qvel_adr: qvel addresses of the 6 arm joints.
    arm_geoms: geom ids of the arm and tool (visual only).
    tip_site: site id of the suction tip.
    block_body: body id of each block.
    block_geom: geom id of each block.
    block_qpos_adr: first qpos address (x, y, z, qw, qx, qy, qz) of each block's free joint.
    block_qvel_adr: first qvel address (6 values) of each block's free joint.
    bowl_body: body id of each bowl.
    bowl_mocap: mocap index of each bowl (rows of data.mocap_pos).
    bowl_geom: geom id of each bowl.
    box_body: body id of the box, -1 without box.
    box_mocap: mocap index of the box, -1 without box.
    box_geoms: geom ids of the box (floor first, then 4 walls); () without box.
    plane_geom: geom id of the collision plane (invisible, group 3).
    table_geom: geom id of the visual table.
    park_block_pos: (x, y, z) rest position of each parked block.
    park_bowl_pos: (x, y, z) parked position of each bowl.
    park_box_pos: (x, y, z) parked position of the box.
    camera: camera id of "front".
    block_geoms: geom ids of every part of each block (the first is block_geom).
    block_extents: (hx, hy, hz) bounding-box half extents of each block.
    marker_body: body id of each marker.
    marker_mocap: mocap index of each marker, -1 for a fixed one.
    marker_geoms: geom ids of each marker's parts.
    park_marker_pos: (x, y, z) parked position of each marker (its fixed pos when not mocap).
  """
  config: SceneConfig
  ngeom: int
  arm_qpos_adr: tuple
  arm_qvel_adr: tuple
  arm_geoms: tuple
  tip_site: int
  block_body: tuple
  block_geom: tuple
  block_qpos_adr: tuple
  block_qvel_adr: tuple
  bowl_body: tuple
  bowl_mocap: tuple
  bowl_geom: tuple
  box_body: int
  box_mocap: int
  box_geoms: tuple
  plane_geom: int
  table_geom: int
  park_block_pos: tuple
  park_bowl_pos: tuple
  park_box_pos: tuple
  camera: int
  block_geoms: tuple = ()
  block_extents: tuple = ()
  marker_body: tuple = ()
  marker_mocap: tuple = ()
  marker_geoms: tuple = ()
  park_marker_pos: tuple = ()


def _v(x):
  return " ".join(f"{float(e):.6g}" for e in x)


def park_positions(cfg):
  """Off-table rest positions: blocks along y = +3, bowls and box along y = -3."""
  if cfg.objects:
    ext = cfg.object_extents()
    gap = max(0.1, 2 * max(np.hypot(e[0], e[1]) for e in ext) + 0.02)
    blocks = tuple((0.4 + gap * i, 3.0, e[2]) for i, e in enumerate(ext))
  else:
    blocks = tuple((0.4 + 0.1 * i, 3.0, cfg.block_half) for i in range(cfg.num_blocks))
  bowls = tuple((0.4 + 0.15 * i, -3.0, cfg.bowl_half_height) for i in range(cfg.num_bowls))
  box = (0.4, -3.5, 0.0)
  return blocks, bowls, box


def _camera_xml(cfg):
  pos = np.asarray(cfg.camera_pos, float)
  fwd = np.asarray(cfg.camera_target, float) - pos
  fwd /= np.linalg.norm(fwd)
  right = np.cross(fwd, [0.0, 0.0, 1.0])
  right /= np.linalg.norm(right)
  up = np.cross(right, fwd)
  return (f'<camera name="front" mode="fixed" pos="{_v(pos)}" xyaxes="{_v(right)} {_v(up)}" '
          f'fovy="{cfg.camera_fovy:.6g}"/>')


def marker_park_positions(cfg):
  """Mocap markers parked along y = -4 (fixed markers at their own pos)."""
  return tuple((0.4 + 0.2 * i, -4.0, 0.0) if mk.mocap else tuple(mk.pos)
               for i, mk in enumerate(cfg.markers))


def _part_xml(name, p, contype=0, conaffinity=0, extra=""):
  group = "" if p.visible else ' group="3"'
  return (f'<geom name="{name}" type="{p.kind}" size="{_v(p.size)}" pos="{_v(p.pos)}" '
          f'euler="{_v(p.euler)}" rgba="{_v(p.rgba)}"{group} contype="{contype}" '
          f'conaffinity="{conaffinity}"{extra}/>')


def _object_xml(cfg, i, pos):
  """A block slot with its own ObjectShape: explicit bounding-box inertia, one geom per part."""
  ca = 1 + (2 if cfg.block_block_collision else 0) + (4 if cfg.box_collision else 0)
  o = cfg.objects[i]
  hx, hy, hz = o.extents
  inertia = (o.mass / 3.0 * (hy * hy + hz * hz), o.mass / 3.0 * (hx * hx + hz * hz),
             o.mass / 3.0 * (hx * hx + hy * hy))
  xml = [f'<body name="block{i}" pos="{_v(pos)}"><freejoint name="block{i}_joint"/>',
         f'<inertial pos="0 0 0" mass="{o.mass:.6g}" diaginertia="{_v(inertia)}"/>']
  for k, p in enumerate(o.parts):
    name = f"block{i}" if k == 0 else f"block{i}_part{k}"
    if p.collide:
      xml.append(_part_xml(name, p, 2, ca, ' condim="3" friction="0.8 0.005 0.0001"'))
    else:
      xml.append(_part_xml(name, p))
  xml.append("</body>")
  return "".join(xml)


def _marker_xml(cfg, i, pos):
  mk = cfg.markers[i]
  head = (f'<body name="marker{i}" mocap="true" pos="{_v(pos)}">' if mk.mocap else
          f'<body name="marker{i}" pos="{_v(pos)}" euler="{_v(mk.euler)}">')
  return head + "".join(_part_xml(f"marker{i}_part{k}", p) for k, p in enumerate(mk.parts)) + "</body>"


def _block_xml(cfg, i, pos):
  if cfg.objects:
    return _object_xml(cfg, i, pos)
  ca = 1 + (2 if cfg.block_block_collision else 0) + (4 if cfg.box_collision else 0)
  h = cfg.block_half
  return (f'<body name="block{i}" pos="{_v(pos)}"><freejoint name="block{i}_joint"/>'
          f'<geom name="block{i}" type="box" size="{h} {h} {h}" mass="{cfg.block_mass}" '
          f'rgba="1 1 1 1" contype="2" conaffinity="{ca}" condim="3" friction="0.8 0.005 0.0001"/>'
          f'</body>')


def _bowl_xml(cfg, i, pos):
  return (f'<body name="bowl{i}" mocap="true" pos="{_v(pos)}">'
          f'<geom name="bowl{i}" type="cylinder" size="{cfg.bowl_radius} {cfg.bowl_half_height}" '
          f'rgba="0.5 0.5 0.5 1" contype="0" conaffinity="0"/></body>')


def _box_xml(cfg, pos):
  hx, hy = cfg.box_inner_half
  t, wh = cfg.box_wall_half
  ct = 4 if cfg.box_collision else 0
  rgba = "0.72 0.55 0.32 1"
  walls = [((hx + t, 0, wh), (t, hy + 2 * t, wh)), ((-hx - t, 0, wh), (t, hy + 2 * t, wh)),
           ((0, hy + t, wh), (hx, t, wh)), ((0, -hy - t, wh), (hx, t, wh))]
  xml = [f'<body name="box" mocap="true" pos="{_v(pos)}">',
         f'<geom name="box_floor" type="box" pos="0 0 0.001" size="{hx} {hy} 0.001" rgba="{rgba}" '
         f'contype="0" conaffinity="0"/>']
  for k, (p, s) in enumerate(walls):
    xml.append(f'<geom name="box_wall{k}" type="box" pos="{_v(p)}" size="{_v(s)}" rgba="{rgba}" '
               f'contype="{ct}" conaffinity="0"/>')
  xml.append("</body>")
  return "".join(xml)


def scene_xml(cfg):
  """The scene as an MJCF string."""
  park_blocks, park_bowls, park_box = park_positions(cfg)
  body = [
      '<light name="sun" pos="0.4 0 2.5" dir="0 0 -1" directional="true" diffuse="0.8 0.8 0.8"/>',
      '<geom name="plane" type="plane" size="0 0 1" rgba="0.5 0.5 0.5 0" group="3" '
      'contype="1" conaffinity="0" condim="3"/>',
      '<geom name="table" type="box" pos="0.35 0 -0.03" size="0.5 0.45 0.03" material="table" rgba="0.3 0.3 0.32 1" '
      'contype="0" conaffinity="0"/>',
      _camera_xml(cfg),
      robot.arm_xml(),
  ]
  body += [_block_xml(cfg, i, p) for i, p in enumerate(park_blocks)]
  body += [_bowl_xml(cfg, i, p) for i, p in enumerate(park_bowls)]
  if cfg.with_box:
    body.append(_box_xml(cfg, park_box))
  body += [_marker_xml(cfg, i, p) for i, p in enumerate(marker_park_positions(cfg))]
  return "\n".join([
      '<mujoco model="unipi_table">',
      '<compiler angle="radian" autolimits="true"/>',
      f'<option timestep="{cfg.timestep:.6g}" iterations="{cfg.iterations}" '
      f'ls_iterations="{cfg.ls_iterations}" solver="Newton" cone="pyramidal"/>',
      '<visual><global offwidth="640" offheight="480"/></visual>',
      '<asset><material name="table" rgba="0.3 0.3 0.32 1" specular="0.1"/></asset>',
      "<worldbody>", *body, "</worldbody>", "</mujoco>"])


def build_scene(cfg=SceneConfig()):
  """Compiles the scene: returns (mujoco.MjModel, SceneInfo)."""
  cfg.validate()
  model = mujoco.MjModel.from_xml_string(scene_xml(cfg))
  return model, scene_info(model, cfg)


def _id(model, obj, name):
  i = mujoco.mj_name2id(model, obj, name)
  if i < 0:
    raise ValueError(f"model has no {obj.name} named {name!r}")
  return i


def scene_info(model, cfg):
  """Index arrays of `model` (built by `scene_xml(cfg)`)."""
  g, b, j = mujoco.mjtObj.mjOBJ_GEOM, mujoco.mjtObj.mjOBJ_BODY, mujoco.mjtObj.mjOBJ_JOINT
  arm_j = [_id(model, j, n) for n in robot.JOINT_NAMES]
  arm_bodies = {_id(model, b, n) for n in ["base", "tool"] + [f"link{i + 1}" for i in range(6)]}
  block_j = [_id(model, j, f"block{i}_joint") for i in range(cfg.num_blocks)]
  bowl_body = tuple(_id(model, b, f"bowl{i}") for i in range(cfg.num_bowls))
  box_body = _id(model, b, "box") if cfg.with_box else -1
  park_blocks, park_bowls, park_box = park_positions(cfg)
  parts = [len(o.parts) for o in cfg.objects] if cfg.objects else [1] * cfg.num_blocks
  block_geoms = tuple(tuple(_id(model, g, f"block{i}" if k == 0 else f"block{i}_part{k}")
                            for k in range(n)) for i, n in enumerate(parts))
  marker_body = tuple(_id(model, b, f"marker{i}") for i in range(len(cfg.markers)))
  marker_geoms = tuple(tuple(_id(model, g, f"marker{i}_part{k}") for k in range(len(mk.parts)))
                       for i, mk in enumerate(cfg.markers))
  return SceneInfo(
      config=cfg, ngeom=int(model.ngeom),
      arm_qpos_adr=tuple(int(model.jnt_qposadr[k]) for k in arm_j),
      arm_qvel_adr=tuple(int(model.jnt_dofadr[k]) for k in arm_j),
      arm_geoms=tuple(k for k in range(model.ngeom) if int(model.geom_bodyid[k]) in arm_bodies),
      tip_site=_id(model, mujoco.mjtObj.mjOBJ_SITE, robot.TIP_SITE),
      block_body=tuple(_id(model, b, f"block{i}") for i in range(cfg.num_blocks)),
      block_geom=tuple(_id(model, g, f"block{i}") for i in range(cfg.num_blocks)),
      block_qpos_adr=tuple(int(model.jnt_qposadr[k]) for k in block_j),
      block_qvel_adr=tuple(int(model.jnt_dofadr[k]) for k in block_j),
      bowl_body=bowl_body,
      bowl_mocap=tuple(int(model.body_mocapid[k]) for k in bowl_body),
      bowl_geom=tuple(_id(model, g, f"bowl{i}") for i in range(cfg.num_bowls)),
      box_body=box_body,
      box_mocap=int(model.body_mocapid[box_body]) if cfg.with_box else -1,
      box_geoms=(tuple(_id(model, g, n) for n in ["box_floor"] + [f"box_wall{k}" for k in range(4)])
                 if cfg.with_box else ()),
      plane_geom=_id(model, g, "plane"), table_geom=_id(model, g, "table"),
      park_block_pos=park_blocks, park_bowl_pos=park_bowls, park_box_pos=park_box,
      camera=_id(model, mujoco.mjtObj.mjOBJ_CAMERA, "front"),
      block_geoms=block_geoms, block_extents=tuple(tuple(float(v) for v in e) for e in cfg.object_extents()),
      marker_body=marker_body, marker_mocap=tuple(int(model.body_mocapid[k]) for k in marker_body),
      marker_geoms=marker_geoms, park_marker_pos=marker_park_positions(cfg))


def sample_positions(rng, radii, lo, hi, attempts, margin):
  """Non-overlapping disc centres in a rectangle, rejection-free and jittable.

  Objects are placed one after another (lax.scan); each tries `attempts`
  uniform candidates inside [lo + r, hi - r] and keeps the first whose gap to
  every placed disc is >= margin, or, if none is free, the candidate with the
  largest gap (so the result always exists; overlaps only when the region is
  too full). Put large objects first.

  Args:
    rng: PRNG key.
    radii: float[K] footprint radius of each object.
    lo, hi: (x, y) corners of the region.
    attempts: candidates per object (static int).
    margin: minimum free gap between discs.

  Returns:
    float[K, 2] centres.
  """
  k = radii.shape[0]
  lo, hi = jnp.asarray(lo, jnp.float32), jnp.asarray(hi, jnp.float32)

  def place(placed, inp):
    i, key, r = inp
    u = jax.random.uniform(key, (attempts, 2))
    cand = lo + r + u * jnp.maximum(hi - lo - 2 * r, 0.0)
    gap = jnp.linalg.norm(cand[:, None] - placed[None, :, :2], axis=-1) - r - placed[None, :, 2]
    gap = jnp.min(jnp.where(jnp.arange(k)[None] < i, gap, jnp.inf), axis=1)
    ok = gap >= margin
    best = jnp.where(jnp.any(ok), jnp.argmax(ok), jnp.argmax(gap))
    placed = placed.at[i].set(jnp.concatenate([cand[best], r[None]]))
    return placed, None

  keys = jax.random.split(rng, k)
  placed, _ = jax.lax.scan(place, jnp.zeros((k, 3)), (jnp.arange(k), keys, radii))
  return placed[:, :2]
