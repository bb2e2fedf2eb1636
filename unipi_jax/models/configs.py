"""Model configurations: `UNetConfig`, `IDMConfig` and the named configs.

Sizes follow Appendix A.1 of the paper for "paper"; the others are scaled
down for one GPU ("gpu"), small CPU experiments ("small") and tests ("tiny").

Attention resolutions are given as feature-map *heights*. With 48x64 videos
and channel multipliers (1, 2, 4) the U-Net levels have heights 48, 24 and 12
(widths 64, 32, 16). The paper's list [6, 12, 24] was written for the sizes of
its source architecture; at 48x64 the heights 12 and 24 exist (plus the
middle block at 12), 6 does not and is kept only so that "paper" spells the
published numbers.
"""
import dataclasses

import jax.numpy as jnp

FRAME_CONDITIONS = ("none", "first_only", "tiled")
LOWRES_UPSAMPLE = ("repeat", "linear")
DTYPES = {"float32": jnp.float32, "bfloat16": jnp.bfloat16, "float16": jnp.float16}
ATTENTION_IMPLS = (None, "xla", "cudnn")
IDM_HEADS = ("mean_pool", "spatial_softmax", "flatten")


@dataclasses.dataclass(frozen=True)
class UNetConfig:
  """Video U-Net sizes and conditioning options (static, hashable).

  Attributes:
    out_channels: channels of the video (3 for RGB); the low-resolution video
      must have the same number of channels.
    cond_channels: channels of the first frame; None: out_channels. The
      state-based diffusion baseline diffuses actions replicated over the pixels
      (out_channels = the action size) from an RGB first frame (3).
    base_channels: channels of the first level.
    channel_mult: per-level multipliers of `base_channels`; each level after
      the first halves height and width.
    num_res_blocks: residual blocks per level on the way down (one more per
      level on the way up, as in DDPM).
    attention_heights: feature-map heights at which spatial self-attention and
      text cross-attention follow each residual block.
    head_dim: channels per attention head.
    cond_dim: width of the log-SNR + pooled-text conditioning vector.
    num_groups: GroupNorm groups (every level's channels must divide by it).
    temporal_kernel: kernel size of the temporal 1-D convolutions.
    dropout: dropout rate inside residual blocks (active only with train=True).
    frame_condition: Table 3 row: "none" (no first-frame input), "first_only"
      (the observed frame at frame 0, zeros at the others) or "tiled" (the
      observed frame at every frame, the paper's frame consistency).
    temporal_sr: if True the model is the temporal super-resolution stage and
      also takes `cond["lowres"]`, upsampled in time and concatenated.
    lowres_upsample: "repeat" or "linear" (temporal interpolation of lowres).
    middle_attention: attention in the middle block.
    dtype: compute dtype name ("bfloat16" or "float32"); params are float32
      and GroupNorm runs in float32 either way.
    remat: rematerialise residual blocks in the backward pass (saves memory).
    attention_impl: implementation for spatial self-attention passed to
      `jax.nn.dot_product_attention` (None = XLA, "cudnn" = flash attention).
  """
  out_channels: int = 3
  cond_channels: int | None = None
  base_channels: int = 128
  channel_mult: tuple[int, ...] = (1, 2, 4)
  num_res_blocks: int = 2
  attention_heights: tuple[int, ...] = (12, 24)
  head_dim: int = 64
  cond_dim: int = 512
  num_groups: int = 32
  temporal_kernel: int = 3
  dropout: float = 0.0
  frame_condition: str = "tiled"
  temporal_sr: bool = False
  lowres_upsample: str = "repeat"
  middle_attention: bool = True
  dtype: str = "bfloat16"
  remat: bool = False
  attention_impl: str | None = None

  def __post_init__(self):
    object.__setattr__(self, "channel_mult", tuple(self.channel_mult))
    object.__setattr__(self, "attention_heights", tuple(self.attention_heights))
    self.validate()

  @property
  def compute_dtype(self):
    return DTYPES[self.dtype]

  @property
  def frame_channels(self):
    """Channels of the first-frame condition."""
    return self.out_channels if self.cond_channels is None else self.cond_channels

  def level_channels(self):
    return tuple(self.base_channels * m for m in self.channel_mult)

  def validate(self):
    """Raises ValueError naming the bad field and what was expected."""
    _check(self.frame_condition in FRAME_CONDITIONS,
           f"frame_condition={self.frame_condition!r}, expected one of {FRAME_CONDITIONS}")
    _check(self.lowres_upsample in LOWRES_UPSAMPLE,
           f"lowres_upsample={self.lowres_upsample!r}, expected one of {LOWRES_UPSAMPLE}")
    _check(self.dtype in DTYPES, f"dtype={self.dtype!r}, expected one of {tuple(DTYPES)}")
    _check(self.attention_impl in ATTENTION_IMPLS,
           f"attention_impl={self.attention_impl!r}, expected one of {ATTENTION_IMPLS}")
    _check(len(self.channel_mult) >= 1 and all(m >= 1 for m in self.channel_mult),
           f"channel_mult={self.channel_mult}, expected positive integers")
    _check(self.cond_channels is None or self.cond_channels >= 1,
           f"cond_channels={self.cond_channels}, expected None or >= 1")
    _check(self.num_res_blocks >= 1, f"num_res_blocks={self.num_res_blocks}, expected >= 1")
    _check(self.temporal_kernel % 2 == 1,
           f"temporal_kernel={self.temporal_kernel}, expected an odd size")
    _check(0.0 <= self.dropout < 1.0, f"dropout={self.dropout}, expected in [0, 1)")
    for ch in self.level_channels():
      _check(ch % self.num_groups == 0,
             f"level channels {ch} not divisible by num_groups={self.num_groups}")
      _check(ch % self.head_dim == 0,
             f"level channels {ch} not divisible by head_dim={self.head_dim}")


@dataclasses.dataclass(frozen=True)
class IDMConfig:
  """Inverse-dynamics network sizes (Appendix A.2).

  Attributes:
    in_channels: channels of one frame (3 for RGB).
    features: channels of the 3x3 convolutions (A.2 does not give it).
    num_res_layers: residual 3x3 convolution layers after the first conv.
    mlp_hidden: hidden width of the output MLP (A.2: 128).
    action_dim: output size (A.2: 7 = 6 joint targets + contact).
    coord_channels: append normalised (y, x) coordinates to the input so that
      mean-pooled features can still tell where the arm is.
    num_groups: GroupNorm groups in the residual layers.
    dtype: compute dtype name; params are float32.
    head: how the feature map becomes a vector before the MLP (one of IDM_HEADS):
      "mean_pool" (A.2: mean over all pixels, position is lost),
      "spatial_softmax" (Levine et al. 2016: `keypoints` 1x1-conv channels, each
      a softmax over the pixels, give their expected (y, x) image coordinates;
      the mean-pooled features are appended), or
      "flatten" (`downsample` stride-2 3x3 convolutions to `flatten_features`
      channels, then the whole map flattened).
    keypoints: spatial-softmax keypoints.
    downsample: stride-2 convolutions of the "flatten" head.
    flatten_features: channels of the "flatten" head's last map.
  """
  in_channels: int = 3
  features: int = 128
  num_res_layers: int = 3
  mlp_hidden: int = 128
  action_dim: int = 7
  coord_channels: bool = True
  num_groups: int = 8
  dtype: str = "float32"
  head: str = "mean_pool"
  keypoints: int = 32
  downsample: int = 3
  flatten_features: int = 32

  def __post_init__(self):
    _check(self.dtype in DTYPES, f"dtype={self.dtype!r}, expected one of {tuple(DTYPES)}")
    _check(self.head in IDM_HEADS, f"head={self.head!r}, expected one of {IDM_HEADS}")
    for name in ("keypoints", "flatten_features", "action_dim"):
      _check(getattr(self, name) >= 1, f"{name}={getattr(self, name)!r}, expected >= 1")
    _check(self.downsample >= 0, f"downsample={self.downsample!r}, expected >= 0")
    _check(self.features % self.num_groups == 0,
           f"features={self.features} not divisible by num_groups={self.num_groups}")

  @property
  def compute_dtype(self):
    return DTYPES[self.dtype]


def _check(ok, message):
  if not ok:
    raise ValueError(message)


UNET_CONFIGS = {
    # Appendix A.1: 3 res blocks, 512 base channels, [1, 2, 4], attention
    # [6, 12, 24], head dim 64, conditioning dim 1024.
    "paper": UNetConfig(base_channels=512, channel_mult=(1, 2, 4), num_res_blocks=3,
                        attention_heights=(6, 12, 24), head_dim=64, cond_dim=1024),
    # One H100: 10x48x64 videos, trainable in minutes.
    "gpu": UNetConfig(base_channels=128, channel_mult=(1, 2, 4), num_res_blocks=2,
                      attention_heights=(12, 24), head_dim=64, cond_dim=512),
    "small": UNetConfig(base_channels=64, channel_mult=(1, 2, 4), num_res_blocks=1,
                        attention_heights=(12,), head_dim=64, cond_dim=256),
    # The temporal SR of the shipped weights (interpolating between given frames needs
    # less capacity than planning; keeps planner + TSR + IDM under 48 MB in bf16).
    "compact": UNetConfig(base_channels=32, channel_mult=(1, 2, 4), num_res_blocks=1,
                          attention_heights=(12,), head_dim=32, cond_dim=128, num_groups=8),
    # CPU tests: videos of 8x8 (levels 8, 4).
    "tiny": UNetConfig(base_channels=16, channel_mult=(1, 2), num_res_blocks=1,
                       attention_heights=(4,), head_dim=8, cond_dim=32, num_groups=4,
                       dtype="float32"),
}
UNET_CONFIGS.update({
    f"{name}_tsr": dataclasses.replace(cfg, temporal_sr=True)
    for name, cfg in list(UNET_CONFIGS.items())})

IDM_CONFIGS = {
    "paper": IDMConfig(features=128),
    "gpu": IDMConfig(features=128),
    "small": IDMConfig(features=64),
    "tiny": IDMConfig(features=16, mlp_hidden=32, num_groups=4),
}


def get_unet_config(name, **overrides):
  """Named `UNetConfig` with field overrides; ValueError on unknown names."""
  return _get(UNET_CONFIGS, "UNet", name, overrides)


def get_idm_config(name, **overrides):
  """Named `IDMConfig` with field overrides; ValueError on unknown names."""
  return _get(IDM_CONFIGS, "IDM", name, overrides)


def _get(table, kind, name, overrides):
  if name not in table:
    raise ValueError(f"unknown {kind} config {name!r}, expected one of {sorted(table)}")
  cfg = table[name]
  fields = {f.name for f in dataclasses.fields(cfg)}
  bad = sorted(set(overrides) - fields)
  if bad:
    raise ValueError(f"unknown {kind} config fields {bad}, expected some of {sorted(fields)}")
  return dataclasses.replace(cfg, **overrides)
