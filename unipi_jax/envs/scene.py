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


def _v(x):
  return " ".join(f"{float(e):.6g}" for e in x)


def park_positions(cfg):
  """Off-table rest positions: blocks along y = +3, bowls and box along y = -3."""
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


def _block_xml(cfg, i, pos):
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
      camera=_id(model, mujoco.mjtObj.mjOBJ_CAMERA, "front"))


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
