"""Image augmentation of inverse-dynamics frame pairs (pure; runs inside the jitted step).

The IDM is trained on rendered demo frames but reads the planner's generated
frames at test time. `augment_pairs` perturbs a batch of pairs
float[B, 2, H, W, C] in [-1, 1]:

  * shift: both frames of a pair translated by the same random integer offset
    of up to `shift` pixels in y and x (edge pixels repeated), so the motion
    between them is unchanged;
  * brightness / contrast: per pair, x -> (x - m) * c + m + b with m the
    frame's mean, c ~ U[1 - contrast, 1 + contrast], b ~ U[-brightness, brightness];
  * noise: Gaussian pixel noise of a per-pair std ~ U[0, noise];
  * "generated look": with probability `generated_prob`, independently per
    frame, a Gaussian blur of std ~ U[0, blur_max] pixels plus Gaussian noise
    of std ~ U[0, generated_noise] -- a cheap stand-in for a diffusion
    model's frames (soft edges, residual noise).

The result is clipped to [-1, 1]. The same rng gives the same output.
"""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

_BLUR_RADIUS = 2


@dataclasses.dataclass(frozen=True)
class AugmentConfig:
  """Strengths of the augmentations (0 turns one off); see the module docstring."""
  shift: int = 0
  brightness: float = 0.0
  contrast: float = 0.0
  noise: float = 0.0
  generated_prob: float = 0.0
  blur_max: float = 0.0
  generated_noise: float = 0.0

  def validate(self) -> "AugmentConfig":
    for f in dataclasses.fields(self):
      v = getattr(self, f.name)
      if v < 0:
        raise ValueError(f"idm.augment.{f.name}={v!r}; expected >= 0")
    if self.generated_prob > 1:
      raise ValueError(f"idm.augment.generated_prob={self.generated_prob!r}; expected <= 1")
    if self.contrast >= 1:
      raise ValueError(f"idm.augment.contrast={self.contrast!r}; expected < 1")
    return self

  @property
  def active(self) -> bool:
    return any(getattr(self, f.name) > 0 for f in dataclasses.fields(self)
               if f.name not in ("blur_max", "generated_noise"))


def from_config(node) -> AugmentConfig:
  """AugmentConfig of a ConfigDict node (`config.idm.augment`; absent keys: off)."""
  if node is None:
    return AugmentConfig()
  names = {f.name for f in dataclasses.fields(AugmentConfig)}
  values = dict(node)
  bad = sorted(set(values) - names)
  if bad:
    raise ValueError(f"idm.augment keys {bad} unknown; expected some of {sorted(names)}")
  kinds = {f.name: f.type for f in dataclasses.fields(AugmentConfig)}
  return AugmentConfig(**{k: (int(v) if kinds[k] in (int, "int") else float(v))
                          for k, v in values.items()}).validate()


def _shift(frames, rng, max_shift):
  """Same random translation for both frames of each pair; frames [B, 2, H, W, C]."""
  b, _, h, w, c = frames.shape
  s = int(max_shift)
  padded = jnp.pad(frames, ((0, 0), (0, 0), (s, s), (s, s), (0, 0)), mode="edge")
  off = jax.random.randint(rng, (b, 2), 0, 2 * s + 1)
  cut = lambda x, o: jax.lax.dynamic_slice(x, (0, o[0], o[1], 0), (2, h, w, c))
  return jax.vmap(cut)(padded, off)


def _blur(x, sigma):
  """Separable Gaussian blur of x [N, H, W, C] with per-image std sigma [N] (pixels)."""
  k = jnp.arange(-_BLUR_RADIUS, _BLUR_RADIUS + 1, dtype=x.dtype)
  s = jnp.maximum(sigma, 1e-3)[:, None]
  wts = jnp.exp(-0.5 * (k[None] / s) ** 2)
  wts = wts / jnp.sum(wts, axis=-1, keepdims=True)                  # [N, 2R+1]
  r = _BLUR_RADIUS

  def along(x, axis):
    pad = [(0, 0)] * 4
    pad[axis] = (r, r)
    xp = jnp.pad(x, pad, mode="edge")
    n = x.shape[axis]
    out = 0.0
    for i in range(2 * r + 1):
      part = jax.lax.slice_in_dim(xp, i, i + n, axis=axis)
      out = out + wts[:, i, None, None, None] * part
    return out

  return along(along(x, 1), 2)


def augment_pairs(frames: jax.Array, rng: jax.Array, cfg: AugmentConfig) -> jax.Array:
  """Augmented copy of frames float[B, 2, H, W, C] in [-1, 1] (same shape, clipped)."""
  if frames.ndim != 5 or frames.shape[1] != 2:
    raise ValueError(f"frames shape {frames.shape}; expected [B, 2, H, W, C]")
  x = frames.astype(jnp.float32)
  b = x.shape[0]
  keys = jax.random.split(rng, 8)
  if cfg.shift > 0:
    x = _shift(x, keys[0], cfg.shift)
  if cfg.contrast > 0:
    c = jax.random.uniform(keys[1], (b, 1, 1, 1, 1), minval=1 - cfg.contrast,
                           maxval=1 + cfg.contrast)
    m = jnp.mean(x, axis=(2, 3, 4), keepdims=True)
    x = (x - m) * c + m
  if cfg.brightness > 0:
    x = x + jax.random.uniform(keys[2], (b, 1, 1, 1, 1), minval=-cfg.brightness,
                               maxval=cfg.brightness)
  if cfg.noise > 0:
    std = jax.random.uniform(keys[3], (b, 1, 1, 1, 1), maxval=cfg.noise)
    x = x + std * jax.random.normal(keys[4], x.shape)
  if cfg.generated_prob > 0:
    flat = x.reshape((2 * b,) + x.shape[2:])
    on = jax.random.bernoulli(keys[5], cfg.generated_prob, (2 * b,))
    sigma = jax.random.uniform(keys[6], (2 * b,), maxval=cfg.blur_max)
    k_std, k_noise = jax.random.split(keys[7])
    std = jax.random.uniform(k_std, (2 * b, 1, 1, 1), maxval=cfg.generated_noise)
    gen = _blur(flat, sigma) + std * jax.random.normal(k_noise, flat.shape)
    flat = jnp.where(on[:, None, None, None], gen, flat)
    x = flat.reshape(x.shape)
  return jnp.clip(x, -1.0, 1.0).astype(frames.dtype)
