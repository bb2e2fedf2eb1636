"""Argument checks for `sample`, run in Python before anything is traced or compiled.

Each check raises ValueError naming the offending value and what was expected.
"""
import math

import jax
import jax.numpy as jnp

from unipi_jax.diffusion.guidance import cond_batch_size
from unipi_jax.diffusion.objectives import check_prediction
from unipi_jax.diffusion.schedules import Schedule
from unipi_jax.diffusion.thresholding import check_threshold_args

SAMPLERS = ("ddim", "ancestral")


def _is_number(v):
  return isinstance(v, (int, float)) and not isinstance(v, bool)


def check_shape(shape):
  if not isinstance(shape, (tuple, list)) or not shape or not all(
      isinstance(d, int) and not isinstance(d, bool) and d > 0 for d in shape):
    raise ValueError(f"shape must be a non-empty tuple of positive ints [B, ...], got {shape!r}")
  return tuple(shape)


def check_steps(sampler, num_steps, eta, var_interp):
  if sampler not in SAMPLERS:
    raise ValueError(f"sampler must be one of {SAMPLERS}, got {sampler!r}")
  if not isinstance(num_steps, int) or isinstance(num_steps, bool) or num_steps < 1:
    raise ValueError(f"num_steps must be an int >= 1, got {num_steps!r}")
  if _is_number(eta):
    if not 0.0 <= eta <= 1.0:
      raise ValueError(f"eta must be in [0, 1], got {eta!r}")
  elif jnp.ndim(eta) != 0:
    raise ValueError(f"eta must be a scalar, got shape {jnp.shape(eta)}")
  if not _is_number(var_interp) or not 0.0 <= var_interp <= 1.0:
    raise ValueError(f"var_interp must be a number in [0, 1], got {var_interp!r}")


def check_noise(noise, rng, shape, num_steps):
  if noise is None:
    if rng is None:
      raise ValueError("need rng or noise, got rng=None and noise=None")
    return
  expected = (num_steps + 1,) + shape
  if tuple(jnp.shape(noise)) != expected:
    raise ValueError(f"noise must have shape [num_steps + 1, *shape] = {expected}, "
                     f"got {tuple(jnp.shape(noise))}")


def check_start(x_start, t_start, shape):
  """t_start as a float after checking it (and x_start's shape) for a part-way (SDEdit) start."""
  if not _is_number(t_start) or not 0.0 < t_start <= 1.0:
    raise ValueError(f"t_start must be a number in (0, 1], got {t_start!r}")
  if x_start is None:
    if t_start != 1.0:
      raise ValueError(f"t_start={t_start!r} starts part-way and needs x_start (the data to "
                       "noise to t_start); got x_start=None")
  elif tuple(jnp.shape(x_start)) != tuple(shape):
    raise ValueError(f"x_start must have the sample shape {tuple(shape)}, got "
                     f"{tuple(jnp.shape(x_start))}")
  return float(t_start)


def check_guidance(guidance_weight, cond, uncond, batch):
  if _is_number(guidance_weight):
    if not math.isfinite(guidance_weight):
      raise ValueError(f"guidance_weight must be finite, got {guidance_weight!r}")
  elif jnp.ndim(guidance_weight) not in (0, 1) or (
      jnp.ndim(guidance_weight) == 1 and jnp.shape(guidance_weight)[0] != batch):
    raise ValueError(f"guidance_weight must be a scalar or shape [{batch}], "
                     f"got shape {jnp.shape(guidance_weight)}")
  guided = not (_is_number(guidance_weight) and guidance_weight == 0)
  if cond is None:
    if guided:
      raise ValueError(f"guidance_weight={guidance_weight!r} needs a condition, got cond=None")
    return
  cond_batch = cond_batch_size(cond)
  if cond_batch is not None and cond_batch != batch:
    raise ValueError(f"cond has batch size {cond_batch}, expected shape[0] = {batch}")
  if uncond is not None:
    c_shapes = jax.tree.map(jnp.shape, cond)
    u_shapes = jax.tree.map(jnp.shape, uncond)
    if jax.tree.structure(cond) != jax.tree.structure(uncond) or c_shapes != u_shapes:
      raise ValueError(f"uncond must match cond's structure and shapes; cond: {c_shapes}, "
                       f"uncond: {u_shapes}")


def check_sample_args(*, rng, shape, cond, schedule, num_steps, sampler, guidance_weight,
                      priors, noise, prediction, eta, clip_x0, dynamic_threshold, uncond,
                      var_interp):
  """All checks of `sample`; returns the shape as a tuple."""
  shape = check_shape(shape)
  if not isinstance(schedule, Schedule):
    raise ValueError(f"schedule must be a Schedule (see cosine_schedule), got {schedule!r}")
  check_steps(sampler, num_steps, eta, var_interp)
  check_prediction(prediction)
  check_noise(noise, rng, shape, num_steps)
  check_guidance(guidance_weight, cond, uncond, shape[0])
  check_threshold_args(clip_x0, dynamic_threshold)
  for p in priors:
    p.check(shape)
  return shape
