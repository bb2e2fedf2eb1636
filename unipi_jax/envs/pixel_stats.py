"""How well the camera shows the workspace: pixel statistics of rendered scenes.

Measured from the segmentation of many random reset scenes rendered by the
environment (`pixel_stats`): the fraction of pixels on the table or on
something standing on it, the pixel area of each object class, block
bounding-box extents, and the contrast between the classes' mean colours; with
the analytic figures of `projection` (projected block sizes, cm per pixel).

Command: `python -m experiments.pixel_stats --task paint_place --scenes 256 --resolution 48x64`.
"""
import jax
import jax.numpy as jnp
import numpy as np
from mujoco import mjx

from unipi_jax.envs import robot
from unipi_jax.envs.projection import block_footprint_px, max_cm_per_px, workspace_fraction
from unipi_jax.envs.tasks.paint_place import language

CLASSES = ("background", "table", "block", "bowl", "box", "arm")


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
    states.append(jax.tree.map(lambda a, n=n: np.asarray(a)[:n], st))
    outs.append(jax.tree.map(lambda a, n=n: np.asarray(a)[:n], out))
  cat = lambda *xs: np.concatenate(xs)
  return jax.tree.map(cat, *states), jax.tree.map(cat, *outs)


def seg_stats(env, states, out):
  """Pixel statistics of rendered scenes (see module docstring); plain dict of floats.

  Blocks counted are the active ones (alpha > 0 in the state's geom_rgba); their pixel areas
  include occlusion by the arm (an occluded block counts what is visible). Contrast: mean
  uint8 RGB of each colour class (table, box, arm, white block, and each bowl colour) over
  its pixels, and the smallest Euclidean distance between two of those means.
  """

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
