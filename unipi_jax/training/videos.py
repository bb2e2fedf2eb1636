"""Sample plan videos during training: EMA parameters, held-out first frames, GIFs.

`make_sample_fn` returns a jittable `(params, batch, rng) -> uint8 video` that
runs `unipi_jax.diffusion.sample` on the batch's condition (text, first frame
and, for tsr, the ground-truth coarse clip). `write_gif` lays the examples side
by side, ground truth under the sample, the first frame leading both rows.
"""

import imageio.v3 as iio
import numpy as np

from unipi_jax import atomic

from unipi_jax.diffusion.samplers import sample
from unipi_jax.models import to_uint8
from unipi_jax.training.steps import noise_schedule, video_cond


def make_sample_fn(config, model):
  """`(params, batch, rng) -> uint8[B, T, H, W, C]` sampled videos; pure."""
  s = config.sample

  def sample_fn(params, batch, rng):
    def denoise_fn(z_t, logsnr, cond):
      return model.apply({"params": params}, z_t, logsnr, cond)
    x = sample(denoise_fn, rng, batch["video"].shape, cond=video_cond(batch),
                         schedule=noise_schedule(config), num_steps=s.num_steps,
                         sampler=s.sampler, guidance_weight=s.guidance_weight,
                         prediction=config.diffusion.prediction, clip_x0=1.0)
    return to_uint8(x)
  return sample_fn


def video_grid(samples, truth, first):
  """[T+1, 2H, B*W, C]: per time step, samples (top) over ground truth (bottom)."""
  lead = first[:, None]
  top = np.concatenate([lead, samples], axis=1)
  bottom = np.concatenate([lead, truth], axis=1)
  both = np.concatenate([top, bottom], axis=2)                   # [B, T+1, 2H, W, C]
  return np.concatenate(list(both), axis=2)                      # [T+1, 2H, B*W, C]


def write_gif(path, frames, fps=4):
  """Writes uint8[T, H, W, C] as a looping GIF, atomically."""
  with atomic.atomic_open(path, "wb", suffix=".gif") as f:
    iio.imwrite(f, np.asarray(frames, np.uint8), extension=".gif", duration=1000 / fps, loop=0)
