"""Conditioning inputs of the video U-Net: checks, frame tiling, low-res upsampling.

The conditioning dict (INTERFACES.md) is
  {"text": float[B, L, D], "text_mask": bool/float[B, L],
   "first_frame": float[B, H, W, C], optional "lowres": float[B, T_lo, H, W, C]}.
Image-like conditions are concatenated channel-wise to the noisy video
(paper 3.1, after Saharia et al.): the observed frame (tiled over time, or at
frame 0 only) and, for temporal super-resolution, the low frame-rate video
upsampled to the output frame count. All-zero conditioning is the classifier-
free "unconditional" input and flows through as zeros.

Time alignment for temporal super-resolution: the output has `factor` times
as many frames as `lowres`, both start one stride after the observed frame and
end at the same time step, so low-res frame i is output frame factor*(i+1)-1
(e.g. frames x_8..x_80 every 8 steps vs x_4..x_80 every 4).
"""
import jax.numpy as jnp

from unipi_jax.models.configs import UNetConfig


def validate_inputs(cfg: UNetConfig, z_t, logsnr, cond):
  """Raises ValueError (before any jit) if shapes do not fit `cfg`."""
  if z_t.ndim != 5:
    raise ValueError(f"z_t shape {z_t.shape}, expected [B, T, H, W, C]")
  b, t, h, w, c = z_t.shape
  if c != cfg.out_channels:
    raise ValueError(f"z_t has {c} channels, expected out_channels={cfg.out_channels}")
  div = 2 ** (len(cfg.channel_mult) - 1)
  if h % div or w % div:
    raise ValueError(f"video size {h}x{w} must be divisible by {div} "
                     f"for {len(cfg.channel_mult)} U-Net levels")
  if logsnr.shape != (b,):
    raise ValueError(f"logsnr shape {logsnr.shape}, expected ({b},)")
  for key in ("text", "text_mask", "first_frame"):
    if key not in cond:
      raise ValueError(f"cond is missing {key!r}; got keys {sorted(cond)}")
  text, mask = cond["text"], cond["text_mask"]
  if text.ndim != 3 or text.shape[0] != b:
    raise ValueError(f"cond['text'] shape {text.shape}, expected [{b}, L, D]")
  if mask.shape != text.shape[:2]:
    raise ValueError(f"cond['text_mask'] shape {mask.shape}, expected {text.shape[:2]}")
  if cond["first_frame"].shape != (b, h, w, cfg.frame_channels):
    raise ValueError(f"cond['first_frame'] shape {cond['first_frame'].shape}, "
                     f"expected {(b, h, w, cfg.frame_channels)}")
  if cfg.temporal_sr:
    _validate_lowres(cond, (b, t, h, w, c))


def _validate_lowres(cond, video_shape):
  b, t, h, w, c = video_shape
  if "lowres" not in cond:
    raise ValueError("temporal_sr model needs cond['lowres'] [B, T_lo, H, W, C]")
  lo = cond["lowres"].shape
  if len(lo) != 5 or lo[0] != b or lo[2:] != (h, w, c):
    raise ValueError(f"cond['lowres'] shape {lo}, expected [{b}, T_lo, {h}, {w}, {c}]")
  if lo[1] < 1 or t % lo[1]:
    raise ValueError(f"output frames {t} must be a multiple of lowres frames {lo[1]}")


def frame_context(first_frame, num_frames, mode):
  """The observed frame as a video [B, T, H, W, C] (Table 3 rows), or None.

  "tiled": the frame at every time step (frame consistency); "first_only":
  the frame at step 0 and zeros at the others; "none": no frame input.
  """
  if mode == "none":
    return None
  tiled = jnp.broadcast_to(first_frame[:, None], (first_frame.shape[0], num_frames,
                                                  *first_frame.shape[1:]))
  if mode == "tiled":
    return tiled
  if mode == "first_only":
    keep = (jnp.arange(num_frames) == 0).astype(first_frame.dtype)
    return tiled * keep[None, :, None, None, None]
  raise ValueError(f"frame_condition={mode!r}, expected 'none', 'first_only' or 'tiled'")


def upsample_lowres(lowres, num_frames, method, first_frame=None):
  """Upsamples lowres [B, T_lo, ...] in time to [B, num_frames, ...].

  "repeat" copies low-res frame i to output frames factor*i .. factor*(i+1)-1.
  "linear" interpolates on the time grid of the module docstring, with the
  observed frame (if given, else low-res frame 0) as the point before frame 0.
  """
  t_lo = lowres.shape[1]
  factor = num_frames // t_lo
  if method == "repeat":
    return jnp.repeat(lowres, factor, axis=1)
  if method != "linear":
    raise ValueError(f"lowres_upsample={method!r}, expected 'repeat' or 'linear'")
  start = lowres[:, :1] if first_frame is None else first_frame[:, None].astype(lowres.dtype)
  anchors = jnp.concatenate([start, lowres], axis=1)   # anchor j sits at coarse time j
  pos = (jnp.arange(num_frames) + 1.0) / factor        # output frame positions
  lo = jnp.clip(jnp.floor(pos).astype(jnp.int32), 0, t_lo)
  hi = jnp.clip(lo + 1, 0, t_lo)
  frac = (pos - lo).astype(lowres.dtype)[None, :, None, None, None]
  return anchors[:, lo] * (1 - frac) + anchors[:, hi] * frac


def condition_channels(cfg: UNetConfig, cond, num_frames):
  """All image-like conditions for `cfg`, concatenated: [B, T, H, W, C_cond] or None."""
  parts = []
  frames = frame_context(cond["first_frame"], num_frames, cfg.frame_condition)
  if frames is not None:
    parts.append(frames)
  if cfg.temporal_sr:
    parts.append(upsample_lowres(cond["lowres"], num_frames, cfg.lowres_upsample,
                                 cond["first_frame"]))
  return jnp.concatenate(parts, axis=-1) if parts else None
