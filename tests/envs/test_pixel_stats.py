"""Camera geometry figures (hand-computed), the block size floor, and supersampled rendering."""
import dataclasses

import jax
import mujoco
import numpy as np
import pytest

from unipi_jax.envs import core, projection, render, render_bench, scene


def _down(fovy, h_cam=1.0):
  """A camera h_cam above the workspace centre looking straight down (1e-6 tilt fixes image-right = +y)."""
  return dataclasses.replace(scene.SceneConfig(), camera_pos=(0.5, 0.0, h_cam),
                             camera_target=(0.5 - 1e-6, 0.0, 0.0), camera_fovy=fovy)


def test_cm_per_px_straight_down():
  # Looking straight down the table maps linearly onto the image: every pixel is 2 h tan(fovy/2) / H.
  cfg = _down(90.0)
  cm, _ = projection.max_cm_per_px(cfg, 48, 64)
  assert cm == pytest.approx(100 * 2 * 1.0 * 1.0 / 48, rel=1e-4)  # 4.1667 cm
  assert projection.max_cm_per_px(cfg, 96, 128)[0] == pytest.approx(100 * 2 / 96, rel=1e-4)


def test_block_footprint_straight_down():
  # tan(fovy/2) = 0.25: the top face of a block under the camera (2 * 0.02 m, 0.96 m away) is
  # 0.04 / (0.96 * 2 * 0.25 / 48) = 4.0 px across and 16 px^2; blocks off the axis also show sides.
  cfg = _down(2 * np.degrees(np.arctan(0.25)))
  fp = projection.block_footprint_px(cfg, 48, 64, grid=9, yaws=7)
  assert fp["min_width_px"] == pytest.approx(4.0, rel=1e-6)
  assert fp["min_area_px"] == pytest.approx(16.0, rel=1e-6)


def test_default_camera_meets_the_standard():
  cfg = core.EnvConfig()
  fp = projection.block_footprint_px(cfg, 48, 64)
  assert fp["min_width_px"] >= 4.0 and fp["min_area_px"] >= 16.0
  assert projection.max_cm_per_px(cfg, 48, 64)[0] <= 1.5
  assert projection.workspace_fraction(cfg, 48, 64) >= 0.75
  # image-right is +y and the camera looks towards -x (so relation words keep their meaning)
  _, rot = projection.camera_frame(cfg)
  assert rot[1, 0] > 0.99 and -rot[0, 2] < -0.2


def test_size_floor_raises_before_compile():
  core.EnvConfig(height=24, width=32).validate()  # the floor scales: 2 px at 24 rows
  with pytest.raises(ValueError, match=r"48x48.*px across"):  # narrower frame: the side blocks are cut
    core.EnvConfig(height=48, width=48).validate()
  old = dict(camera_pos=(1.25, 0.0, 0.95), camera_target=(0.38, 0.0, 0.2), camera_fovy=58.0)
  with pytest.raises(ValueError, match="min_block_px"):
    core.EnvConfig(**old).validate()
  core.EnvConfig(min_block_px=0, **old).validate()
  with pytest.raises(ValueError, match="supersample"):
    core.EnvConfig(supersample=0).validate()


def _scene(ss, h=12, w=16):
  model = mujoco.MjModel.from_xml_string(render_bench.primitive_scene_xml(1, seed=3))
  pos, mat = render_bench._states(model, 2, seed=1)
  rgba = np.broadcast_to(model.geom_rgba, (2,) + model.geom_rgba.shape)
  r = render.make_renderer(model, render.RenderConfig(height=h, width=w, supersample=ss))
  return jax.tree.map(np.asarray, jax.jit(jax.vmap(lambda p, m, c: render.render(r, p, m, c)))(pos, mat, rgba))


def test_supersample_is_the_box_filter_of_the_fine_image():
  fine = _scene(1, 36, 48)
  for k in (1, 3):
    out = _scene(k)
    assert out.rgb.shape == (2, 12, 16, 3) and out.rgb.dtype == np.uint8
    assert out.seg.shape == (2, 12, 16) and out.depth.shape == (2, 12, 16)
  out = _scene(3)
  # mean of each 3 x 3 block of the fine image (quantised there, so within 1 level of ours)
  box = fine.rgb.astype(float).reshape(2, 12, 3, 16, 3, 3).mean(axis=(2, 4))
  assert np.abs(box - out.rgb).max() <= 1.0
  assert np.abs(box - out.rgb).mean() < 0.5
  np.testing.assert_array_equal(out.seg, fine.seg[:, 1::3, 1::3])  # centre sub-sample
  np.testing.assert_allclose(out.depth, fine.depth[:, 1::3, 1::3], rtol=1e-5)
  one = _scene(1)  # odd k: the centre sub-sample is the pixel centre, so seg/depth match k = 1
  assert (one.seg == out.seg).mean() > 0.99
