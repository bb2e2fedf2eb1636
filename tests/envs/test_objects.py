"""Heterogeneous objects and visual markers in the scene and the core (no physics steps)."""
import hashlib

import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from unipi_jax.envs import core, scene
from unipi_jax.envs.scene import Marker, ObjectShape, Part
from unipi_jax.envs.tasks.paint_place import PaintPlaceConfig

# sha256 of the generated MJCF before objects and markers existed: the defaults must not change it
DEFAULT_XML_SHA = {
    "paint_place": "b1821d435c053e2e89b6e1edb18f274658e92d4ce8f14bd30207ccc76c81d425",
    "blocks": "01b2f47eaea0b915b060bf4a37dd2677360315ea6dc84b91a2f07e45efe6c8c7",
}

L_BLOCK = ObjectShape("l block", scene.centred((Part("box", (0.01, 0.03, 0.02), pos=(-0.02, 0.0, 0.0)),
                                                Part("box", (0.02, 0.01, 0.02), pos=(0.01, -0.02, 0.0)))),
                      mass=0.08)
DISK = ObjectShape("disk", (Part("cylinder", (0.03, 0.01), collide=False),
                            Part("box", (0.02, 0.02, 0.01), visible=False)), mass=0.02)
CFG = core.EnvConfig(num_blocks=3, num_bowls=1, objects=(scene.cube(0.02), L_BLOCK, DISK),
                     markers=(Marker((Part("box", (0.05, 0.05, 0.001), collide=False),)),
                              Marker((Part("cylinder", (0.03, 0.001), collide=False),), mocap=False,
                                     pos=(0.5, 0.2, 0.001))))


def _sha(cfg):
  return hashlib.sha256(scene.scene_xml(cfg).encode()).hexdigest()


def test_default_mjcf_unchanged():
  assert _sha(PaintPlaceConfig()) == DEFAULT_XML_SHA["paint_place"]
  assert _sha(core.EnvConfig()) == DEFAULT_XML_SHA["blocks"]


def test_objects_and_markers_in_the_model():
  m, info = scene.build_scene(CFG)
  assert [len(g) for g in info.block_geoms] == [1, 2, 2]
  assert info.block_geom == tuple(g[0] for g in info.block_geoms)
  np.testing.assert_allclose(info.block_extents[1], (0.03, 0.03, 0.02), atol=1e-9)
  np.testing.assert_allclose(info.block_extents[2], (0.03, 0.03, 0.01), atol=1e-9)
  body = m.geom_bodyid[info.block_geom[1]]
  assert m.body_mass[body] == pytest.approx(0.08)
  disk, proxy = info.block_geoms[2]
  assert m.geom_contype[disk] == 0 and m.geom_type[disk] == mujoco.mjtGeom.mjGEOM_CYLINDER
  assert m.geom_contype[proxy] == 2 and m.geom_group[proxy] == 3
  # markers: visual only; the mocap one comes after the bowl's and the box's mocap rows
  assert info.marker_mocap == (2, -1)
  for gs in info.marker_geoms:
    assert all(m.geom_contype[g] == 0 and m.geom_conaffinity[g] == 0 for g in gs)
  # no cylinder ever collides with a block (MJX has no cylinder-box pair)
  for g in range(m.ngeom):
    if m.geom_contype[g] & 2 or m.geom_conaffinity[g] & 2:
      assert m.geom_type[g] != mujoco.mjtGeom.mjGEOM_CYLINDER


@pytest.mark.parametrize("bad,match", [
    (dict(objects=(scene.cube(0.02),)), "one per block"),
    (dict(num_blocks=1, objects=(ObjectShape("c", (Part("cylinder", (0.02, 0.02)),)),)), "colliding cylinder"),
    (dict(num_blocks=1, objects=(ObjectShape("v", (Part("box", (0.02,) * 3, collide=False),)),)),
     "no colliding part"),
    (dict(num_blocks=1, objects=(ObjectShape("o", (Part("box", (0.02,) * 3, pos=(0.01, 0, 0)),)),)),
     "not centred"),
    (dict(markers=(Marker((Part("box", (0.02,) * 3),)),)), "visual only"),
])
def test_bad_objects_rejected(bad, match):
  with pytest.raises(ValueError, match=match):
    core.EnvConfig(**bad).validate()


def test_suction_uses_each_objects_extents():
  env = core.Env(CFG)
  np.testing.assert_allclose(env.block_extents()[2], (0.03, 0.03, 0.01), atol=1e-7)
  # three objects on a line, the tip 2 cm above the disk's top: its bounding box is nearest
  blocks = jnp.asarray([[0.3, 0.0, 0.02, 1, 0, 0, 0], [0.5, 0.0, 0.02, 1, 0, 0, 0],
                        [0.7, 0.0, 0.01, 1, 0, 0, 0]], jnp.float32)
  i, d = env._nearest_block(blocks, jnp.asarray([0.7, 0.0, 0.04]), jnp.ones(3, bool))
  assert int(i) == 2 and float(d) == pytest.approx(0.02, abs=1e-6)
  # 2.5 cm beside the L's centre along x: inside its 3 cm half extent, so distance is height only
  i, d = env._nearest_block(blocks, jnp.asarray([0.525, 0.0, 0.05]), jnp.ones(3, bool))
  assert int(i) == 1 and float(d) == pytest.approx(0.01, abs=1e-6)
  assert env.block_radii()[0] == pytest.approx(np.sqrt(2) * 0.02)
  assert env.block_radii()[1] == pytest.approx(np.hypot(0.03, 0.03))
