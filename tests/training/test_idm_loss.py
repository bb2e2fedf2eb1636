"""The inverse-dynamics loss in each action space and the frame-pair augmentation."""
import types

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from experiments.configs import idm as idm_config
from unipi_jax.envs import robot
from unipi_jax.planning import actions as A
from unipi_jax.training import augment as aug_lib
from unipi_jax.training import steps

HOME = np.asarray(robot.HOME_Q, np.float32)


def _fixed_model(pred):
  """A stand-in network whose output is `pred` whatever the frames."""
  return types.SimpleNamespace(apply=lambda variables, frames, rngs=None: pred)


def _config(space, **idm):
  c = idm_config.get_config("tiny")
  c.idm.action_space = space
  c.idm.update(idm)
  return c


def test_tip_loss_is_mse_plus_suction_cross_entropy_by_hand():
  demo = jnp.asarray([np.r_[HOME, 1.0], np.r_[HOME, 0.0]])
  space = A.get_space("tip")
  tip_norm = space.normalise(space.labels(demo))[:, :3]
  # exact tips, logit 2 for both: BCE = log(1 + e^-2) (label 1) and log(1 + e^2) (label 0)
  pred = jnp.concatenate([tip_norm + jnp.array([[0.1, 0.0, 0.0], [0.0, 0.0, 0.0]]),
                          jnp.full((2, 1), 2.0)], -1)
  batch = {"frames": jnp.zeros((2, 2, 4, 4, 3), jnp.uint8), "action": demo}
  loss, aux = steps.idm_loss(None, batch, jax.random.key(0), model=_fixed_model(pred),
                             config=_config("tip", suction_weight=0.5))
  bce = (np.log1p(np.exp(-2.0)) + np.log1p(np.exp(2.0))) / 2
  mse = 0.1 ** 2 / 6
  np.testing.assert_allclose(aux["suction_bce"], bce, rtol=1e-5)
  np.testing.assert_allclose(aux["pos_mse"], mse, rtol=1e-4)
  np.testing.assert_allclose(loss, mse + 0.5 * bce, rtol=1e-5)
  # 0.1 normalised x = 2.5 cm (scale 0.25 m), averaged over the two examples
  np.testing.assert_allclose(aux["tip_err_cm"], 1.25, rtol=1e-3)
  np.testing.assert_allclose(aux["suction_acc"], 0.5)


def test_joints_raw_loss_is_the_papers_mse():
  demo = jnp.asarray([np.r_[HOME, 1.0]])
  pred = demo + 0.5
  batch = {"frames": jnp.zeros((1, 2, 4, 4, 3), jnp.uint8), "action": demo}
  loss, aux = steps.idm_loss(None, batch, jax.random.key(0), model=_fixed_model(pred),
                             config=_config("joints_raw"))
  np.testing.assert_allclose(loss, 0.25, rtol=1e-6)
  assert "suction_bce" not in aux


def _frames(seed=0, b=3, h=6, w=8):
  x = jax.random.uniform(jax.random.key(seed), (b, 2, h, w, 3), minval=-1, maxval=1)
  return x


FULL = aug_lib.AugmentConfig(shift=2, brightness=0.2, contrast=0.2, noise=0.05,
                             generated_prob=0.5, blur_max=1.0, generated_noise=0.1)


def test_augment_keeps_shape_range_and_is_deterministic():
  x = _frames()
  a = aug_lib.augment_pairs(x, jax.random.key(1), FULL)
  assert a.shape == x.shape and a.dtype == x.dtype
  assert float(a.min()) >= -1.0 and float(a.max()) <= 1.0
  np.testing.assert_array_equal(a, aug_lib.augment_pairs(x, jax.random.key(1), FULL))
  assert float(jnp.abs(a - aug_lib.augment_pairs(x, jax.random.key(2), FULL)).max()) > 0.01
  np.testing.assert_array_equal(aug_lib.augment_pairs(x, jax.random.key(1), aug_lib.AugmentConfig()), x)


def test_shift_is_the_same_for_both_frames_of_a_pair():
  x = _frames(b=4)
  a = aug_lib.augment_pairs(x, jax.random.key(3), aug_lib.AugmentConfig(shift=1))
  padded = np.pad(np.asarray(x), ((0, 0), (0, 0), (1, 1), (1, 1), (0, 0)), mode="edge")
  for i in range(4):
    offsets = [(dy, dx) for dy in range(3) for dx in range(3)
               if np.array_equal(padded[i, :, dy:dy + 6, dx:dx + 8], np.asarray(a[i]))]
    assert len(offsets) == 1, offsets      # both frames cut at one offset


def test_blur_keeps_a_constant_image_and_smooths_an_impulse():
  const = jnp.full((1, 5, 5, 3), 0.3)
  np.testing.assert_allclose(aug_lib._blur(const, jnp.array([1.0])), const, atol=1e-6)
  imp = jnp.zeros((1, 5, 5, 1)).at[0, 2, 2, 0].set(1.0)
  out = aug_lib._blur(imp, jnp.array([1.0]))
  w = np.exp(-0.5 * np.arange(-2, 3) ** 2)
  w /= w.sum()
  np.testing.assert_allclose(out[0, :, :, 0], np.outer(w, w), atol=1e-6)
  np.testing.assert_allclose(aug_lib._blur(imp, jnp.array([0.0])), imp, atol=1e-6)


def test_bad_augment_config_is_named():
  with pytest.raises(ValueError, match="idm.augment.noise=-0.1"):
    aug_lib.AugmentConfig(noise=-0.1).validate()
  with pytest.raises(ValueError, match=r"idm.augment keys \['jitter'\]"):
    aug_lib.from_config({"jitter": 1.0})
