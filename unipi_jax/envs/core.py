"""Functional MJX environment core: `EnvConfig`, `EnvState`, `Env` (reset / step / render).

One control step (`Env.step`) = `substeps` MJX physics steps in `lax.scan`
(control period `substeps * timestep`, 0.08 s with the defaults). Per substep:
  1. the arm joints are set kinematically along a straight joint-space path to
     the commanded target (`robot.joint_path`, at most `max_joint_speed` rad/s per
     joint; the rest of an infeasible move is dropped at the end of the step);
  2. while suction is on and nothing is held, the nearest active block (paper
     A.4: contact attaches the nearest block) is attached if its surface is
     within `suction_reach` of the tool tip; it snaps centred under the tip
     (top face at the tip, yaw relative to the tool kept), so a plan-level tip
     error of a centimetre or two still grasps and the block is carried centred;
     "surface" and "top face" are those of each block's own bounding box
     (`scene.SceneInfo.block_extents`: the cube for uniform blocks, the
     ObjectShape's extents for heterogeneous objects);
  3. a held block's qpos is overwritten from the tool pose (zero qvel), so it
     follows the tool exactly (its centre is kept >= its half height above the
     table, so a tool pushing down does not bury it);
  4. `mjx.step`.
After the scan the arm and held block are written once more and
`mjx.kinematics` refreshes geom poses, so `state.data.geom_xpos` matches qpos.
Suction off (action[6] <= 0.5) releases the block at the start of the step; it
then falls and settles under physics.
"""
import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct
from mujoco import mjx

from unipi_jax.envs import render as render_lib
from unipi_jax.envs import robot
from unipi_jax.envs import scene as scene_lib
from unipi_jax.envs.precision import MATMUL_PRECISIONS, full_precision
from unipi_jax.envs.projection import check_block_floor
from unipi_jax.envs.robot import mat_to_quat, quat_mul, quat_to_mat, yaw_quat
from unipi_jax.envs.scene import sample_positions


@dataclasses.dataclass(frozen=True)
class EnvConfig(scene_lib.SceneConfig):
  """Scene fields (see SceneConfig) plus control and rendering.

  Attributes:
    substeps: physics steps per control step.
    max_joint_speed: joint speed limit of the controller (rad/s).
    suction_reach: max distance from the tool tip to the nearest block's surface for
      attaching it (m); 2.5 cm tolerates a plan-level tip error of 1-2 cm in any direction.
    placement_margin: minimum free gap between sampled object footprints (m).
    placement_attempts: candidate positions tried per object when sampling a layout.
    height: rendered image height (pixels).
    width: rendered image width (pixels).
    supersample: rays per pixel along each axis of the renderer (anti-aliasing; see
      `render.RenderConfig.supersample`); 1 is one ray through each pixel centre.
    min_block_px: size floor checked by `validate` (host-side, before any compile): a resting
      block anywhere in the workspace must project at least this many pixels across, and its
      square in area, at 48 rows; the floor scales with height / 48 at other heights (see
      `projection.check_block_floor`). 0 skips the check.
    matmul_precision: precision of the float32 matmuls in reset/step and the oracle
      ("float32", or "default" for JAX's platform default, TF32 on recent GPUs,
      "tensorfloat32", "bfloat16"); see `unipi_jax.envs.precision`.
  """
  substeps: int = 4
  max_joint_speed: float = 3.0
  suction_reach: float = 0.025
  placement_margin: float = 0.01
  placement_attempts: int = 32
  height: int = 48
  width: int = 64
  supersample: int = 1
  min_block_px: float = 4.0
  matmul_precision: str = "float32"

  def validate(self):
    super().validate()
    if self.matmul_precision not in MATMUL_PRECISIONS:
      raise ValueError(f"{type(self).__name__}.matmul_precision={self.matmul_precision!r}: "
                       f"expected one of {MATMUL_PRECISIONS}")
    for name in ("substeps", "placement_attempts", "height", "width", "supersample"):
      v = getattr(self, name)
      if not isinstance(v, (int, np.integer)) or v < 1:
        raise ValueError(f"{type(self).__name__}.{name}={v!r}: expected an int >= 1")
    for name in ("max_joint_speed", "suction_reach"):
      v = getattr(self, name)
      if not isinstance(v, (int, float)) or v <= 0:
        raise ValueError(f"{type(self).__name__}.{name}={v!r}: expected a positive number")
    if not isinstance(self.min_block_px, (int, float)) or self.min_block_px < 0:
      raise ValueError(f"{type(self).__name__}.min_block_px={self.min_block_px!r}: expected a number >= 0")
    check_block_floor(self, self.height, self.width, self.min_block_px)

  @property
  def control_dt(self):
    """Control period (s)."""
    return self.substeps * self.timestep


@struct.dataclass
class EnvState:
  """Everything that changes during an episode (a pytree; batch with vmap).

  Attributes:
    data: mjx.Data (qpos: arm joints then 7 per block; mocap_pos/quat: bowls, box).
    rng: PRNG key of this episode.
    step: int32 control steps taken.
    attached: int32 index of the held block (into scene.block_*), -1 when none.
    attach_pos: float[3] held block position in the tool-tip frame.
    attach_quat: float[4] held block orientation in the tool-tip frame (w, x, y, z).
    suction: bool, suction command of the last step.
    geom_rgba: float32[ngeom, 4] colours of this scene (alpha 0 = invisible).
    block_active: bool[num_blocks], False for parked blocks.
    task: pytree owned by the task (goal, colours, ...); () for the base scene.
  """
  data: mjx.Data
  rng: jax.Array
  step: jax.Array
  attached: jax.Array
  attach_pos: jax.Array
  attach_quat: jax.Array
  suction: jax.Array
  geom_rgba: jax.Array
  block_active: jax.Array
  task: Any = ()


class Env:
  """Table-top scene with the arm; tasks subclass and override the `task_*` hooks.

  Attributes:
    config: the EnvConfig.
    mj_model: mujoco.MjModel (rebuild any state with `to_mujoco`).
    mjx_model: mjx.Model on the default device.
    scene: SceneInfo (static index arrays).
    render_cfg: RenderConfig of the "front" camera at the config's resolution.
    renderer: the ray caster's static arrays (`render.make_renderer`), built here so that
      no trace ever builds it.
  """
  config_cls = EnvConfig

  def __init_subclass__(cls, **kwargs):
    super().__init_subclass__(**kwargs)
    for name in ("reset", "step"):  # task overrides get the same float32 matmuls
      if name in cls.__dict__:
        setattr(cls, name, full_precision(cls.__dict__[name]))

  def __init__(self, config=None):
    config = self.config_cls() if config is None else config
    config.validate()
    self.config = config
    self.mj_model, self.scene = scene_lib.build_scene(config)
    self.mjx_model = mjx.put_model(self.mj_model)
    self._data0 = mjx.make_data(self.mjx_model)
    self._rgba0 = np.asarray(self.mj_model.geom_rgba, np.float32)
    self.render_cfg = render_lib.RenderConfig(height=config.height, width=config.width,
                                              camera="front", supersample=config.supersample)
    self.renderer = render_lib.make_renderer(self.mj_model, self.render_cfg)
    s = self.scene
    self._arm = np.asarray(s.arm_qpos_adr)
    self._arm_v = np.asarray(s.arm_qvel_adr)
    self._bq = np.asarray(s.block_qpos_adr)[:, None] + np.arange(7)[None]
    self._bv = np.asarray(s.block_qvel_adr)[:, None] + np.arange(6)[None]
    self._half = np.asarray(s.block_extents, np.float32).reshape(-1, 3)  # [N, 3] bounding boxes
    self._part_geom = np.asarray([g for gs in s.block_geoms for g in gs], int)
    self._part_owner = np.asarray([i for i, gs in enumerate(s.block_geoms) for _ in gs], int)

  # ---- reset --------------------------------------------------------------

  @full_precision
  def reset(self, rng):
    """A fresh episode from rng (pure, vmappable)."""
    rng, k_layout, k_task = jax.random.split(rng, 3)
    layout = self.sample_layout(k_layout)
    state = EnvState(
        data=self._data0, rng=rng, step=jnp.int32(0), attached=jnp.int32(-1),
        attach_pos=jnp.zeros(3), attach_quat=jnp.array([1.0, 0, 0, 0]),
        suction=jnp.bool_(False), geom_rgba=jnp.asarray(self._rgba0),
        block_active=jnp.ones(self.config.num_blocks, bool))
    state = self.apply_layout(state, layout)
    state = self.task_reset(k_task, state)
    return state.replace(data=mjx.kinematics(self.mjx_model, state.data))

  def sample_layout(self, rng):
    """Random non-overlapping poses for every object: a dict of arrays.

    Keys: block_pos [N, 3], block_yaw [N], bowl_pos [M, 3], box_pos [3], box_yaw [].
    """
    c = self.config
    n, m = c.num_blocks, c.num_bowls
    box_r = float(np.hypot(c.box_inner_half[0], c.box_inner_half[1])) + 2 * c.box_wall_half[0]
    radii = ([box_r] if c.with_box else []) + [c.bowl_radius] * m + self.block_radii()
    k_pos, k_yaw = jax.random.split(rng)
    xy = sample_positions(k_pos, jnp.asarray(radii, jnp.float32), c.region_lo, c.region_hi,
                          c.placement_attempts, c.placement_margin)
    yaw = jax.random.uniform(k_yaw, (len(radii),), minval=-np.pi, maxval=np.pi)
    o = 1 if c.with_box else 0
    z = lambda k, h: jnp.concatenate([xy[k], jnp.full((k.stop - k.start, 1), h)], axis=1)
    blocks = slice(o + m, o + m + n)
    return {"block_pos": jnp.concatenate([xy[blocks], jnp.asarray(self._half[:, 2:])], axis=1),
            "block_yaw": yaw[o + m:],
            "bowl_pos": z(slice(o, o + m), c.bowl_half_height),
            "box_pos": jnp.concatenate([xy[0], jnp.zeros(1)]) if c.with_box else jnp.zeros(3),
            "box_yaw": yaw[0]}

  def block_radii(self):
    """Footprint radius of each block for the layout sampler: its bounding box's half diagonal."""
    return [float(np.sqrt(2) * hx) if hx == hy else float(np.hypot(hx, hy))
            for hx, hy, _ in self.scene.block_extents]

  def apply_layout(self, state, layout):
    """Writes a layout into the state; inactive blocks (state.block_active) are parked."""
    s, d = self.scene, state.data
    park = jnp.asarray(s.park_block_pos, jnp.float32).reshape(-1, 3)
    pos = jnp.where(state.block_active[:, None], layout["block_pos"], park)
    quat = jax.vmap(yaw_quat)(jnp.where(state.block_active, layout["block_yaw"], 0.0))
    qpos = d.qpos.at[self._arm].set(jnp.asarray(robot.HOME_Q, jnp.float32))
    qpos = qpos.at[self._bq].set(jnp.concatenate([pos, quat], axis=1))
    mpos, mquat = d.mocap_pos, d.mocap_quat
    if s.bowl_mocap:
      mpos = mpos.at[np.asarray(s.bowl_mocap)].set(layout["bowl_pos"])
    if s.box_mocap >= 0:
      mpos = mpos.at[s.box_mocap].set(layout["box_pos"])
      mquat = mquat.at[s.box_mocap].set(yaw_quat(layout["box_yaw"]))
    alpha = state.geom_rgba[self._part_geom, 3]
    rgba = state.geom_rgba.at[self._part_geom, 3].set(
        jnp.where(state.block_active[self._part_owner], jnp.maximum(alpha, 1.0), 0.0))
    d = d.replace(qpos=qpos, qvel=jnp.zeros_like(d.qvel), mocap_pos=mpos, mocap_quat=mquat)
    return state.replace(data=d, geom_rgba=rgba)

  # ---- step ---------------------------------------------------------------

  @full_precision
  def step(self, state, action):
    """One control step (pure, vmappable). action: float[7] = 6 joint targets + suction."""
    action = jnp.asarray(action, jnp.float32)
    suction = action[6] > 0.5
    c = self.config
    attached = jnp.where(suction, state.attached, -1)
    q_now = state.data.qpos[self._arm]
    path = robot.joint_path(q_now, action[:6], c.max_joint_speed * c.control_dt, c.substeps)
    vel = (path[-1] - q_now) / c.control_dt

    def substep(carry, q):
      data, att, apos, aquat = carry
      data = data.replace(qvel=data.qvel.at[self._arm_v].set(vel))
      data, att, apos, aquat = self._hold(data, q, suction, att, apos, aquat, state.block_active)
      return (mjx.step(self.mjx_model, data), att, apos, aquat), None

    carry = (state.data, attached, state.attach_pos, state.attach_quat)
    (data, attached, apos, aquat), _ = jax.lax.scan(substep, carry, path)
    data, attached, apos, aquat = self._hold(data, path[-1], suction, attached, apos, aquat,
                                             state.block_active)
    data = mjx.kinematics(self.mjx_model, data)
    new = state.replace(data=data, step=state.step + 1, attached=attached, attach_pos=apos,
                        attach_quat=aquat, suction=suction)
    return self.task_step(state, new, action)

  def _hold(self, data, q, suction, att, apos, aquat, active):
    """Sets the arm to q, attaches the nearest reachable block if needed, moves the held block."""
    tip, rot = robot.fk(q)
    qpos = data.qpos.at[self._arm].set(q)
    blocks = qpos[self._bq]
    cand, dist = self._nearest_block(blocks, tip, active)
    grab = suction & (att < 0) & (dist <= self.config.suction_reach)
    half_z = jnp.asarray(self._half[:, 2])
    # snap: the block's centre one half height below the tip (world -z), its yaw kept
    rel_pos = rot.T @ jnp.stack([jnp.float32(0.0), jnp.float32(0.0), -half_z[cand]])
    rel_quat = quat_mul(mat_to_quat(rot.T), blocks[cand, 3:])
    att = jnp.where(grab, cand, att)
    apos = jnp.where(grab, rel_pos, apos)
    aquat = jnp.where(grab, rel_quat, aquat)
    held_pos = tip + rot @ apos
    held_pos = held_pos.at[2].max(half_z[jnp.maximum(att, 0)])  # the table stops a pushed-down block
    held = jnp.concatenate([held_pos, quat_mul(mat_to_quat(rot), aquat)])
    idx = jnp.maximum(att, 0)
    on = att >= 0
    bq, bv = jnp.asarray(self._bq)[idx], jnp.asarray(self._bv)[idx]
    qpos = qpos.at[bq].set(jnp.where(on, held, qpos[bq]))
    qvel = data.qvel.at[bv].set(jnp.where(on, 0.0, data.qvel[bv]))
    return data.replace(qpos=qpos, qvel=qvel), att, apos, aquat

  def _nearest_block(self, blocks, tip, active):
    """(index, distance from tip to the block's bounding-box surface) of the closest active block."""
    h = jnp.asarray(self._half)
    rots = jax.vmap(quat_to_mat)(blocks[:, 3:])
    local = jnp.einsum("nji,nj->ni", rots, tip[None] - blocks[:, :3])
    dist = jnp.where(active, jnp.linalg.norm(local - jnp.clip(local, -h, h), axis=1), jnp.inf)
    i = jnp.argmin(dist)
    return i, dist[i]

  # ---- task hooks -------------------------------------------------------

  def task_reset(self, rng, state):
    """Task hook at reset, before forward kinematics: may set block_active, task, rgba."""
    del rng
    return state

  def task_step(self, prev, state, action):
    """Task hook after each control step (e.g. painting into geom_rgba)."""
    del prev, action
    return state

  def oracle_action(self, state):
    """float[7] action of the task's scripted demonstrator for one unbatched state.

    Tasks with demonstrations override this (and `check_demo_length`); the bare
    scene ("blocks") has no oracle, and asking it for one is a ValueError.
    """
    raise ValueError(self._no_oracle())

  def check_demo_length(self, length):
    """ValueError if demos of `length` control steps cannot hold the oracle's schedule (always,
    for an env without an oracle: demo generation calls this before anything is compiled)."""
    raise ValueError(self._no_oracle())

  def _no_oracle(self):
    return (f"{type(self).__name__} has no scripted oracle, so it has no demonstrations; expected "
            "a task environment that defines oracle_action (e.g. 'paint_place')")

  # ---- observation --------------------------------------------------------

  def render_output(self, state):
    """The renderer's full output (rgb, depth, seg) for one state (vmappable)."""
    d = state.data
    return render_lib.render(self.renderer, d.geom_xpos, d.geom_xmat, state.geom_rgba)

  def render(self, state):
    """uint8[H, W, 3] image from the "front" camera (vmappable)."""
    return self.render_output(state).rgb

  def qpos(self, state):
    """Full MuJoCo qpos (arm joints, then x y z qw qx qy qz per block)."""
    return state.data.qpos

  def arm_qpos(self, state):
    """float[..., 6] arm joint angles (works on batched states)."""
    return state.data.qpos[..., self._arm]

  def tool_pose(self, state):
    """(pos float[3], rot float[3, 3]) of the suction tip (unbatched state; vmap for batches)."""
    return robot.fk(self.arm_qpos(state))

  def block_extents(self):
    """float32[N, 3] bounding-box half extents of the blocks (static numpy)."""
    return self._half

  def block_pos(self, state):
    """float[..., N, 3] block centres (works on batched states)."""
    return state.data.qpos[..., self._bq[:, :3]]

  def to_mujoco(self, state):
    """A host mujoco.MjData of one (unbatched) state, after mj_forward; colours applied
    to a copy of mj_model. Returns (model, data)."""
    m = mujoco.MjModel.from_xml_string(scene_lib.scene_xml(self.config))
    m.geom_rgba[:] = np.asarray(state.geom_rgba)
    d = mujoco.MjData(m)
    d.qpos[:] = np.asarray(state.data.qpos)
    d.qvel[:] = np.asarray(state.data.qvel)
    d.mocap_pos[:] = np.asarray(state.data.mocap_pos)
    d.mocap_quat[:] = np.asarray(state.data.mocap_quat)
    mujoco.mj_forward(m, d)
    return m, d
