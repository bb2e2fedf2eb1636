"""Ray-casting renderer: hand-computed pixels, options, and parity with mujoco.Renderer (EGL)."""
import copy

import jax
import mujoco
import numpy as np
import pytest

from unipi_jax import envs
from unipi_jax.envs import registry, render, render_bench, robot

# Camera 2 m above the origin looking straight down (camera frame == world frame),
# fovy 90 so tan(fovy / 2) = 1; a 9 x 9 image has a pixel centred on the axis.
TINY = """<mujoco>
  <worldbody>
    <light directional="true" dir="0 0 -1" castshadow="true"/>
    <geom name="floor" type="plane" pos="0 0 -0.5" size="0 0 1" rgba="0.5 0.5 0.5 1"/>
    <body name="ball" pos="0 0 0"><freejoint/><geom name="ball" type="sphere" size="0.25" rgba="0 1 0 1"/></body>
    <body name="cube" pos="0.5 0.5 0"><freejoint/><geom name="cube" type="box" size="0.1 0.1 0.1" rgba="1 0 0 1"/></body>
    <body name="helper" pos="0 0 1"><geom name="helper" type="box" size="0.5 0.5 0.01" group="3"/></body>
    <camera name="top" pos="{cam}" xyaxes="1 0 0 0 1 0" fovy="90"/>
  </worldbody>
</mujoco>"""


def _tiny(cam="0 0 2", **cfg):
  cfg.setdefault("shadows", False)
  model = mujoco.MjModel.from_xml_string(TINY.format(cam=cam))
  data = mujoco.MjData(model)
  mujoco.mj_forward(model, data)
  cfg = render.RenderConfig(**{"height": 9, "width": 9, "camera": "top", **cfg})
  return model, data, render.make_renderer(model, cfg)


def _render(renderer, model, data, rgba=None, **kw):
  rgba = model.geom_rgba if rgba is None else rgba
  fn = jax.jit(lambda p, m, c, kw: render.render(renderer, p, m, c, **kw))
  return jax.tree.map(np.asarray, fn(data.geom_xpos, data.geom_xmat, rgba, kw))


def test_hand_computed_pixels():
  model, data, r = _tiny()
  out = _render(r, model, data)
  ball, cube, floor = (mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, n) for n in ("ball", "cube", "floor"))
  # centre ray (0, 0, -1) meets the sphere top at z = 0.25: depth 2 - 0.25
  assert out.seg[4, 4] == ball and out.depth[4, 4] == pytest.approx(1.75, abs=1e-4)
  # pixel (row 3, col 5): direction (2/9, 2/9, -1) meets the cube top z = 0.1 at (0.42, 0.42)
  assert out.seg[3, 5] == cube and out.depth[3, 5] == pytest.approx(1.9, abs=1e-4)
  # the mirrored pixel (row 5, col 3) points to -x, -y: nothing there but the floor at z = -0.5
  assert out.seg[5, 3] == floor and out.depth[5, 3] == pytest.approx(2.5, abs=1e-4)
  assert out.seg[0, 0] == floor
  assert out.rgb.dtype == np.uint8 and out.rgb.shape == (9, 9, 3)
  red, green = out.rgb[3, 5].astype(int), out.rgb[4, 4].astype(int)
  assert red[0] > 100 and red[1] == red[2] == 0 and green[1] > 100 and green[0] == green[2] == 0
  assert not np.isin(mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "helper"), out.seg)  # group 3


def test_alpha_zero_hides_and_background():
  model, data, r = _tiny()
  ball = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "ball")
  rgba = model.geom_rgba.copy()
  rgba[ball, 3] = 0.0
  out = _render(r, model, data, rgba)
  assert out.seg[4, 4] != ball and out.depth[4, 4] == pytest.approx(2.5, abs=1e-4)
  rgba[:, 3] = 0.0  # nothing visible: background colour, far depth, id -1
  out = _render(r, model, data, rgba)
  assert (out.seg == -1).all() and (out.rgb == 0).all()
  np.testing.assert_allclose(out.depth, r.zfar, rtol=1e-4)


def test_shadow_darkens_floor_under_cube():
  """Light straight down: floor points with x, y in the cube's [0.4, 0.6] footprint are shadowed."""
  model, data, r = _tiny(height=45, width=45, shadows=True)
  lit = _render(r, model, data)
  floor = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "floor")

  def pixel(x, y):  # the pixel whose ray meets the floor (2.5 m below the camera) at (x, y)
    return (int(round((1 - y / 2.5) * 22.5 - 0.5)), int(round((x / 2.5 + 1) * 22.5 - 0.5)))
  shadowed, sunny = pixel(0.42, 0.42), pixel(0.42, 0.1)  # the first is seen past the cube's edge
  assert lit.seg[shadowed] == floor and lit.seg[sunny] == floor
  assert lit.rgb[shadowed].sum() < lit.rgb[sunny].sum() - 60


def test_moving_camera_matches_model_camera():
  model, data, r = _tiny()
  moved_model, moved_data, moved = _tiny(cam="0.3 -0.2 2.2")
  cam = mujoco.mj_name2id(moved_model, mujoco.mjtObj.mjOBJ_CAMERA, "top")
  out = _render(r, model, data, cam_pos=moved_data.cam_xpos[cam], cam_mat=moved_data.cam_xmat[cam])
  ref = _render(moved, moved_model, moved_data)
  np.testing.assert_array_equal(out.seg, ref.seg)
  np.testing.assert_allclose(out.depth, ref.depth, rtol=1e-5)


def test_methods_agree_and_vmap():
  model = mujoco.MjModel.from_xml_string(TINY.format(cam="0 0 2"))
  pos, mat = render_bench._states(model, 3, seed=5)
  rgba = np.broadcast_to(model.geom_rgba, (3,) + model.geom_rgba.shape)
  outs = {}
  for method in render.METHODS:
    r = render.make_renderer(model, render.RenderConfig(height=12, width=16, method=method,
                                                       camera="top", shadows=False))
    outs[method] = jax.tree.map(np.asarray, jax.jit(jax.vmap(
        lambda p, m, c, r=r: render.render(r, p, m, c)))(pos, mat, rgba))
  single = jax.tree.map(np.asarray, jax.jit(lambda p, m, c: render.render(r, p, m, c))(
      pos[1], mat[1], rgba[1]))
  for method, out in outs.items():
    np.testing.assert_array_equal(out.seg, outs["loop"].seg, err_msg=method)
    np.testing.assert_allclose(out.depth, outs["loop"].depth, rtol=1e-5, err_msg=method)
    assert np.abs(out.rgb.astype(int) - outs["loop"].rgb).max() <= 1, method
  np.testing.assert_array_equal(single.seg, outs["naive"].seg[1])
  assert (outs["loop"].seg >= 0).mean() > 0.5


def test_bad_input_raises():
  model, data, r = _tiny()
  with pytest.raises(ValueError, match="geom_xpos"):
    render.render(r, data.geom_xpos[:2], data.geom_xmat, model.geom_rgba)
  with pytest.raises(ValueError, match="geom_rgba"):
    render.render(r, data.geom_xpos, data.geom_xmat, model.geom_rgba[:, :3])
  with pytest.raises(ValueError, match="camera 'nope'"):
    render.make_renderer(model, render.RenderConfig(camera="nope"))
  with pytest.raises(ValueError, match="method"):
    render.make_renderer(model, render.RenderConfig(camera="top", method="fast"))
  mesh = mujoco.MjModel.from_xml_string("""<mujoco><asset><mesh name="m" vertex="0 0 0 1 0 0 0 1 0 0 0 1"/>
    </asset><worldbody><geom type="mesh" mesh="m"/><camera name="front"/></worldbody></mujoco>""")
  with pytest.raises(ValueError, match="type 7"):
    render.make_renderer(mesh)


def test_benchmark_render_runs():
  model = mujoco.MjModel.from_xml_string(TINY.format(cam="0 0 2"))
  row = render_bench.benchmark_render(4, 8, 8, mj_model=model, iters=1, camera="top",
                                      distinct=2, shadows=False)
  assert row["frames_per_s"] > 0 and row["batch"] == 4 and row["ngeom"] == model.ngeom


def _mujoco_views(mr, data, camera, with_rgb=True):
  """(rgb or None, seg geom id or -1, depth) from MuJoCo's OpenGL renderer `mr` for `data`."""
  rgb = None
  if with_rgb:
    mr.update_scene(data, camera=camera)
    rgb = mr.render().copy()
  mr.enable_segmentation_rendering()
  mr.update_scene(data, camera=camera)
  ids = mr.render().copy()
  mr.disable_segmentation_rendering()
  mr.enable_depth_rendering()
  mr.update_scene(data, camera=camera)
  depth = mr.render().copy()
  mr.disable_depth_rendering()
  seg = np.where(ids[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM), ids[..., 0], -1)
  return rgb, seg, depth


def _parity(model, states, h, w, camera, shadows=True, with_rgb=True):
  """Render each (qpos, mocap_pos, mocap_quat, rgba) with both renderers; returns per-type min IoU."""
  renderer = render.make_renderer(model, render.RenderConfig(height=h, width=w, camera=camera,
                                                             shadows=shadows))
  data = mujoco.MjData(model)
  ref, poses = [], []
  with mujoco.Renderer(model, h, w) as mr:
    for qpos, mpos, mquat, rgba in states:
      data.qpos[:], data.mocap_pos[:], data.mocap_quat[:] = qpos, mpos, mquat
      model.geom_rgba[:] = rgba  # MuJoCo reads colours from the model at update_scene
      mujoco.mj_forward(model, data)
      ref.append(_mujoco_views(mr, data, camera, with_rgb))
      poses.append((data.geom_xpos.copy(), data.geom_xmat.copy(), rgba))
  pos, mat, rgba = (np.stack(v).astype(np.float32) for v in zip(*poses))
  out = jax.tree.map(np.asarray, jax.jit(jax.vmap(
      lambda p, m, c: render.render(renderer, p, m, c)))(pos, mat, rgba))
  worst = {}
  for k, (_, seg_ref, depth_ref) in enumerate(ref):
    seg = out.seg[k]
    for g in np.unique(seg_ref[seg_ref >= 0]):
      a, b = seg_ref == g, seg == g
      if a.sum() >= 20:
        iou = (a & b).sum() / (a | b).sum()
        kind = render.rg.SUPPORTED[int(model.geom_type[g])]
        worst[kind] = min(worst.get(kind, 1.0), iou)
        assert iou >= 0.9, (k, g, model.geom(g).name, iou)
    both = (seg >= 0) & (seg == seg_ref)
    err = np.abs(out.depth[k] - depth_ref)[both]
    assert both.mean() > 0.3 and np.quantile(err, 0.99) < 5e-3, (k, np.quantile(err, 0.99))
    assert (seg == seg_ref).mean() > 0.98, k
  return out, ref, worst


def test_parity_with_mujoco_primitive_scenes():
  model = mujoco.MjModel.from_xml_string(render_bench.primitive_scene_xml(1, seed=3))
  rng = np.random.default_rng(0)
  states = [(render_bench.random_object_qpos(model, rng), model.body_pos[:0], model.body_quat[:0],
             model.geom_rgba.copy()) for _ in range(20)]
  _, _, worst = _parity(model, states, 120, 160, "front", shadows=False, with_rgb=False)
  print("min IoU per geom type (primitive scenes):", worst)
  assert set(worst) == {"plane", "box", "sphere", "capsule", "ellipsoid", "cylinder"}


def _spread(rng, lo, hi, radii):
  """Random xy centres in [lo, hi] for discs of these radii, none overlapping (rejection)."""
  out = []
  for rad in radii:
    for _ in range(10000):
      p = rng.uniform(lo, hi)
      if all(np.linalg.norm(p - q) > rad + r2 for q, r2 in out):
        break
    out.append((p, rad))
  return [p for p, _ in out]


def _env_states(env, n, rng):
  """Random arm joints, non-overlapping block/bowl/box placements and block colours."""
  model, sc = env.mj_model, env.scene
  cfg = sc.config
  lo, hi = np.asarray(cfg.region_lo), np.asarray(cfg.region_hi)
  movers = np.flatnonzero(model.body_mocapid >= 0)
  mpos0 = model.body_pos[movers[np.argsort(model.body_mocapid[movers])]]
  box_rad = np.hypot(*(np.asarray(cfg.box_inner_half) + 2 * cfg.box_wall_half[0]))
  states = []
  for _ in range(n):
    qpos = model.qpos0.copy()
    qpos[list(sc.arm_qpos_adr)] = np.asarray(robot.HOME_Q, float) + rng.uniform(-0.6, 0.6, 6)
    nb = len(sc.block_qpos_adr)
    xy = _spread(rng, lo, hi, [box_rad] + [cfg.bowl_radius] * len(sc.bowl_mocap)
                 + [1.5 * cfg.block_half] * nb)
    for a, p in zip(sc.block_qpos_adr, xy[-nb:]):
      yaw = rng.uniform(-np.pi, np.pi)
      qpos[a:a + 7] = [*p, cfg.block_half, np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)]
    mpos = mpos0.copy()
    for j, p in zip([sc.box_mocap] + list(sc.bowl_mocap), xy):
      mpos[j, :2] = p
    rgba = model.geom_rgba.copy()
    rgba[list(sc.block_geom), :3] = rng.uniform(0.0, 1.0, (nb, 3))
    rgba[sc.block_geom[0]] = (1.0, 0.05, 0.05, 1.0)  # a painted red block
    states.append((qpos, mpos, np.tile([1.0, 0, 0, 0], (model.nmocap, 1)), rgba))
  return states


def test_parity_with_mujoco_task_scene():
  env = envs.make("blocks")
  model = copy.copy(env.mj_model)  # colours are written into this copy for MuJoCo
  states = _env_states(env, 20, np.random.default_rng(1))
  # 240 x 320: seen from above the box walls are 1.2 cm strips, ~3 px wide at 120 x 160, where one
  # boundary pixel of disagreement alone drops the IoU under 0.9
  out, ref, worst = _parity(model, states, 240, 320, model.camera(env.scene.camera).name)
  print("min IoU per geom type (task scene):", worst)
  red = env.scene.block_geom[0]
  for k, (rgb_ref, seg_ref, _) in enumerate(ref):  # the painted block is plainly red in both
    for rgb, seg in ((out.rgb[k], out.seg[k]), (rgb_ref, seg_ref)):
      if (seg == red).sum() >= 20:
        r, g, b = rgb[seg == red].astype(float).mean(0)
        assert r > 1.5 * g and r > 1.5 * b, (k, r, g, b)


def test_auto_method_picks_the_backend_default():
  model = mujoco.MjModel.from_xml_string(TINY.format(cam="0 0 2"))
  r = render.make_renderer(model, render.RenderConfig(height=4, width=4, camera="top"))
  assert r.cfg.method == ("unrolled" if jax.default_backend() == "gpu" else "loop")


def test_auto_method_unrolls_on_gpu_only_for_few_traced_geoms():
  limit = render.AUTO_UNROLLED_MAX_GEOMS
  assert render.auto_method("gpu", limit) == "unrolled"
  assert render.auto_method("gpu", limit + 1) == "loop"
  assert render.auto_method("cpu", 1) == "loop"
  with pytest.raises(ValueError, match="traced_geoms=-1"):
    render.auto_method("gpu", -1)
  # a CLIPort packing scene traces 288 geoms (five slots of the 24 objects' 55 visible parts, all
  # but one object's hidden by alpha, and 13 more), a block task 17: only the latter unrolls
  env = registry.make("packing-seen-google-objects-seq")
  traced = sum(len(ids) for _, ids in env.renderer.groups)
  assert traced == 288
  assert render.auto_method("gpu", traced) == "loop"
  env = registry.make("put-block-in-bowl-seen-colors")
  assert render.auto_method("gpu", sum(len(ids) for _, ids in env.renderer.groups)) == "unrolled"
