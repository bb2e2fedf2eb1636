"""The text- and first-frame-conditioned video U-Net of Appendix A.1.

`UNet3D(config)(z_t, logsnr, cond, train=False) -> float32[B, T, H, W, C]`
(the diffusion model's raw output, e.g. v for v-prediction). Layout:

  concat(z_t, condition channels) -> 3x3 conv
  down: per level `num_res_blocks` x (ResBlock [+ Attention if the level's
        height is in attention_heights]), then a stride-2 conv (not after the last)
  middle: ResBlock, Attention, ResBlock
  up: per level `num_res_blocks + 1` x (ResBlock on concat(h, skip) [+ Attention]),
      then nearest 2x upsampling + conv (not after the first level)
  GroupNorm -> SiLU -> 3x3 conv (zero init) -> float32

Conditioning vector: MLP(Fourier(logsnr)) + Dense(masked mean of text), fed to
every ResBlock by FiLM. Text tokens are also cross-attended. Frames mix only
through temporal convolutions inside ResBlocks. With `config.temporal_sr` the
same network is the temporal super-resolution stage (cond["lowres"]).
"""
import math

import flax.linen as nn
import jax
import jax.numpy as jnp

from unipi_jax.models import blocks, conditioning, layers
from unipi_jax.models.configs import UNetConfig


class UNet3D(nn.Module):
  """Video U-Net; see the module docstring.

  Attributes:
    config: sizes and conditioning flags (`UNetConfig`).
  """
  config: UNetConfig

  @nn.compact
  def __call__(self, z_t, logsnr, cond, *, train=False):
    cfg = self.config
    conditioning.validate_inputs(cfg, z_t, logsnr, cond)
    dt = cfg.compute_dtype
    emb = self._embedding(logsnr, cond["text"], cond["text_mask"])
    ctx = conditioning.condition_channels(cfg, cond, z_t.shape[1])
    x = z_t if ctx is None else jnp.concatenate([z_t, ctx.astype(z_t.dtype)], axis=-1)
    h = layers.SpatialConv(cfg.base_channels, dtype=dt, name="conv_in")(x)
    text, mask = cond["text"], cond["text_mask"]
    h, skips = self._down(h, emb, text, mask, train)
    h = self._middle(h, emb, text, mask, train)
    h = self._up(h, skips, emb, text, mask, train)
    h = jax.nn.silu(layers.group_norm(h, cfg.num_groups, name="norm_out")).astype(dt)
    out = layers.SpatialConv(cfg.out_channels, dtype=dt, zero_init=True, name="conv_out")(h)
    return out.astype(jnp.float32)

  def _embedding(self, logsnr, text, mask):
    cfg = self.config
    e = layers.fourier_logsnr_embedding(logsnr, cfg.base_channels)
    e = nn.Dense(cfg.cond_dim, name="logsnr_dense0")(e)
    e = nn.Dense(cfg.cond_dim, name="logsnr_dense1")(jax.nn.silu(e))
    pooled = layers.masked_mean(text, mask)
    return e + nn.Dense(cfg.cond_dim, name="text_pool_dense")(pooled)

  def _res(self, features, train, name):
    cfg = self.config
    cls = nn.remat(blocks.ResBlock) if cfg.remat else blocks.ResBlock
    return cls(features, num_groups=cfg.num_groups, temporal_kernel=cfg.temporal_kernel,
               dropout=cfg.dropout, deterministic=not train, dtype=cfg.compute_dtype,
               name=name)

  def _attn(self, h, text, mask, name):
    cfg = self.config
    if h.shape[2] not in cfg.attention_heights:
      return h
    return blocks.AttentionBlock(cfg.head_dim, cfg.num_groups, cfg.compute_dtype,
                                 cfg.attention_impl, name=name)(h, text, mask)

  def _down(self, h, emb, text, mask, train):
    cfg = self.config
    skips = [h]
    for level, ch in enumerate(cfg.level_channels()):
      for i in range(cfg.num_res_blocks):
        h = self._res(ch, train, f"down{level}_res{i}")(h, emb)
        h = self._attn(h, text, mask, f"down{level}_attn{i}")
        skips.append(h)
      if level < len(cfg.channel_mult) - 1:
        h = layers.Downsample(ch, cfg.compute_dtype, name=f"down{level}_downsample")(h)
        skips.append(h)
    return h, skips

  def _middle(self, h, emb, text, mask, train):
    cfg = self.config
    ch = cfg.level_channels()[-1]
    h = self._res(ch, train, "mid_res0")(h, emb)
    if cfg.middle_attention:
      h = blocks.AttentionBlock(cfg.head_dim, cfg.num_groups, cfg.compute_dtype,
                                cfg.attention_impl, name="mid_attn")(h, text, mask)
    return self._res(ch, train, "mid_res1")(h, emb)

  def _up(self, h, skips, emb, text, mask, train):
    cfg = self.config
    chans = cfg.level_channels()
    for level in reversed(range(len(chans))):
      for i in range(cfg.num_res_blocks + 1):
        h = jnp.concatenate([h, skips.pop().astype(h.dtype)], axis=-1)
        h = self._res(chans[level], train, f"up{level}_res{i}")(h, emb)
        h = self._attn(h, text, mask, f"up{level}_attn{i}")
      if level > 0:
        h = layers.Upsample(chans[level], cfg.compute_dtype, name=f"up{level}_upsample")(h)
    return h


def dummy_inputs(cfg: UNetConfig, batch=1, frames=10, height=48, width=64, text_len=16,
                 text_dim=512, dtype=jnp.float32):
  """Zero inputs of the right shapes, (z_t, logsnr, cond), for init and benchmarks."""
  c = cfg.out_channels
  cond = {"text": jnp.zeros((batch, text_len, text_dim), dtype),
          "text_mask": jnp.ones((batch, text_len), bool),
          "first_frame": jnp.zeros((batch, height, width, cfg.frame_channels), dtype)}
  if cfg.temporal_sr:
    cond["lowres"] = jnp.zeros((batch, frames // 2, height, width, c), dtype)
  return jnp.zeros((batch, frames, height, width, c), dtype), jnp.zeros((batch,)), cond


def init_unet(cfg: UNetConfig, rng, **shape_kwargs):
  """Float32 params of `UNet3D(cfg)` for inputs shaped by `dummy_inputs(**shape_kwargs)`."""
  z, logsnr, cond = dummy_inputs(cfg, **shape_kwargs)
  return UNet3D(cfg).init(rng, z, logsnr, cond)["params"]


def count_params(params):
  """Total number of scalars in a params pytree (arrays or ShapeDtypeStructs)."""
  return int(sum(math.prod(p.shape) for p in jax.tree.leaves(params)))


def param_count(cfg: UNetConfig, **shape_kwargs):
  """Parameter count of `UNet3D(cfg)` without allocating (jax.eval_shape)."""
  shapes = jax.eval_shape(lambda: init_unet(cfg, jax.random.key(0), **shape_kwargs))
  return count_params(shapes)
