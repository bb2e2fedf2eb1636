"""Animated GIF grid of demo episodes, each tile captioned with its instruction."""
import textwrap

import imageio.v2 as imageio
import numpy as np
from PIL import Image, ImageDraw, ImageFont

from unipi_jax import atomic

_CAPTION_LINES = 4


def _caption(text, width):
  """A white strip of ``width`` pixels with ``text`` wrapped in black."""
  font = ImageFont.load_default()
  chars = max(8, width // 6)
  lines = textwrap.wrap(text, chars)[:_CAPTION_LINES]
  strip = Image.new("RGB", (width, 11 * _CAPTION_LINES + 4), "white")
  draw = ImageDraw.Draw(strip)
  for i, line in enumerate(lines):
    draw.text((2, 2 + 11 * i), line, fill="black", font=font)
  return np.asarray(strip)


def grid_frames(frames, captions, columns=4, scale=3, success=None):
  """Composes [K, T, H, W, 3] uint8 videos into T grid images with captions under each tile."""
  frames = np.asarray(frames)
  if frames.ndim != 5 or frames.shape[-1] != 3 or frames.dtype != np.uint8:
    raise ValueError(f"frames must be uint8[K, T, H, W, 3], got {frames.dtype}{list(frames.shape)}")
  k, t, h, w, _ = frames.shape
  if len(captions) != k:
    raise ValueError(f"{len(captions)} captions for {k} episodes")
  big = frames.repeat(scale, axis=2).repeat(scale, axis=3)
  tiles = []
  for i in range(k):
    label = captions[i] if success is None else f"{captions[i]} [{'ok' if success[i] else 'fail'}]"
    strip = _caption(label, w * scale)
    tiles.append(np.concatenate([big[i], np.broadcast_to(strip, (t,) + strip.shape)], axis=1))
  rows = -(-k // columns)
  pad = np.full_like(tiles[0], 255)
  tiles += [pad] * (rows * columns - k)
  tiles = [np.pad(x, ((0, 0), (2, 2), (2, 2), (0, 0)), constant_values=255) for x in tiles]
  grid = [np.concatenate(tiles[r * columns:(r + 1) * columns], axis=2) for r in range(rows)]
  return np.concatenate(grid, axis=1)


def write_gif(path, frames, captions, *, columns=4, scale=3, fps=10, frame_stride=1, success=None):
  """Writes the captioned grid of ``frames`` [K, T, H, W, 3] as an animated GIF (atomically)."""
  images = grid_frames(np.asarray(frames)[:, ::frame_stride], captions, columns, scale, success)
  with atomic.atomic_open(path, "wb", suffix=".gif") as f:
    imageio.mimsave(f, list(images), format="GIF", duration=1.0 / fps, loop=0)
  return path
