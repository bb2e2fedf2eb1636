"""Inverse dynamics (Appendix A.2): a pair of consecutive frames -> the 7-D control.

Input convention: `frames` float[..., 2, H, W, C] in [-1, 1], the pair
(x_t, x_{t+1}); output float32[..., 7], the action a_t = (6 target joint
angles, contact) that takes the scene from frame t to frame t+1. A pair is
used rather than one frame because the action is a *target*: one image shows
where the arm is, not where it goes next, while two consecutive frames
determine it (the joint controller reaches the target within a control step).
The two frames are concatenated channel-wise.

Architecture as in A.2: a 3x3 convolution, 3 residual 3x3 convolution layers,
mean-pooling over all pixels, and an MLP of (128, 7). Two additions, both
documented in `IDMConfig`: normalised (y, x) coordinate channels on the input
(mean-pooling discards position, which the joint angles depend on) and
GroupNorm inside the residual layers.

The output size and meaning depend on the run's action space
(`planning.actions`): "joints_raw" is the paper's raw 7-D action (contact
regressed with MSE, on when > 0.5, `contact_on`); "joints" and "tip" output a
normalised joint / tool-tip target and a suction logit (`ActionSpace.decode`).

Heads (`IDMConfig.head`): "mean_pool" is A.2's; "spatial_softmax" and
"flatten" keep where things are in the image (see `IDMConfig`).
"""
import flax.linen as nn
import jax
import jax.numpy as jnp

from unipi_jax.models.configs import IDMConfig


class InverseDynamics(nn.Module):
  """Frame pair -> action; see the module docstring.

  Attributes:
    config: sizes (`IDMConfig`).
  """
  config: IDMConfig

  @nn.compact
  def __call__(self, frames):
    cfg = self.config
    validate_frames(cfg, frames)
    lead = frames.shape[:-4]
    _, h, w, c = frames.shape[-4:]
    x = jnp.moveaxis(frames.reshape(-1, 2, h, w, c), 1, 3).reshape(-1, h, w, 2 * c)
    if cfg.coord_channels:
      x = jnp.concatenate([x, _coords(x.shape[0], h, w, x.dtype)], axis=-1)
    dt = cfg.compute_dtype
    x = nn.Conv(cfg.features, (3, 3), padding="SAME", dtype=dt, name="conv_in")(x.astype(dt))
    for i in range(cfg.num_res_layers):
      y = nn.GroupNorm(cfg.num_groups, dtype=jnp.float32, name=f"norm{i}")(x.astype(jnp.float32))
      y = nn.Conv(cfg.features, (3, 3), padding="SAME", dtype=dt, name=f"res{i}")(
          jax.nn.silu(y).astype(dt))
      x = x + y
    x = _head(cfg, x)
    x = jax.nn.silu(nn.Dense(cfg.mlp_hidden, name="mlp_hidden")(x))
    out = nn.Dense(cfg.action_dim, name="mlp_out")(x)
    return out.reshape(*lead, cfg.action_dim)


def _head(cfg: IDMConfig, x):
  """Feature map [N, H, W, F] -> float32[N, D] (see `IDMConfig.head`)."""
  pooled = jnp.mean(x.astype(jnp.float32), axis=(1, 2))
  if cfg.head == "mean_pool":
    return pooled
  if cfg.head == "spatial_softmax":
    n, h, w, _ = x.shape
    logits = nn.Conv(cfg.keypoints, (1, 1), dtype=jnp.float32, name="keypoint_logits")(
        jax.nn.silu(x.astype(jnp.float32)))
    attn = jax.nn.softmax(logits.reshape(n, h * w, cfg.keypoints), axis=1)   # [N, HW, K]
    grid = _coords(1, h, w, jnp.float32).reshape(h * w, 2)                   # (y, x) in [-1, 1]
    points = jnp.einsum("npk,pc->nkc", attn, grid).reshape(n, 2 * cfg.keypoints)
    return jnp.concatenate([points, pooled], axis=-1)
  dt = cfg.compute_dtype
  for i in range(cfg.downsample):
    ch = cfg.flatten_features if i == cfg.downsample - 1 else cfg.features
    x = nn.Conv(ch, (3, 3), strides=(2, 2), padding="SAME", dtype=dt, name=f"down{i}")(
        jax.nn.silu(x).astype(dt))
  if not cfg.downsample:
    x = nn.Conv(cfg.flatten_features, (1, 1), dtype=dt, name="down_proj")(x.astype(dt))
  return x.astype(jnp.float32).reshape(x.shape[0], -1)


def _coords(n, h, w, dtype):
  ys = jnp.linspace(-1.0, 1.0, h, dtype=dtype)
  xs = jnp.linspace(-1.0, 1.0, w, dtype=dtype)
  grid = jnp.stack(jnp.meshgrid(ys, xs, indexing="ij"), axis=-1)
  return jnp.broadcast_to(grid, (n, h, w, 2))


def validate_frames(cfg: IDMConfig, frames):
  """Raises ValueError unless frames is [..., 2, H, W, in_channels]."""
  if frames.ndim < 5 or frames.shape[-4] != 2 or frames.shape[-1] != cfg.in_channels:
    raise ValueError(f"frames shape {frames.shape}, expected [B, 2, H, W, "
                     f"{cfg.in_channels}] (a pair of consecutive frames)")


def frame_pairs(video):
  """Consecutive pairs of a video [..., T+1, H, W, C] -> [..., T, 2, H, W, C]."""
  if video.ndim < 4 or video.shape[-4] < 2:
    raise ValueError(f"video shape {video.shape}, expected [..., T+1 >= 2, H, W, C]")
  return jnp.stack([video[..., :-1, :, :, :], video[..., 1:, :, :, :]], axis=-4)


def contact_on(action):
  """Suction command of an action [..., 7]: its contact value > 0.5."""
  return action[..., 6] > 0.5


def init_idm(cfg: IDMConfig, rng, height=48, width=64):
  """Float32 params of `InverseDynamics(cfg)` for frames of the given size."""
  frames = jnp.zeros((1, 2, height, width, cfg.in_channels))
  return InverseDynamics(cfg).init(rng, frames)["params"]
