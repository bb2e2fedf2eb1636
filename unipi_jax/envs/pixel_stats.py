"""How well the camera shows the workspace: projected sizes, and pixel statistics of rendered scenes.

Two kinds of figure:
  * analytic, from the scene config alone (numpy, no compile): where the
    "front" camera (`SceneConfig.camera_pos/camera_target/camera_fovy`, built
    exactly like `scene._camera_xml`) projects workspace points, the smallest
    projected width and area of a block anywhere it can stand
    (`block_footprint_px`), and the largest table distance one pixel covers
    inside the workspace (`max_cm_per_px`). `EnvConfig.validate` uses
    `check_block_floor` to reject a resolution or camera under the size floor
    before anything is compiled.
  * measured, from the segmentation of many random reset scenes rendered by the
    environment (`scene_pixel_stats`): the fraction of pixels on the table or on
    something standing on it, the pixel area of each object class, block
    bounding-box extents, and the contrast between the classes' mean colours.

The size standard is defined at 48 rows (48x64): a block must be at least
`min_block_px` pixels across (and `min_block_px ** 2` px of area) at 48 rows;
at other heights the floor scales with the height, so the check asks that the
camera frames the workspace as the standard does (24x32 needs half the pixels).

Command: `python -m experiments.pixel_stats --task paint_place --scenes 256 --resolution 48x64`.
"""
import numpy as np

STANDARD_HEIGHT = 48
CLASSES = ("background", "table", "block", "bowl", "box", "arm")


# ---- analytic camera geometry -------------------------------------------------

def camera_frame(cfg):
  """(pos float[3], rot float[3, 3]) of the "front" camera; rot columns are the camera's
  x (image right), y (image up) and z (backwards) axes in the world, as in MuJoCo."""
  pos = np.asarray(cfg.camera_pos, np.float64)
  fwd = np.asarray(cfg.camera_target, np.float64) - pos
  fwd /= np.linalg.norm(fwd)
  right = np.cross(fwd, [0.0, 0.0, 1.0])
  right /= np.linalg.norm(right)
  up = np.cross(right, fwd)
  return pos, np.stack([right, up, -fwd], axis=1)


def project(cfg, points, height, width):
  """Continuous pixel coordinates of world points: (col float[...], row float[...], depth float[...]).

  Pixel (r, c) covers [c, c + 1) x [r, r + 1); its centre is (c + 0.5, r + 0.5), like the renderer.
  Points behind the camera get depth <= 0.
  """
  pos, rot = camera_frame(cfg)
  local = (np.asarray(points, np.float64) - pos) @ rot
  depth = -local[..., 2]
  tan_half = np.tan(np.deg2rad(cfg.camera_fovy) / 2)
  safe = np.where(depth > 1e-9, depth, np.nan)
  col = (local[..., 0] / (safe * tan_half * width / height) + 1.0) * (width / 2)
  row = (1.0 - local[..., 1] / (safe * tan_half)) * (height / 2)
  return col, row, depth


def unproject_to_table(cfg, col, row, height, width, z=0.0):
  """World points float[..., 3] where the rays through pixel coordinates (col, row) meet the plane z."""
  pos, rot = camera_frame(cfg)
  tan_half = np.tan(np.deg2rad(cfg.camera_fovy) / 2)
  x = (np.asarray(col, np.float64) * (2.0 / width) - 1.0) * tan_half * width / height
  y = (1.0 - np.asarray(row, np.float64) * (2.0 / height)) * tan_half
  d = np.stack([x, y, -np.ones_like(x)], axis=-1) @ rot.T
  t = (z - pos[2]) / d[..., 2]
  t = np.where(t > 0, t, np.nan)
  return pos + t[..., None] * d


def _block_centres(cfg, n):
  """Grid of n x n block centres over where a block can stand: the workspace shrunk by the
  block's footprint radius (sqrt(2) * block_half, as `Env.sample_layout` places it)."""
  r = np.sqrt(2.0) * cfg.block_half
  lo, hi = np.asarray(cfg.region_lo) + r, np.asarray(cfg.region_hi) - r
  gx, gy = np.meshgrid(np.linspace(lo[0], hi[0], n), np.linspace(lo[1], hi[1], n), indexing="ij")
  return np.stack([gx.ravel(), gy.ravel()], axis=1)


def block_footprint_px(cfg, height, width, grid=9, yaws=7):
  """Smallest projected width (px) and area (px^2) of a resting block over the workspace.

  Every block centre of a grid x grid lattice over where blocks can stand, at `yaws` yaw angles
  in [0, 90) degrees: the 8 cube corners are projected, clipped to the image rectangle (the part
  outside the frame is not seen) and their convex hull measured; width is the minimum over
  directions of the hull's extent (for an unrotated square seen straight down, its side).

  Returns:
    dict: min_width_px, min_area_px, worst_xy (the centre with the smallest width).
  """
  h = cfg.block_half
  corners = np.array([[sx, sy, sz] for sx in (-h, h) for sy in (-h, h) for sz in (0.0, 2 * h)])
  dirs = np.linspace(0.0, np.pi, 36, endpoint=False)
  dirs = np.stack([np.cos(dirs), np.sin(dirs)], axis=1)
  best_w, best_a, worst = np.inf, np.inf, None
  for xy in _block_centres(cfg, grid):
    for yaw in np.linspace(0.0, np.pi / 2, yaws, endpoint=False):
      c, s = np.cos(yaw), np.sin(yaw)
      rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
      pts = corners @ rot.T + np.array([xy[0], xy[1], 0.0])
      col, row, depth = project(cfg, pts, height, width)
      if np.any(~(depth > 0)):
        return {"min_width_px": 0.0, "min_area_px": 0.0, "worst_xy": tuple(float(v) for v in xy)}
      poly = _clip_rect(_hull(np.stack([col, row], axis=1)), width, height)
      if len(poly) < 3:
        w = a = 0.0
      else:
        proj = poly @ dirs.T
        w = float(np.min(proj.max(0) - proj.min(0)))
        a = float(_area(poly))
      if w < best_w:
        best_w, worst = w, tuple(float(v) for v in xy)
      best_a = min(best_a, a)
  return {"min_width_px": best_w, "min_area_px": best_a, "worst_xy": worst}


def _hull(p):
  """Convex hull (counter-clockwise in (col, row)) of 2D points, monotone chain."""
  p = p[np.lexsort((p[:, 1], p[:, 0]))]

  def half(pts):
    out = []
    for q in pts:
      while len(out) >= 2 and _cross2(out[-1] - out[-2], q - out[-2]) <= 0:
        out.pop()
      out.append(q)
    return out
  lower, upper = half(p), half(p[::-1])
  return np.array(lower[:-1] + upper[:-1])


def _cross2(a, b):
  return a[0] * b[1] - a[1] * b[0]


def _clip_rect(poly, width, height):
  """Sutherland-Hodgman clip of a convex polygon to [0, width] x [0, height]."""
  for axis, bound, keep_below in ((0, 0.0, False), (0, width, True), (1, 0.0, False), (1, height, True)):
    if len(poly) == 0:
      return poly
    inside = (poly[:, axis] <= bound) if keep_below else (poly[:, axis] >= bound)
    out = []
    for i in range(len(poly)):
      a, b = poly[i - 1], poly[i]
      ia, ib = inside[i - 1], inside[i]
      if ib:
        if not ia:
          out.append(a + (b - a) * (bound - a[axis]) / (b[axis] - a[axis]))
        out.append(b)
      elif ia:
        out.append(a + (b - a) * (bound - a[axis]) / (b[axis] - a[axis]))
    poly = np.array(out).reshape(-1, 2)
  return poly


def _area(poly):
  x, y = poly[:, 0], poly[:, 1]
  return 0.5 * abs(np.dot(x, np.roll(y, 1)) - np.dot(y, np.roll(x, 1)))


def max_cm_per_px(cfg, height, width, grid=21):
  """Largest table distance (cm) between the table points of neighbouring pixel centres,
  over a grid x grid lattice of the workspace (`region_lo`..`region_hi`) on the table plane.

  At each workspace point the pixel coordinates are found by projection, then the pixel
  half a pixel to each side in column and in row is unprojected onto the table; the larger
  of the two distances (column step, row step) is the pixel's size there. Returns
  (max_cm, (x, y) where it is reached); inf where a point is out of the frame.
  """
  lo, hi = np.asarray(cfg.region_lo), np.asarray(cfg.region_hi)
  gx, gy = np.meshgrid(np.linspace(lo[0], hi[0], grid), np.linspace(lo[1], hi[1], grid), indexing="ij")
  pts = np.stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)], axis=1)
  col, row, depth = project(cfg, pts, height, width)
  if np.any(~(depth > 0)):
    return float("inf"), None
  step = []
  for dc, dr in ((0.5, 0.0), (0.0, 0.5)):
    a = unproject_to_table(cfg, col - dc, row - dr, height, width)
    b = unproject_to_table(cfg, col + dc, row + dr, height, width)
    step.append(np.linalg.norm(b - a, axis=-1))
  size = np.maximum(*step) * 100.0
  outside = (col < 0) | (col > width) | (row < 0) | (row > height)
  size = np.where(outside, np.inf, size)
  k = int(np.argmax(size))
  return float(size[k]), (float(pts[k, 0]), float(pts[k, 1]))


def workspace_fraction(cfg, height, width):
  """Fraction of pixel centres whose ray meets the table plane inside the workspace rectangle."""
  rows, cols = np.meshgrid(np.arange(height) + 0.5, np.arange(width) + 0.5, indexing="ij")
  p = unproject_to_table(cfg, cols, rows, height, width)
  lo, hi = np.asarray(cfg.region_lo), np.asarray(cfg.region_hi)
  inside = np.all((p[..., :2] >= lo) & (p[..., :2] <= hi), axis=-1)
  return float(inside.mean())


def check_block_floor(cfg, height, width, min_block_px):
  """ValueError when a resting block anywhere in the workspace is under the size floor.

  The floor is `min_block_px` pixels across (and its square in area) at STANDARD_HEIGHT rows,
  scaled by height / STANDARD_HEIGHT at other heights. No-op when min_block_px <= 0.
  """
  if min_block_px <= 0:
    return
  need = min_block_px * height / STANDARD_HEIGHT
  fp = block_footprint_px(cfg, height, width, grid=5, yaws=4)
  if fp["min_width_px"] < need or fp["min_area_px"] < need * need:
    raise ValueError(
        f"at height x width = {height}x{width} with camera_pos={tuple(cfg.camera_pos)}, "
        f"camera_target={tuple(cfg.camera_target)}, camera_fovy={cfg.camera_fovy}, a block "
        f"(block_half={cfg.block_half}) near xy={fp['worst_xy']} is {fp['min_width_px']:.2f} px across "
        f"and {fp['min_area_px']:.1f} px^2 (parts outside the frame not counted); the floor is "
        f"{need:.2f} px across and {need * need:.1f} px^2 (min_block_px={min_block_px} at "
        f"{STANDARD_HEIGHT} rows, scaled by height/{STANDARD_HEIGHT}); set min_block_px=0 to skip")


# ---- measured, from rendered scenes -------------------------------------------

def class_map(env):
  """int32[ngeom + 1] class index (into CLASSES) of each geom id, the last entry for -1 (background)."""
  s = env.scene
  cls = np.full(env.mj_model.ngeom + 1, CLASSES.index("table"), np.int32)  # anything else stands on it
  cls[-1] = CLASSES.index("background")
  for name, ids in (("block", s.block_geom), ("bowl", s.bowl_geom), ("box", s.box_geoms),
                    ("arm", s.arm_geoms)):
    cls[np.asarray(ids, int)] = CLASSES.index(name)
  return cls


ARM_TIP_Z = (0.04, 0.16)  # tip heights of the arm-over-the-workspace poses (grasp .. carry)


def _arm_over_workspace(env, state, rng):
  """`state` with the arm posed by IK, tool pointing down, over a uniform random workspace point."""
  import jax  # noqa: PLC0415
  import jax.numpy as jnp  # noqa: PLC0415
  from mujoco import mjx  # noqa: PLC0415

  from unipi_jax.envs import robot  # noqa: PLC0415

  c = env.config
  lo = jnp.asarray(tuple(c.region_lo) + (ARM_TIP_Z[0],), jnp.float32)
  hi = jnp.asarray(tuple(c.region_hi) + (ARM_TIP_Z[1],), jnp.float32)
  target = jax.random.uniform(rng, (3,), minval=lo, maxval=hi)
  q = robot.ik(target, robot.top_down_rot(0.0), jnp.asarray(robot.HOME_Q, jnp.float32))
  qpos = state.data.qpos.at[np.asarray(env.scene.arm_qpos_adr)].set(q)
  return state.replace(data=mjx.kinematics(env.mjx_model, state.data.replace(qpos=qpos)))


def render_scenes(env, scenes, seed=0, batch=64, arm_over_workspace=False):
  """Reset `scenes` random episodes and render them: (states as numpy pytrees, RenderOutput as numpy).

  With arm_over_workspace the arm is first posed over a random workspace point (`_arm_over_workspace`),
  as it is while grasping or carrying; at reset it is at its home pose.
  """
  import jax  # noqa: PLC0415

  def one(key):
    k_reset, k_arm = jax.random.split(key)
    st = env.reset(k_reset)
    if arm_over_workspace:
      st = _arm_over_workspace(env, st, k_arm)
    return st, env.render_output(st)
  fn = jax.jit(jax.vmap(one))
  keys = np.asarray(jax.random.split(jax.random.PRNGKey(seed), scenes))
  states, outs = [], []
  for i in range(0, scenes, batch):
    k = keys[i:i + batch]
    if len(k) < batch:  # keep one compiled shape
      k = np.concatenate([k, np.repeat(k[-1:], batch - len(k), 0)])
    st, out = fn(k)
    n = min(batch, scenes - i)
    states.append(jax.tree.map(lambda a: np.asarray(a)[:n], st))
    outs.append(jax.tree.map(lambda a: np.asarray(a)[:n], out))
  cat = lambda *xs: np.concatenate(xs)
  return jax.tree.map(cat, *states), jax.tree.map(cat, *outs)


def seg_stats(env, states, out):
  """Pixel statistics of rendered scenes (see module docstring); plain dict of floats.

  Blocks counted are the active ones (alpha > 0 in the state's geom_rgba); their pixel areas
  include occlusion by the arm (an occluded block counts what is visible). Contrast: mean
  uint8 RGB of each colour class (table, box, arm, white block, and each bowl colour) over
  its pixels, and the smallest Euclidean distance between two of those means.
  """
  from unipi_jax.envs import language  # noqa: PLC0415

  s = env.scene
  seg, rgb = out.seg, out.rgb.astype(np.float64)
  n, h, w = seg.shape
  cls = class_map(env)[np.where(seg < 0, env.mj_model.ngeom, seg)]
  frac = {c: float((cls == i).mean()) for i, c in enumerate(CLASSES)}
  area = {}
  block_area, block_extent = [], []
  alpha = np.asarray(states.geom_rgba)[:, np.asarray(s.block_geom), 3]
  for b, g in enumerate(s.block_geom):
    for k in np.flatnonzero(alpha[:, b] > 0):
      m = seg[k] == g
      block_area.append(int(m.sum()))
      if m.any():
        rows, cols = np.flatnonzero(m.any(1)), np.flatnonzero(m.any(0))
        block_extent.append(int(min(rows[-1] - rows[0] + 1, cols[-1] - cols[0] + 1)))
      else:
        block_extent.append(0)
  block_area, block_extent = np.asarray(block_area), np.asarray(block_extent)
  area["block"] = _summary(block_area)
  area["block_bbox_extent"] = _summary(block_extent)
  area["block_under_16px_fraction"] = float((block_area < 16).mean()) if block_area.size else 0.0
  per_bowl = np.stack([(seg == g).sum((1, 2)) for g in s.bowl_geom], 1).ravel()
  area["bowl"] = _summary(per_bowl)
  area["box"] = _summary(np.isin(seg, np.asarray(s.box_geoms)).sum((1, 2)))
  area["arm"] = _summary(np.isin(seg, np.asarray(s.arm_geoms)).sum((1, 2)))

  colour = {}
  groups = {"table": np.isin(seg, [s.table_geom, s.plane_geom]),
            "box": np.isin(seg, np.asarray(s.box_geoms)), "arm": np.isin(seg, np.asarray(s.arm_geoms))}
  rgba = np.asarray(states.geom_rgba)
  white = np.zeros_like(seg, bool)
  for g in s.block_geom:
    is_white = np.all(np.abs(rgba[:, g, :3] - language.WHITE_RGBA[:3]) < 1e-3, axis=1)
    white |= (seg == g) & is_white[:, None, None]
  groups["white block"] = white
  for c, name in enumerate(language.COLOURS):
    m = np.zeros_like(seg, bool)
    for g in s.bowl_geom:
      has = np.all(np.abs(rgba[:, g, :3] - language.COLOUR_RGBA[c, :3]) < 1e-3, axis=1)
      m |= (seg == g) & has[:, None, None]
    groups[name] = m
  for name, m in groups.items():
    if m.any():
      colour[name] = [float(v) for v in rgb[m].mean(0)]
  stats = {"scenes": int(n), "height": int(h), "width": int(w),
           "fraction": frac, "table_or_on_table": 1.0 - frac["background"],
           "area_px": area, "class_mean_rgb": colour}
  _contrast(stats, colour)
  return stats


def _contrast(stats, colour):
  names = sorted(colour)
  pairs = sorted((float(np.linalg.norm(np.subtract(colour[a], colour[b]))), a, b)
                 for i, a in enumerate(names) for b in names[i + 1:])
  stats["min_contrast"] = {"distance": pairs[0][0], "pair": list(pairs[0][1:])} if pairs else None
  stats["closest_pairs"] = [{"distance": d, "pair": [a, b]} for d, a, b in pairs[:6]]


def _summary(v):
  v = np.asarray(v, np.float64)
  if v.size == 0:
    return {"n": 0}
  return {"n": int(v.size), "min": float(v.min()), "p05": float(np.quantile(v, 0.05)),
          "median": float(np.median(v)), "mean": float(v.mean()), "max": float(v.max())}


def pixel_stats(env, scenes=256, seed=0, batch=64):
  """Analytic camera figures plus measured statistics of `scenes` random reset scenes.

  Returns (dict of figures, RenderOutput of the scenes as numpy).
  """
  c = env.config
  states, out = render_scenes(env, scenes, seed, batch)
  stats = seg_stats(env, states, out)
  arm_states, arm_out = render_scenes(env, scenes, seed, batch, arm_over_workspace=True)
  arm = seg_stats(env, arm_states, arm_out)
  stats["area_px"]["arm"] = arm["area_px"]["arm"]  # at reset the arm is at home, mostly out of view
  stats["arm_over_workspace"] = {
      "tip_z": list(ARM_TIP_Z), "arm_fraction": arm["fraction"]["arm"],
      "arm_mean_rgb": arm["class_mean_rgb"].get("arm"),
      "block_area_px": arm["area_px"]["block"]}
  if "arm" in arm["class_mean_rgb"]:  # contrast of the arm against the reset scenes' classes
    colour = dict(stats["class_mean_rgb"], arm=arm["class_mean_rgb"]["arm"])
    stats["class_mean_rgb"] = colour
    _contrast(stats, colour)
  fp = block_footprint_px(c, c.height, c.width)
  cm, where = max_cm_per_px(c, c.height, c.width)
  stats["analytic"] = {
      "block_min_width_px": fp["min_width_px"], "block_min_area_px": fp["min_area_px"],
      "block_worst_xy": fp["worst_xy"], "max_cm_per_px": cm, "max_cm_per_px_at": where,
      "workspace_fraction": workspace_fraction(c, c.height, c.width)}
  stats["camera"] = {"pos": list(c.camera_pos), "target": list(c.camera_target), "fovy": c.camera_fovy,
                     "supersample": int(getattr(c, "supersample", 1))}
  return stats, out


def format_table(stats):
  """Human-readable lines of `pixel_stats` figures."""
  a, ar = stats["analytic"], stats["area_px"]
  lines = [f"scenes {stats['scenes']} at {stats['height']}x{stats['width']}, camera {stats['camera']}",
           f"table or on it      {100 * stats['table_or_on_table']:6.1f} % of pixels "
           f"(background {100 * stats['fraction']['background']:.1f} %; workspace rectangle "
           f"{100 * a['workspace_fraction']:.1f} %)",
           "class pixel share   " + ", ".join(f"{k} {100 * v:.1f} %" for k, v in stats["fraction"].items())]
  for k in ("block", "bowl", "box", "arm"):
    v = ar[k]
    if k == "arm" and "arm_over_workspace" in stats:
      k = "arm*"
    if v.get("n"):
      lines.append(f"{k:6s} area px      min {v['min']:.0f}  p05 {v['p05']:.0f}  median {v['median']:.0f}  "
                   f"mean {v['mean']:.1f}  max {v['max']:.0f}  (n={v['n']})")
  e = ar["block_bbox_extent"]
  if e.get("n"):
    lines.append(f"block bbox extent   min {e['min']:.0f}  median {e['median']:.0f} px; "
                 f"blocks under 16 px {100 * ar['block_under_16px_fraction']:.1f} %")
  lines.append(f"analytic block      min width {a['block_min_width_px']:.2f} px, min area "
               f"{a['block_min_area_px']:.1f} px^2 (at xy {a['block_worst_xy']})")
  lines.append(f"max cm per pixel    {a['max_cm_per_px']:.2f} cm (at xy {a['max_cm_per_px_at']})")
  if "arm_over_workspace" in stats:
    lines.append(f"arm* = posed by IK over a random workspace point, tip z in "
                 f"{stats['arm_over_workspace']['tip_z']} m (everything else: reset scenes, arm at home)")
  if stats["min_contrast"]:
    lines.append("closest colours     " + "; ".join(f"{p['pair'][0]} / {p['pair'][1]} {p['distance']:.0f}"
                                                   for p in stats["closest_pairs"]))
  return lines
