"""Parametrisation conversions, loss weights, the training loss and condition dropout."""
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from unipi_jax import diffusion

RNG = np.random.default_rng(0)


def _pair(logsnr):
  x0 = RNG.standard_normal((logsnr.shape[0], 5)).astype(np.float32)
  eps = RNG.standard_normal((logsnr.shape[0], 5)).astype(np.float32)
  return x0, eps, np.asarray(diffusion.q_sample(x0, logsnr, eps))


def test_targets_by_hand():
  logsnr = np.array([math.log(3.0)], np.float32)  # alpha = sqrt(3)/2, sigma = 1/2
  x0, eps = np.array([[2.0]]), np.array([[-1.0]])
  v = diffusion.prediction_from_x0_eps(x0, eps, logsnr, "v")
  np.testing.assert_allclose(v, [[math.sqrt(3) / 2 * -1.0 - 0.5 * 2.0]], rtol=1e-6)


@pytest.mark.parametrize("src", diffusion.PREDICTIONS)
def test_conversions_recover_every_target(src):
  logsnr = np.linspace(-6.0, 6.0, 7).astype(np.float32)
  x0, eps, z = _pair(logsnr)
  truth = {p: diffusion.prediction_from_x0_eps(x0, eps, logsnr, p) for p in diffusion.PREDICTIONS}
  for dst in diffusion.PREDICTIONS:
    got = diffusion.convert(truth[src], z, logsnr, src, dst)
    np.testing.assert_allclose(got, truth[dst], atol=2e-4, err_msg=f"{src}->{dst}")
  x0_hat, eps_hat = diffusion.x0_eps_from_prediction(truth[src], z, logsnr, src)
  np.testing.assert_allclose(x0_hat, x0, atol=2e-4)
  np.testing.assert_allclose(eps_hat, eps, atol=2e-4)


def test_v_is_well_conditioned_at_range_ends():
  logsnr = np.array([-20.0, 20.0], np.float32)
  x0, eps, z = _pair(logsnr)
  v = diffusion.prediction_from_x0_eps(x0, eps, logsnr, "v")
  x0_hat, eps_hat = diffusion.x0_eps_from_prediction(v, z, logsnr, "v")
  np.testing.assert_allclose(x0_hat, x0, atol=1e-5)
  np.testing.assert_allclose(eps_hat, eps, atol=1e-5)
  back = diffusion.convert(diffusion.convert(v, z, logsnr, "v", "x0"), z, logsnr, "x0", "eps")
  np.testing.assert_allclose(back[1], eps[1], atol=2e-2)  # x0 -> eps divides by sigma = 4.5e-5


def test_loss_weight_by_hand():
  l = np.array([math.log(3.0)], np.float32)  # SNR = 3
  cases = {("v", "v"): 1.0, ("eps", "eps"): 1.0, ("x0", "x0"): 1.0, ("eps", "v"): 4 / 3,
           ("v", "eps"): 3 / 4, ("x0", "v"): 4.0, ("v", "x0"): 1 / 4, ("x0", "min_snr"): 3.0,
           ("eps", "trunc_snr"): 1.0}
  for (pred, weighting), want in cases.items():
    got = diffusion.loss_weight(l, pred, weighting)
    np.testing.assert_allclose(got, [want], rtol=1e-5, err_msg=f"{pred}/{weighting}")
  np.testing.assert_allclose(diffusion.loss_weight(l, "x0", "min_snr", min_snr_gamma=2.0), [2.0],
                             rtol=1e-6)
  np.testing.assert_allclose(diffusion.loss_weight(-l, "x0", "trunc_snr"), [1.0], rtol=1e-6)


def test_v_mse_is_snr_plus_one_times_x0_mse():
  logsnr = np.array([-3.0, 0.0, 2.5], np.float32)
  x0, eps, z = _pair(logsnr)
  pred_v = RNG.standard_normal(x0.shape).astype(np.float32)
  x0_hat = diffusion.convert(pred_v, z, logsnr, "v", "x0")
  v_loss = diffusion.per_example_loss(pred_v, x0, eps, logsnr, prediction="v", weighting="v")
  x0_mse = np.mean((np.asarray(x0_hat) - x0) ** 2, axis=1)
  np.testing.assert_allclose(v_loss, (np.exp(logsnr) + 1) * x0_mse, rtol=1e-4)
  eps_w = diffusion.per_example_loss(pred_v, x0, eps, logsnr, prediction="v", weighting="eps")
  np.testing.assert_allclose(eps_w, np.exp(logsnr) * x0_mse, rtol=1e-4)


def test_diffusion_loss_matches_manual_computation():
  x0 = jnp.asarray(RNG.standard_normal((4, 3, 2)), jnp.float32)
  cond = {"c": jnp.ones((4, 2))}
  fn = lambda z, l, c: 0.3 * z + 0.1 * c["c"][:, None, :] + 0.01 * l[:, None, None]
  sch = diffusion.cosine_schedule()

  @jax.jit
  def loss_and_draws(rng):  # the documented split order: (t, noise, dropout)
    loss = diffusion.diffusion_loss(fn, x0, rng, cond=cond, schedule=sch, prediction="eps",
                                    weighting="v")
    k_t, k_n, _ = jax.random.split(rng, 3)
    t = jax.random.uniform(k_t, (4,))
    return loss, sch.logsnr(t), jax.random.normal(k_n, x0.shape)

  got, l, noise = jax.tree.map(np.asarray, loss_and_draws(jax.random.key(3, impl="rbg")))
  a, s = np.sqrt(1 / (1 + np.exp(-l)))[:, None, None], np.sqrt(1 / (1 + np.exp(l)))[:, None, None]
  z = a * np.asarray(x0) + s * noise
  pred = 0.3 * z + 0.1 + 0.01 * l[:, None, None]
  mse = np.mean((pred - noise) ** 2, axis=(1, 2))
  want = np.mean(mse * (np.exp(l) + 1) / np.exp(l))  # eps MSE -> (SNR + 1) x0 weight
  np.testing.assert_allclose(got, want, rtol=1e-4)


def test_drop_condition_zeros_whole_examples():
  cond = {"text": jnp.ones((400, 3, 2)), "mask": jnp.ones((400, 3), bool),
          "frame": jnp.full((400, 2, 2, 1), 0.5)}
  drop = jax.jit(diffusion.drop_condition)
  rng = jax.random.key(0, impl="rbg")
  same, none, part = (jax.tree.map(np.asarray, drop(cond, rng, p)) for p in (0.0, 1.0, 0.25))
  assert all(np.array_equal(same[k], cond[k]) for k in cond)
  assert not any(none[k].any() for k in cond)
  kept = [part[k].reshape(400, -1).any(axis=1) for k in cond]
  full = [(part[k] == np.asarray(cond[k])).reshape(400, -1).all(axis=1) for k in cond]
  assert all(np.array_equal(kept[0], k) for k in kept)  # all leaves dropped together
  assert all(np.array_equal(kept[0], f) for f in full)  # kept examples are untouched
  assert 0.18 < 1 - kept[0].mean() < 0.32
  assert part["mask"].dtype == np.bool_


def test_bad_objective_args_raise():
  with pytest.raises(ValueError, match="'w'"):
    diffusion.convert(np.zeros((1, 1)), np.zeros((1, 1)), np.zeros(1), "v", "w")
  with pytest.raises(ValueError, match="'snr\\+2'"):
    diffusion.loss_weight(np.zeros(1), "v", "snr+2")
  with pytest.raises(ValueError, match="1.5"):
    diffusion.drop_condition({"a": jnp.ones((2,))}, jax.random.key(0), 1.5)
  with pytest.raises(ValueError, match="batch"):
    diffusion.drop_condition({"a": jnp.ones((2,)), "b": jnp.ones((3,))}, jax.random.key(0), 0.5)


def test_pixel_weight_is_a_weighted_mean_by_hand():
  from unipi_jax.diffusion.objectives import per_example_loss
  x0 = jnp.zeros((1, 4))
  noise = jnp.zeros((1, 4))
  pred = jnp.asarray([[1.0, 0.0, 0.0, 2.0]])  # x0-prediction: squared errors 1, 0, 0, 4
  logsnr = jnp.zeros((1,))
  plain = per_example_loss(pred, x0, noise, logsnr, prediction="x0", weighting="x0")
  np.testing.assert_allclose(plain, [5.0 / 4], rtol=1e-6)
  w = jnp.asarray([[1.0, 1.0, 1.0, 3.0]])  # (1 + 0 + 0 + 3 * 4) / (1 + 1 + 1 + 3)
  weighted = per_example_loss(pred, x0, noise, logsnr, prediction="x0", weighting="x0",
                              pixel_weight=w)
  np.testing.assert_allclose(weighted, [13.0 / 6], rtol=1e-6)


def test_change_weight_marks_pixels_that_differ_from_the_first_frame():
  from unipi_jax.training.steps import change_weight
  first = jnp.zeros((1, 2, 2, 3))
  video = jnp.zeros((1, 2, 2, 2, 3)).at[0, 1, 0, 1, 2].set(0.5).at[0, 0, 1, 1, 0].set(0.05)
  assert change_weight(video, first, 0.0) is None
  w = np.asarray(change_weight(video, first, 4.0))
  assert w.shape == (1, 2, 2, 2, 1)
  expect = np.ones_like(w)
  expect[0, 1, 0, 1, 0] = 5.0  # changed by 0.5 > 0.1; the 0.05 change is below the threshold
  np.testing.assert_array_equal(w, expect)
  with pytest.raises(ValueError, match="change_weight=-1"):
    change_weight(video, first, -1.0)
