"""Parametrisations (eps / v / x0), exact conversions between them, and the training loss.

With z = alpha x + sigma eps and alpha^2 + sigma^2 = 1, the three targets are

  eps,   x0,   v = alpha eps - sigma x0     (Salimans & Ho 2022),

and any one of them together with z determines the other two exactly:

  from eps: x0 = (z - sigma eps) / alpha
  from x0:  eps = (z - alpha x0) / sigma
  from v:   x0 = alpha z - sigma v,   eps = sigma z + alpha v.

Every conversion is affine in the prediction with coefficients that depend only on
(z, logsnr); `guidance.py` relies on this.

Loss weighting. The squared errors of the three parametrisations are the x0 error
scaled by a function of SNR = exp(logsnr):

  |v_hat - v|^2 = (SNR + 1) |x0_hat - x0|^2,   |eps_hat - eps|^2 = SNR |x0_hat - x0|^2.

So a weighting is stated once, as a weight on the x0 MSE, and the loss is computed
as the MSE in the model's own output space (numerically the best-conditioned one)
times weight / native_weight. Weightings (name: weight on the x0 MSE):

  "v":         SNR + 1      (= plain v MSE; the default, as in Imagen Video)
  "eps":       SNR          (= plain eps MSE, DDPM's "simple" loss)
  "x0":        1            (= plain x0 MSE)
  "min_snr":   min(SNR, gamma)   (Min-SNR-gamma, Hang et al. 2023)
  "trunc_snr": max(SNR, 1)       (truncated SNR, Salimans & Ho 2022)

Time is sampled uniformly, t ~ U[0, 1], one per example.
"""
import math

import jax
import jax.numpy as jnp

from unipi_jax.diffusion.guidance import drop_condition
from unipi_jax.diffusion.schedules import alpha_sigma, batch_broadcast, q_sample

PREDICTIONS = ("v", "eps", "x0")
WEIGHTINGS = ("v", "eps", "x0", "min_snr", "trunc_snr")


def check_prediction(prediction):
  if prediction not in PREDICTIONS:
    raise ValueError(f"prediction must be one of {PREDICTIONS}, got {prediction!r}")


def _coefficients(z, logsnr):
  alpha, sigma = alpha_sigma(logsnr)
  return batch_broadcast(alpha, z), batch_broadcast(sigma, z)


def x0_eps_from_prediction(pred, z, logsnr, prediction):
  """(x0, eps) implied by a model output `pred` of type `prediction` at (z, logsnr [B])."""
  check_prediction(prediction)
  alpha, sigma = _coefficients(z, logsnr)
  if prediction == "v":
    return alpha * z - sigma * pred, sigma * z + alpha * pred
  if prediction == "eps":
    return (z - sigma * pred) / alpha, pred
  return pred, (z - alpha * pred) / sigma


def prediction_from_x0_eps(x0, eps, logsnr, prediction):
  """The target of type `prediction` for a pair (x0, eps) at logsnr [B]."""
  check_prediction(prediction)
  alpha, sigma = _coefficients(x0, logsnr)
  if prediction == "v":
    return alpha * eps - sigma * x0
  if prediction == "eps":
    return eps
  return x0


def convert(pred, z, logsnr, src, dst):
  """Converts a prediction of type `src` into type `dst` (exact, given z and logsnr)."""
  check_prediction(dst)
  if src == dst:
    check_prediction(src)
    return pred
  x0, eps = x0_eps_from_prediction(pred, z, logsnr, src)
  if dst == "x0":
    return x0
  if dst == "eps":
    return eps
  # v from z and x0 alone: v = (alpha z - x0) / sigma; from eps alone: (eps - sigma z) / alpha.
  alpha, sigma = _coefficients(z, logsnr)
  if src == "x0":
    return (alpha * z - x0) / sigma
  return (eps - sigma * z) / alpha


def _log_x0_weight(logsnr, weighting, min_snr_gamma):
  """log of the weight on the x0 MSE, per example."""
  if weighting == "v":
    return jnp.logaddexp(0.0, logsnr)
  if weighting == "eps":
    return logsnr
  if weighting == "x0":
    return jnp.zeros_like(logsnr)
  if weighting == "min_snr":
    return jnp.minimum(logsnr, math.log(min_snr_gamma))
  return jnp.maximum(logsnr, 0.0)


def loss_weight(logsnr, prediction, weighting, min_snr_gamma=5.0):
  """Per-example factor on the MSE in `prediction` space that realises `weighting`."""
  check_prediction(prediction)
  if weighting not in WEIGHTINGS:
    raise ValueError(f"weighting must be one of {WEIGHTINGS}, got {weighting!r}")
  if weighting == "min_snr" and not min_snr_gamma > 0:
    raise ValueError(f"min_snr_gamma must be > 0, got {min_snr_gamma!r}")
  logsnr = jnp.asarray(logsnr, jnp.float32)
  native = _log_x0_weight(logsnr, prediction, min_snr_gamma)
  return jnp.exp(_log_x0_weight(logsnr, weighting, min_snr_gamma) - native)


def per_example_loss(pred, x0, noise, logsnr, *, prediction="v", weighting="v",
                     min_snr_gamma=5.0, pixel_weight=None):
  """Weighted MSE per example, shape [B].

  The MSE is the mean over all non-batch entries, or with `pixel_weight` (an
  array broadcastable to x0, >= 0) the weighted mean sum(w err) / sum(w) per
  example, so the loss keeps its scale whatever the weights.
  """
  target = prediction_from_x0_eps(x0, noise, logsnr, prediction)
  err = jnp.square(pred.astype(jnp.float32) - target.astype(jnp.float32))
  flat = lambda a: jnp.reshape(a, (a.shape[0], -1))
  if pixel_weight is None:
    mse = jnp.mean(flat(err), axis=1)
  else:
    w = jnp.broadcast_to(jnp.asarray(pixel_weight, jnp.float32), err.shape)
    mse = jnp.sum(flat(w * err), axis=1) / jnp.maximum(jnp.sum(flat(w), axis=1), 1e-12)
  return loss_weight(logsnr, prediction, weighting, min_snr_gamma) * mse


def diffusion_loss(denoise_fn, x0, rng, *, cond, schedule, prediction="v", weighting="v",
                   cond_drop_prob=0.0, min_snr_gamma=5.0, pixel_weight=None):
  """Denoising loss of `denoise_fn(z_t, logsnr [B], cond)` on a batch x0 [B, ...]; scalar.

  rng is split into (t, noise, condition dropout) keys in that order. With
  cond_drop_prob > 0, each example's whole condition is replaced by the null
  (all-zero) condition with that probability, for classifier-free guidance.
  """
  check_prediction(prediction)
  loss_weight(jnp.zeros((1,)), prediction, weighting, min_snr_gamma)  # validates the names
  x0 = jnp.asarray(x0)
  if x0.ndim < 1:
    raise ValueError(f"x0 must have a leading batch dim, got shape {x0.shape}")
  rng_t, rng_noise, rng_drop = jax.random.split(rng, 3)
  t = jax.random.uniform(rng_t, (x0.shape[0],), jnp.float32)
  logsnr = schedule.logsnr(t)
  noise = jax.random.normal(rng_noise, x0.shape, jnp.float32).astype(x0.dtype)
  z_t = q_sample(x0, logsnr, noise)
  if cond is not None and not (isinstance(cond_drop_prob, (int, float)) and cond_drop_prob == 0):
    cond = drop_condition(cond, rng_drop, cond_drop_prob)
  pred = denoise_fn(z_t, logsnr, cond)
  if pred.shape != x0.shape:
    raise ValueError(f"denoise_fn returned shape {pred.shape}, expected x0's shape {x0.shape}")
  return jnp.mean(per_example_loss(pred, x0, noise, logsnr, prediction=prediction,
                                   weighting=weighting, min_snr_gamma=min_snr_gamma,
                                   pixel_weight=pixel_weight))
