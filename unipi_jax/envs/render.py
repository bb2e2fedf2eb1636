"""Pure-JAX ray caster for MuJoCo scenes built from primitives.

One primary ray per pixel from a MuJoCo camera, intersected analytically with
every visible plane, sphere, capsule, ellipsoid, cylinder and box; the nearest
hit gives depth (z-depth, like `mujoco.Renderer`'s depth mode) and the geom id;
only that geom is shaded. Camera conventions follow MuJoCo: the camera looks
along -z of its frame with +y up, `fovy` is the vertical field of view, rays go
through pixel centres, and image row 0 is the top row.

Lighting (documented approximation of MuJoCo's fixed-function OpenGL):
  colour = rgb * (sum of ambients + headlight diffuse * max(n.v, 0)
                  + sum over model lights of diffuse * spot * max(n.l, 0) * lit)
where v points to the camera, l to the light (directional lights: -dir), `spot`
is MuJoCo's cone factor (cos^exponent inside `cutoff`, 0 outside) for spot
lights, and `lit` is 0 where the shadow ray towards the first shadow-casting
light hits another visible non-plane geom (when `RenderConfig.shadows`). No
specular, attenuation, textures, reflections, fog or transparency: a geom with
alpha > 0 is opaque, alpha == 0 hides it. Lights are taken at their pose in
the model's reference configuration (qpos0).

Speed design: the nearest hit and its geom id travel together as one int32
key (depth bits with the id in the low mantissa bits), so finding them is a
single running integer min over geoms, either a lax.fori_loop over the geoms of
each type (`method="loop"`, `unroll` tests fused per iteration; the default on
CPU, and on GPU for scenes of many geoms) or the same min unrolled at trace time
(`"unrolled"`, the default on GPU up to `AUTO_UNROLLED_MAX_GEOMS` traced geoms);
no [pixels, geoms] tensor is ever built. Range tests are written
without divisions, so each geom test has one division and one sqrt, each used
once, and the compiler can fuse it. Only the hit geom is shaded. Geoms welded
to the world body (table, floor) are intersected once in `make_renderer` when
the camera is the model's fixed camera. `"naive"` and `"cull"` exist to
measure the alternatives (see render_bench.py).
"""
import dataclasses
from typing import NamedTuple

import flax.struct
import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from unipi_jax.envs import render_geom as rg

METHODS = ("auto", "loop", "unrolled", "naive", "cull")
# "auto" unrolls the nearest-hit min on a GPU only for scenes that trace at most this many geoms
# per frame: the unrolled kernel holds one hit test per geom, and its GPU compile grows with them.
# A CLIPort packing scene (288 traced geoms, five object slots of 24 objects' parts each) had not
# compiled its demo program after 8 minutes on an H200, where the block tasks (17-19 geoms) took
# about a minute (BUILD.md section 5); paint_place traces 20.
AUTO_UNROLLED_MAX_GEOMS = 32


@dataclasses.dataclass(frozen=True)
class RenderConfig:
  """Static rendering options.

  Attributes:
    height: image rows.
    width: image columns.
    camera: name of the MuJoCo camera to render from.
    shadows: cast one shadow ray per pixel towards the first shadow-casting light.
    method: how the nearest hit is found (all give the same image):
      "auto" (default): "unrolled" when JAX's default backend is a GPU and the
        scene traces at most `AUTO_UNROLLED_MAX_GEOMS` geoms per frame (fastest
        there; BUILD.md section 5), else "loop" (fastest on CPU, and its compile
        does not grow with the geoms; `auto_method`);
      "loop": lax.fori_loop over the geoms of each type, the
        running depth key carried in memory; "unrolled": the same running min
        unrolled at trace time (one fused kernel if the compiler keeps it
        whole); "naive": all pixels x geoms as one tensor, then argmin;
        "cull": unrolled with a screen-rectangle test before each geom.
    unroll: geoms per fori_loop iteration for method "loop" (fuses that many tests
      into one kernel per iteration).
    static_geoms: precompute hits on world-fixed geoms for the fixed camera.
    max_group: geoms in visual groups above this are hidden (MuJoCo default 2).
    background: RGB in [0, 1] where no geom is hit.
    supersample: k >= 1 rays per pixel along each axis (anti-aliasing). The image is traced at
      k*height x k*width on the usual pixel-centre grid of that size, shaded in float, and
      box-filtered (mean of each k x k block) before quantising to uint8. depth and seg are
      the sub-sample at offset (k // 2, k // 2) of each block: for odd k the pixel centre
      itself, so seg and depth equal those of supersample=1; for even k half a sub-sample
      right of and below the centre. k=1 is one ray through each pixel centre (bit-identical
      to the renderer without this option). Costs about k^2 times the rays.
  """
  height: int = 48
  width: int = 64
  camera: str = "front"
  shadows: bool = True
  method: str = "auto"
  unroll: int = 1
  static_geoms: bool = True
  max_group: int = 2
  background: tuple = (0.0, 0.0, 0.0)
  supersample: int = 1


class RenderOutput(NamedTuple):
  """Rendered frame.

  Attributes:
    rgb: uint8[H, W, 3].
    depth: float32[H, W] z-depth in metres; MuJoCo's far clip where nothing is hit.
    seg: int32[H, W] geom id, -1 for background.
  """
  rgb: jax.Array
  depth: jax.Array
  seg: jax.Array


@flax.struct.dataclass
class Renderer:
  """Static scene description for `render` (built by `make_renderer`).

  Attributes:
    cfg: the RenderConfig.
    ngeom: number of geoms in the model.
    groups: ((geom type, (geom ids...)), ...) for visible geoms traced per frame.
    static_ids: visible world-fixed geom ids with precomputed depth maps.
    occluders: visible non-plane geom ids that cast shadows.
    types: geom type per geom id.
    sizes: (3 floats) per geom id.
    tan_half: tan(fovy / 2) of the camera.
    aspect: width / height.
    znear: MuJoCo's near clip in metres.
    zfar: MuJoCo's far clip in metres (background depth).
    cam_pos: default camera position (3 floats).
    cam_mat: default camera orientation, row-major (9 floats).
    ambient: summed ambient RGB of the headlight and model lights.
    head_diffuse: headlight diffuse RGB.
    lights: ((directional, pos, dir, diffuse, cos_cutoff, exponent), ...).
    shadow_light: index into `lights` of the shadow light, -1 for none.
    eps: shadow-ray offset in metres.
    static_depth: float32[len(static_ids), k*H, k*W] depth maps (inf = miss; k = supersample).
  """
  cfg: RenderConfig = flax.struct.field(pytree_node=False)
  ngeom: int = flax.struct.field(pytree_node=False)
  groups: tuple = flax.struct.field(pytree_node=False)
  static_ids: tuple = flax.struct.field(pytree_node=False)
  occluders: tuple = flax.struct.field(pytree_node=False)
  types: tuple = flax.struct.field(pytree_node=False)
  sizes: tuple = flax.struct.field(pytree_node=False)
  tan_half: float = flax.struct.field(pytree_node=False)
  aspect: float = flax.struct.field(pytree_node=False)
  znear: float = flax.struct.field(pytree_node=False)
  zfar: float = flax.struct.field(pytree_node=False)
  cam_pos: tuple = flax.struct.field(pytree_node=False)
  cam_mat: tuple = flax.struct.field(pytree_node=False)
  ambient: tuple = flax.struct.field(pytree_node=False)
  head_diffuse: tuple = flax.struct.field(pytree_node=False)
  lights: tuple = flax.struct.field(pytree_node=False)
  shadow_light: int = flax.struct.field(pytree_node=False)
  eps: float = flax.struct.field(pytree_node=False)
  static_depth: jax.Array = None


def _tup(a):
  return tuple(float(v) for v in np.asarray(a).ravel())


def _check_model(mj_model, cfg):
  if cfg.unroll < 1:
    raise ValueError(f"RenderConfig.unroll={cfg.unroll}; expected >= 1")
  if cfg.method not in METHODS:
    raise ValueError(f"RenderConfig.method={cfg.method!r}; expected one of {METHODS}")
  if not isinstance(cfg.supersample, (int, np.integer)) or cfg.supersample < 1:
    raise ValueError(f"RenderConfig.supersample={cfg.supersample!r}; expected an int >= 1")
  if cfg.height < 1 or cfg.width < 1:
    raise ValueError(f"RenderConfig height/width must be >= 1, got {cfg.height}x{cfg.width}")
  cam = mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_CAMERA, cfg.camera)
  if cam < 0:
    names = [mj_model.camera(i).name for i in range(mj_model.ncam)]
    raise ValueError(f"camera {cfg.camera!r} not in the model; cameras: {names}")
  if mj_model.cam_projection[cam] != 0 or np.any(mj_model.cam_sensorsize[cam] > 0):
    raise ValueError(f"camera {cfg.camera!r}: only perspective cameras given by fovy are supported")
  return cam


def _visible(mj_model, cfg):
  vis = []
  for g in range(mj_model.ngeom):
    if mj_model.geom_group[g] > cfg.max_group:
      continue
    if int(mj_model.geom_type[g]) not in rg.SUPPORTED:
      raise ValueError(f"geom {g} ({mj_model.geom(g).name!r}) has type {int(mj_model.geom_type[g])}; "
                       f"the renderer supports {sorted(rg.SUPPORTED.values())} (or put it in a "
                       f"group > {cfg.max_group})")
    vis.append(g)
  return vis


def _lights(mj_model, data):
  lights = []
  for i in range(mj_model.nlight):
    if not mj_model.light_active[i]:
      continue
    directional = int(mj_model.light_type[i]) == int(mujoco.mjtLightType.mjLIGHT_DIRECTIONAL)
    spot = int(mj_model.light_type[i]) == int(mujoco.mjtLightType.mjLIGHT_SPOT)
    cutoff = np.cos(np.deg2rad(mj_model.light_cutoff[i])) if spot else -1.0
    exponent = float(mj_model.light_exponent[i]) if spot else 0.0
    lights.append((directional, _tup(data.light_xpos[i]), _tup(data.light_xdir[i]),
                   _tup(mj_model.light_diffuse[i]), float(cutoff), exponent,
                   bool(mj_model.light_castshadow[i])))
  return lights


def make_renderer(mj_model, cfg=RenderConfig()):
  """Static renderer for `mj_model` (fails with ValueError on unsupported content)."""
  cam = _check_model(mj_model, cfg)
  data = mujoco.MjData(mj_model)
  mujoco.mj_forward(mj_model, data)
  vis = _visible(mj_model, cfg)
  weld = mj_model.body_weldid[mj_model.geom_bodyid]
  static = tuple(g for g in vis if cfg.static_geoms and weld[g] == 0)
  kinds = sorted({int(mj_model.geom_type[g]) for g in vis})
  groups = tuple((k, tuple(g for g in vis if mj_model.geom_type[g] == k and g not in static))
                 for k in kinds)
  if cfg.method == "auto":
    cfg = dataclasses.replace(cfg, method=auto_method(jax.default_backend(),
                                                      sum(len(ids) for _, ids in groups)))
  lights = _lights(mj_model, data)
  shadow = next((i for i, l in enumerate(lights) if l[6]), -1) if cfg.shadows else -1
  hl = mj_model.vis.headlight
  amb = np.array(hl.ambient if hl.active else np.zeros(3), np.float64)
  amb = amb + sum((mj_model.light_ambient[i] for i in range(mj_model.nlight)
                   if mj_model.light_active[i]), np.zeros(3))
  extent = float(mj_model.stat.extent)
  r = Renderer(
      cfg=cfg, ngeom=mj_model.ngeom, groups=tuple(g for g in groups if g[1]),
      static_ids=static,
      occluders=tuple(g for g in vis if mj_model.geom_type[g] != rg.PLANE),
      types=tuple(int(t) for t in mj_model.geom_type),
      sizes=tuple(_tup(s) for s in mj_model.geom_size),
      tan_half=float(np.tan(np.deg2rad(mj_model.cam_fovy[cam]) / 2)),
      aspect=cfg.width / cfg.height,
      znear=float(mj_model.vis.map.znear) * extent, zfar=float(mj_model.vis.map.zfar) * extent,
      cam_pos=_tup(data.cam_xpos[cam]), cam_mat=_tup(data.cam_xmat[cam]),
      ambient=_tup(amb), head_diffuse=_tup(hl.diffuse if hl.active else np.zeros(3)),
      lights=tuple(l[:6] for l in lights), shadow_light=shadow, eps=1e-3 * extent,
      static_depth=jnp.zeros((0,) + _trace_shape(cfg), jnp.float32))
  if static:
    with jax.ensure_compile_time_eval():  # make_renderer may be first called under jit
      r = _static_maps(r, data, static)
  return r


def auto_method(backend, traced_geoms):
  """The method "auto" resolves to for JAX backend `backend` ("gpu", "cpu", ...) and a scene
  tracing `traced_geoms` geoms per frame (the visible ones that are not precomputed)."""
  if traced_geoms < 0:
    raise ValueError(f"traced_geoms={traced_geoms}; expected >= 0")
  return "unrolled" if backend == "gpu" and traced_geoms <= AUTO_UNROLLED_MAX_GEOMS else "loop"


def _static_maps(r, data, static):
  """Precomputed depth maps of the static geoms, as concrete host arrays."""
  frames = _frames(r, jnp.asarray(data.geom_xpos, jnp.float32),
                   jnp.asarray(data.geom_xmat, jnp.float32).reshape(-1, 3, 3),
                   jnp.asarray(r.cam_pos, jnp.float32), jnp.asarray(r.cam_mat, jnp.float32).reshape(3, 3))
  x, y = _pixels(r)
  maps = [_hit(r, g, frames, x, y) for g in static]
  return r.replace(static_depth=jax.device_get(jnp.stack(maps)))


def _trace_shape(cfg):
  """(rows, cols) of the traced sample grid: the image size times `supersample`."""
  return cfg.height * cfg.supersample, cfg.width * cfg.supersample


def _pixels(r):
  """Camera-frame ray direction (x, y, -1) of each sample centre: x [1, kW], y [kH, 1]."""
  h, w = _trace_shape(r.cfg)
  x = ((jnp.arange(w, dtype=jnp.float32) + 0.5) * (2.0 / w) - 1.0) * (r.tan_half * r.aspect)
  y = (1.0 - (jnp.arange(h, dtype=jnp.float32) + 0.5) * (2.0 / h)) * r.tan_half
  return x[None, :], y[:, None]


def _frames(r, geom_xpos, geom_xmat, cam_pos, cam_mat):
  """Per geom: camera origin in the geom frame o [G,3] and camera->geom rotation M [G,3,3]."""
  rt = jnp.swapaxes(geom_xmat, -1, -2)
  o = jnp.einsum("gij,gj->gi", rt, cam_pos - geom_xpos)
  m = jnp.einsum("gij,jk->gik", rt, cam_mat)
  return jax.lax.optimization_barrier((o, m))


def _ray(frames, g, x, y):
  o, m = frames
  og = tuple(o[g, k] for k in range(3))
  dg = tuple(m[g, k, 0] * x + m[g, k, 1] * y - m[g, k, 2] for k in range(3))
  return og, dg


def _hit(r, g, frames, x, y):
  og, dg = _ray(frames, g, x, y)
  return rg.HIT[r.types[g]](og, dg, r.sizes[g], r.znear)


def _id_bits(ngeom):
  """Low mantissa bits that carry the geom id in a depth key (all ones = background)."""
  return max(1, int(ngeom).bit_length())


def _key(r, t, g):
  """int32 key ordered like depth t (> 0), with geom id g in the low bits.

  One running integer min over these keys finds the nearest hit and its id
  together, a single-output chain XLA fuses into one kernel. Depth keeps
  23 - bits mantissa bits (relative error < 2^-17 for 64 geoms).
  """
  mask = (1 << _id_bits(r.ngeom)) - 1
  return (jax.lax.bitcast_convert_type(t, jnp.int32) & ~mask) | g


def _unkey(r, key):
  mask = (1 << _id_bits(r.ngeom)) - 1
  idx = key & mask
  t = jax.lax.bitcast_convert_type(key & ~mask, jnp.float32)
  return t, jnp.where(idx == mask, -1, idx)


def _closer(r, key, tg, g):
  return jnp.minimum(key, _key(r, tg, g))


def _nearest_unrolled(r, frames, alpha, x, y, key, cull=None):
  for _, ids in r.groups:
    for g in ids:
      tg = jnp.where(alpha[g] > 0, _hit(r, g, frames, x, y), rg.INF)
      if cull is not None:
        x0, x1, y0, y1 = (cull[k][g] for k in range(4))
        tg = jnp.where((x >= x0) & (x <= x1) & (y >= y0) & (y <= y1), tg, rg.INF)
      key = _closer(r, key, tg, g)
  return key


def _nearest_loop(r, frames, alpha, x, y, key):
  """fori_loop over the geoms of each type (planes stay unrolled: their bounds are static)."""
  for kind, ids in r.groups:
    if kind == rg.PLANE:
      key = _nearest_unrolled(r.replace(groups=((kind, ids),)), frames, alpha, x, y, key)
      continue
    gids = jnp.asarray(ids, jnp.int32)
    sizes = jnp.asarray([r.sizes[g] for g in ids], jnp.float32)

    def body(i, carry, kind=kind, gids=gids, sizes=sizes):
      g = gids[i]
      og, dg = _ray(frames, g, x, y)
      tg = rg.HIT[kind](og, dg, tuple(sizes[i, k] for k in range(3)), r.znear)
      return _closer(r, carry, jnp.where(alpha[g] > 0, tg, rg.INF), g)
    key = jax.lax.fori_loop(0, len(ids), body, key, unroll=max(1, min(r.cfg.unroll, len(ids))))
  return key


def _nearest_naive(r, frames, alpha, x, y, key):
  """Every pixel against every geom as one [G, H, W] tensor, then argmin."""
  ids = [g for _, gs in r.groups for g in gs]
  if not ids:
    return key
  ts = []
  for kind, gs in r.groups:
    gids = jnp.asarray(gs, jnp.int32)
    sizes = jnp.asarray([r.sizes[g] for g in gs], jnp.float32)

    def one(g, size, kind=kind):
      og, dg = _ray(frames, g, x, y)
      return rg.HIT[kind](og, dg, tuple(size[k] for k in range(3)), r.znear)
    if kind == rg.PLANE:
      ts.append(jnp.stack([_hit(r, g, frames, x, y) for g in gs]))
    else:
      ts.append(jax.vmap(one)(gids, sizes))
  ts = jnp.concatenate(ts)
  ts = jnp.where((alpha[jnp.asarray(ids)] > 0)[:, None, None], ts, rg.INF)
  k = jnp.argmin(ts, axis=0)
  tk = jnp.min(ts, axis=0)
  return _closer(r, key, tk, jnp.asarray(ids, jnp.int32)[k])


def _screen_rects(r, geom_xpos, cam_pos, cam_mat):
  """Image-plane (x, y) bounds of each geom's bounding sphere; unbounded when it nears the camera."""
  c = (geom_xpos - cam_pos) @ cam_mat  # camera-frame centres [G, 3]
  rad = jnp.asarray([_bound_radius(t, s) for t, s in zip(r.types, r.sizes)], jnp.float32)
  depth = -c[:, 2]
  ok = depth > rad * 1.01

  def span(u):
    dist = jnp.sqrt(u * u + depth * depth)
    th, al = jnp.arctan2(u, depth), jnp.arcsin(jnp.clip(rad / dist, 0.0, 1.0))
    return (jnp.where(ok, jnp.tan(th - al), -rg.INF), jnp.where(ok, jnp.tan(th + al), rg.INF))
  return jax.lax.optimization_barrier(span(c[:, 0]) + span(c[:, 1]))


def _bound_radius(kind, s):
  if kind == rg.PLANE:
    return float("inf")
  return {rg.SPHERE: s[0], rg.CAPSULE: s[0] + s[1], rg.ELLIPSOID: max(s),
          rg.CYLINDER: float(np.hypot(s[0], s[1])), rg.BOX: float(np.linalg.norm(s))}[kind]


def _gather_frame(frames, gi):
  o, m = frames
  og = tuple(jnp.take(o[:, k], gi) for k in range(3))
  mg = tuple(tuple(jnp.take(m[:, j, k], gi) for k in range(3)) for j in range(3))
  return og, mg


def _normal(r, og, mg, gi, t, x, y):
  """Unit surface normal in the camera frame at the hit of each pixel."""
  kind = jnp.take(jnp.asarray(r.types, jnp.int32), gi)
  table = np.asarray([rg.normal_params(k, s) for k, s in zip(r.types, r.sizes)], np.float32)
  params = tuple(jnp.take(jnp.asarray(table[:, k]), gi) for k in range(4))
  p = tuple(og[j] + t * (mg[j][0] * x + mg[j][1] * y - mg[j][2]) for j in range(3))
  nl = rg.local_normal(kind, p, params)
  n = tuple(mg[0][k] * nl[0] + mg[1][k] * nl[1] + mg[2][k] * nl[2] for k in range(3))
  inv = jax.lax.rsqrt(jnp.maximum(n[0] * n[0] + n[1] * n[1] + n[2] * n[2], 1e-30))
  return tuple(v * inv for v in n)


def _shadowed(r, frames, alpha, p, l, point):
  """True where the segment/ray from camera-frame point p along l hits an occluder."""
  o, m = frames
  tmin, tmax = (1e-4, 1.0) if point else (r.eps, rg.INF)
  shape = jnp.broadcast_shapes(*(v.shape for v in p), *(v.shape for v in l))

  def test(g, size, kind):
    og = tuple(o[g, j] + m[g, j, 0] * p[0] + m[g, j, 1] * p[1] + m[g, j, 2] * p[2] for j in range(3))
    dg = tuple(m[g, j, 0] * l[0] + m[g, j, 1] * l[1] + m[g, j, 2] * l[2] for j in range(3))
    return rg.HIT[kind](og, dg, size, tmin, tmax, want_t=False) & (alpha[g] > 0)

  blocked = jnp.zeros(shape, bool)
  for kind in sorted({r.types[g] for g in r.occluders}):
    ids = tuple(g for g in r.occluders if r.types[g] == kind)
    if r.cfg.method == "unrolled":
      for g in ids:
        blocked |= test(g, r.sizes[g], kind)
      continue
    gids = jnp.asarray(ids, jnp.int32)
    sizes = jnp.asarray([r.sizes[g] for g in ids], jnp.float32)
    blocked = jax.lax.fori_loop(0, len(ids), lambda i, b, gids=gids, sizes=sizes, kind=kind: b | test(
        gids[i], tuple(sizes[i, k] for k in range(3)), kind), blocked,
        unroll=max(1, min(r.cfg.unroll, len(ids))))
  return blocked


def _lighting(r, frames, alpha, n, p, cam_pos, cam_mat):
  """Per-pixel RGB light intensity (3-tuple) at camera-frame point p with normal n."""
  lum = [jnp.full_like(n[0], a) + d * jnp.maximum(n[2], 0.0)
         for a, d in zip(r.ambient, r.head_diffuse)]
  for i, (directional, pos, ldir, diffuse, cos_cut, expo) in enumerate(r.lights):
    ldir_c = jnp.asarray(ldir, jnp.float32) @ cam_mat  # world -> camera frame
    if directional:
      l = tuple(-ldir_c[k] for k in range(3))
    else:
      lp = (jnp.asarray(pos, jnp.float32) - cam_pos) @ cam_mat
      l = tuple(lp[k] - p[k] for k in range(3))
    inv = jax.lax.rsqrt(jnp.maximum(l[0] * l[0] + l[1] * l[1] + l[2] * l[2], 1e-30))
    f = jnp.maximum((n[0] * l[0] + n[1] * l[1] + n[2] * l[2]) * inv, 0.0)
    if cos_cut > -1.0:
      c = -(l[0] * ldir_c[0] + l[1] * ldir_c[1] + l[2] * ldir_c[2]) * inv
      f = f * jnp.where(c >= cos_cut, jnp.power(jnp.maximum(c, 1e-6), expo), 0.0)
    if i == r.shadow_light:
      f = jnp.where(_shadowed(r, frames, alpha, p, l, not directional), 0.0, f)
    lum = [lum[k] + diffuse[k] * f for k in range(3)]
  return lum


def render(renderer, geom_xpos, geom_xmat, geom_rgba, cam_pos=None, cam_mat=None):
  """Render one scene; pure and vmappable (batch with jax.vmap).

  Args:
    renderer: from `make_renderer`.
    geom_xpos: float[G, 3] world geom positions (mjx.Data.geom_xpos).
    geom_xmat: float[G, 3, 3] or [G, 9] world geom orientations.
    geom_rgba: float[G, 4] per-scene colours; alpha == 0 hides a geom.
    cam_pos, cam_mat: optional float[3] / float[3, 3] camera pose (mjx.Data.cam_xpos/cam_xmat
      of the camera); default the model's camera at qpos0.

  Returns:
    RenderOutput(rgb uint8[H, W, 3], depth float32[H, W], seg int32[H, W]).
  """
  r = renderer
  geom_xpos, geom_xmat, geom_rgba = _check_inputs(r, geom_xpos, geom_xmat, geom_rgba)
  moving = cam_pos is not None or cam_mat is not None
  cam_pos = jnp.asarray(r.cam_pos if cam_pos is None else cam_pos, jnp.float32).reshape(3)
  cam_mat = jnp.asarray(r.cam_mat if cam_mat is None else cam_mat, jnp.float32).reshape(3, 3)
  if moving and r.static_ids:  # world-fixed geoms must be traced from the new viewpoint
    r = r.replace(groups=r.groups + tuple((r.types[s], (s,)) for s in r.static_ids), static_ids=())
  frames = _frames(r, geom_xpos, geom_xmat, cam_pos, cam_mat)
  alpha = geom_rgba[:, 3]
  x, y = _pixels(r)
  key = _key(r, jnp.full(_trace_shape(r.cfg), r.zfar, jnp.float32),
             (1 << _id_bits(r.ngeom)) - 1)
  for j, s in enumerate(r.static_ids):
    key = _closer(r, key, jnp.where(alpha[s] > 0, r.static_depth[j], rg.INF), s)
  method = r.cfg.method
  if method == "loop":
    key = _nearest_loop(r, frames, alpha, x, y, key)
  elif method == "naive":
    key = _nearest_naive(r, frames, alpha, x, y, key)
  else:
    cull = _screen_rects(r, geom_xpos, cam_pos, cam_mat) if method == "cull" else None
    key = _nearest_unrolled(r, frames, alpha, x, y, key, cull)
  # materialise the key once: its consumers (decode, shading) must not each recompute the chain
  t, idx = _unkey(r, jax.lax.optimization_barrier(key))
  return _shade(r, frames, geom_rgba, t, idx, x, y, cam_pos, cam_mat)


def _shade(r, frames, rgba, t, idx, x, y, cam_pos, cam_mat):
  hit = idx >= 0
  gi = jnp.maximum(idx, 0)
  og, mg = _gather_frame(frames, gi)
  n = _normal(r, og, mg, gi, t, x, y)
  p = (t * x, t * y, -t)
  lum = _lighting(r, frames, rgba[:, 3], n, p, cam_pos, cam_mat)
  rgb = [jnp.where(hit, jnp.take(rgba[:, k], gi) * lum[k], r.cfg.background[k]) for k in range(3)]
  ss = r.cfg.supersample
  if ss > 1:  # box filter of the clipped float colours, then the centre sub-sample for depth/seg
    h, w = r.cfg.height, r.cfg.width
    rgb = [jnp.clip(c, 0.0, 1.0).reshape(h, ss, w, ss).mean(axis=(1, 3)) for c in rgb]
    t, idx = t[ss // 2::ss, ss // 2::ss], idx[ss // 2::ss, ss // 2::ss]
  rgb = jnp.stack([jnp.clip(c * 255.0 + 0.5, 0.0, 255.0) for c in rgb], axis=-1).astype(jnp.uint8)
  return RenderOutput(rgb=rgb, depth=t, seg=idx)


def _check_inputs(r, geom_xpos, geom_xmat, geom_rgba):
  g = r.ngeom
  geom_xpos = jnp.asarray(geom_xpos, jnp.float32)
  geom_xmat = jnp.asarray(geom_xmat, jnp.float32)
  geom_rgba = jnp.asarray(geom_rgba, jnp.float32)
  if geom_xpos.shape != (g, 3):
    raise ValueError(f"geom_xpos has shape {geom_xpos.shape}; expected ({g}, 3) (vmap for batches)")
  if geom_xmat.shape not in ((g, 9), (g, 3, 3)):
    raise ValueError(f"geom_xmat has shape {geom_xmat.shape}; expected ({g}, 3, 3) or ({g}, 9)")
  if geom_rgba.shape != (g, 4):
    raise ValueError(f"geom_rgba has shape {geom_rgba.shape}; expected ({g}, 4)")
  return geom_xpos, geom_xmat.reshape(g, 3, 3), geom_rgba



def model_rgba(mj_model):
  """float32[ngeom, 4] colours as MuJoCo draws them: the material's rgba where a geom has one.

  Use it to initialise the per-scene `geom_rgba` state (MuJoCo ignores geom_rgba of
  geoms with a material).
  """
  rgba = np.array(mj_model.geom_rgba, np.float32)
  mat = mj_model.geom_matid
  rgba[mat >= 0] = mj_model.mat_rgba[mat[mat >= 0]]
  return rgba
