"""Scene assembly: counts, names, collision masks, solver options, camera, layout sampler."""
import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from unipi_jax.envs import scene


@pytest.fixture(scope="module")
def built():
  return scene.build_scene(scene.SceneConfig(num_blocks=3, num_bowls=2, block_block_collision=True))


def test_counts_and_addresses(built):
  m, info = built
  assert m.nq == 6 + 7 * 3 and m.nv == 6 + 6 * 3 and m.nmocap == 2 + 1
  assert info.arm_qpos_adr == (0, 1, 2, 3, 4, 5)
  assert info.block_qpos_adr == (6, 13, 20) and info.block_qvel_adr == (6, 12, 18)
  assert len(info.box_geoms) == 5 and info.box_mocap == 2 and info.bowl_mocap == (0, 1)
  for i, g in enumerate(info.block_geom):
    assert mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) == f"block{i}"
    assert m.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX
    np.testing.assert_allclose(m.geom_size[g], [0.02] * 3)
  assert mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_CAMERA, info.camera) == "front"
  assert m.nmat >= 1


def test_collision_masks(built):
  m, info = built

  def collide(a, b):
    return bool((m.geom_contype[a] & m.geom_conaffinity[b]) | (m.geom_contype[b] & m.geom_conaffinity[a]))

  blocks = info.block_geom
  assert collide(blocks[0], info.plane_geom) and collide(blocks[0], blocks[1])
  for g in info.arm_geoms + info.bowl_geom + info.box_geoms + (info.table_geom,):
    assert not any(collide(g, o) for o in range(m.ngeom) if o != g), g
  # Anything touching a block must be one of MJX's box colliders (no cylinders).
  for g in range(m.ngeom):
    if any(collide(g, b) for b in blocks):
      assert int(m.geom_type[g]) in (int(mujoco.mjtGeom.mjGEOM_BOX), int(mujoco.mjtGeom.mjGEOM_PLANE))
  m2, info2 = scene.build_scene(scene.SceneConfig(num_blocks=2, num_bowls=1, box_collision=True,
                                                  block_block_collision=False))
  assert m2.geom_contype[info2.box_geoms[1]] & m2.geom_conaffinity[info2.block_geom[0]]
  assert not m2.geom_contype[info2.block_geom[0]] & m2.geom_conaffinity[info2.block_geom[1]]


def test_solver_options(built):
  m, _ = built
  assert m.opt.solver == mujoco.mjtSolver.mjSOL_NEWTON
  assert m.opt.timestep == pytest.approx(scene.SceneConfig().timestep)
  assert m.opt.iterations == scene.SceneConfig().iterations


def test_parked_objects_out_of_view(built):
  m, info = built
  d = mujoco.MjData(m)
  mujoco.mj_forward(m, d)
  cam_pos, cam_mat = d.cam_xpos[info.camera], d.cam_xmat[info.camera].reshape(3, 3)
  half = np.radians(m.cam_fovy[info.camera]) / 2
  for p in list(info.park_block_pos) + list(info.park_bowl_pos) + [info.park_box_pos]:
    local = cam_mat.T @ (np.asarray(p) - cam_pos)
    depth = -local[2]
    assert depth <= 0 or abs(local[1]) > np.tan(half) * depth or abs(local[0]) > np.tan(half) * 4 / 3 * depth
  # The workspace corners are in view (the camera frames the workspace; the arm base is behind it).
  lo, hi = scene.SceneConfig().region_lo, scene.SceneConfig().region_hi
  for p in [(lo[0], lo[1], 0), (hi[0], hi[1], 0), (lo[0], hi[1], 0), (hi[0], lo[1], 0)]:
    local = cam_mat.T @ (np.asarray(p) - cam_pos)
    depth = -local[2]
    assert depth > 0 and abs(local[1]) < np.tan(half) * depth and abs(local[0]) < np.tan(half) * 4 / 3 * depth


def test_sample_positions_no_overlap():
  radii = jnp.asarray([0.12, 0.045, 0.045, 0.03, 0.03, 0.03, 0.03], jnp.float32)
  fn = jax.jit(jax.vmap(lambda k: scene.sample_positions(k, radii, (0.3, -0.3), (0.7, 0.3), 32, 0.01)))
  xy = np.asarray(fn(jax.random.split(jax.random.PRNGKey(0), 64)))
  r = np.asarray(radii)
  gap = np.linalg.norm(xy[:, :, None] - xy[:, None], axis=-1) - r[:, None] - r[None]
  off = ~np.eye(len(r), dtype=bool)
  assert np.all(gap[:, off] >= 0.01 - 1e-6)
  assert np.all(xy - r[None, :, None] >= np.array([0.3, -0.3]) - 1e-6)
  assert np.all(xy + r[None, :, None] <= np.array([0.7, 0.3]) + 1e-6)
  assert np.std(xy[:, 0, 0]) > 0.02  # positions are random


@pytest.mark.parametrize("field,value", [("num_blocks", -1), ("timestep", 0.0), ("iterations", 0),
                                         ("region_hi", (0.2, 0.3)), ("block_half", -0.02)])
def test_config_validation(field, value):
  cfg = dataclasses.replace(scene.SceneConfig(), **{field: value})
  with pytest.raises(ValueError, match=field.split("_hi")[0]):
    scene.build_scene(cfg)
