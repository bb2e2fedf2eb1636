"""Where the "front" camera puts the workspace, from the scene config alone (numpy, no compile).

The camera is built exactly like `scene._camera_xml` from
`SceneConfig.camera_pos/camera_target/camera_fovy`. Figures: where workspace
points project, the smallest projected width and area of a block anywhere it
can stand (`block_footprint_px`), and the largest table distance one pixel
covers inside the workspace (`max_cm_per_px`). `EnvConfig.validate` uses
`check_block_floor` to reject a resolution or camera under the size floor
before anything is compiled.

The size standard is defined at 48 rows (48x64): a block must be at least
`min_block_px` pixels across (and `min_block_px ** 2` px of area) at 48 rows;
at other heights the floor scales with the height, so the check asks that the
camera frames the workspace as the standard does (24x32 needs half the pixels).
"""
import numpy as np

STANDARD_HEIGHT = 48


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


def _block_centres(cfg, n, half=None):
  """Grid of n x n block centres over where a block can stand: the workspace shrunk by the
  block's footprint radius (sqrt(2) * block_half, or the half diagonal of `half`, as
  `Env.sample_layout` places it)."""
  r = np.sqrt(2.0) * cfg.block_half if half is None else float(np.hypot(half[0], half[1]))
  lo, hi = np.asarray(cfg.region_lo) + r, np.asarray(cfg.region_hi) - r
  gx, gy = np.meshgrid(np.linspace(lo[0], hi[0], n), np.linspace(lo[1], hi[1], n), indexing="ij")
  return np.stack([gx.ravel(), gy.ravel()], axis=1)


def block_footprint_px(cfg, height, width, grid=9, yaws=7, half=None):
  """Smallest projected width (px) and area (px^2) of a resting block over the workspace.

  Every block centre of a grid x grid lattice over where blocks can stand, at `yaws` yaw angles
  in [0, 90) degrees: the 8 cube corners are projected, clipped to the image rectangle (the part
  outside the frame is not seen) and their convex hull measured; width is the minimum over
  directions of the hull's extent (for an unrotated square seen straight down, its side).

  `half` (hx, hy, hz) measures an object's bounding box instead of the cube of block_half (the
  hull of a non-convex object's box over-estimates its pixels; rendered scenes measure those).

  Returns:
    dict: min_width_px, min_area_px, worst_xy (the centre with the smallest width).
  """
  hx, hy, hz = (cfg.block_half,) * 3 if half is None else half
  corners = np.array([[sx, sy, sz] for sx in (-hx, hx) for sy in (-hy, hy) for sz in (0.0, 2 * hz)])
  dirs = np.linspace(0.0, np.pi, 36, endpoint=False)
  dirs = np.stack([np.cos(dirs), np.sin(dirs)], axis=1)
  best_w, best_a, worst = np.inf, np.inf, None
  for xy in _block_centres(cfg, grid, half):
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
  objects = getattr(cfg, "objects", ())
  checks = {None: f"block_half={cfg.block_half}"} if not objects else {}
  for o in objects:  # one check per distinct bounding box
    checks.setdefault(o.extents, f"object {o.name!r}, extents {tuple(round(v, 4) for v in o.extents)}")
  for half, what in checks.items():
    _check_one(cfg, height, width, need, min_block_px, half, what)


def _check_one(cfg, height, width, need, min_block_px, half, what):
  fp = block_footprint_px(cfg, height, width, grid=5, yaws=4, half=half)
  if fp["min_width_px"] < need or fp["min_area_px"] < need * need:
    raise ValueError(
        f"at height x width = {height}x{width} with camera_pos={tuple(cfg.camera_pos)}, "
        f"camera_target={tuple(cfg.camera_target)}, camera_fovy={cfg.camera_fovy}, a block "
        f"({what}) near xy={fp['worst_xy']} is {fp['min_width_px']:.2f} px across "
        f"and {fp['min_area_px']:.1f} px^2 (parts outside the frame not counted); the floor is "
        f"{need:.2f} px across and {need * need:.1f} px^2 (min_block_px={min_block_px} at "
        f"{STANDARD_HEIGHT} rows, scaled by height/{STANDARD_HEIGHT}); set min_block_px=0 to skip")


# ---- measured, from rendered scenes -------------------------------------------
