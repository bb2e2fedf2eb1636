"""Video frames between their stored form (uint8 [0, 255]) and the models' (float [-1, 1])."""
import jax.numpy as jnp


def to_float(frames):
  """uint8 [0, 255] -> float32 [-1, 1]."""
  return frames.astype(jnp.float32) * (2.0 / 255.0) - 1.0


def to_uint8(x):
  """float [-1, 1] -> uint8 [0, 255] (clipped, rounded)."""
  return jnp.round((jnp.clip(x, -1.0, 1.0) + 1.0) * 127.5).astype(jnp.uint8)
