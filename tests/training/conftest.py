"""Training-test helpers: small stand-in networks and synthetic episodes (fixture `helpers`)."""
import types

import flax.linen as nn
import jax.numpy as jnp
import numpy as np
import pytest

from experiments.configs import idm as idm_config
from experiments.configs import planner as planner_config


class MLPDenoiser(nn.Module):
  """Per-pixel MLP over [z_t, first frame, pooled text, logsnr]; UNet3D's call signature.

  `nan_output=True` keeps the parameters but returns NaN (for the NaN-guard test).
  """
  width: int = 16
  nan_output: bool = False

  @nn.compact
  def __call__(self, z_t, logsnr, cond, *, train=False):
    b, t, h, w, c = z_t.shape
    text = jnp.sum(cond["text"], axis=1)                               # [B, D]
    ctx = [jnp.broadcast_to(cond["first_frame"][:, None], z_t.shape),
           jnp.broadcast_to(nn.Dense(4)(text)[:, None, None, None], (b, t, h, w, 4)),
           jnp.broadcast_to(logsnr[:, None, None, None, None] / 20.0, (b, t, h, w, 1))]
    if "lowres" in cond:
      lo = jnp.repeat(cond["lowres"], t // cond["lowres"].shape[1], axis=1)
      ctx.append(lo)
    x = jnp.concatenate([z_t] + ctx, axis=-1)
    x = nn.Dropout(0.1, deterministic=not train)(nn.gelu(nn.Dense(self.width)(x)))
    out = nn.Dense(c)(x)
    return out * jnp.nan if self.nan_output else out


class Embedder(nn.Module):
  """Token embedding as a text encoder: (ids, mask) -> [N, L, D]."""
  vocab: int = 64
  dim: int = 8

  @nn.compact
  def __call__(self, ids, mask):
    return nn.Embed(self.vocab, self.dim)(ids) * mask[..., None]


class PairMLP(nn.Module):
  """Frame pair [B, 2, H, W, C] -> action [B, 7]."""

  @nn.compact
  def __call__(self, frames):
    x = jnp.mean(nn.relu(nn.Dense(16)(jnp.concatenate([frames[:, 0], frames[:, 1]], -1))),
                 axis=(1, 2))
    return nn.Dense(7)(x)


def episodes(num=12, length=8, size=8, seed=0):
  """Random uint8 frames [E, T+1, size, size, 3], actions [E, T, 7], instructions."""
  r = np.random.default_rng(seed)
  words = ["put a red block in the box", "put a blue block left of a red block",
           "put a green block in the box"]
  return {"frames": r.integers(0, 256, (num, length + 1, size, size, 3), dtype=np.uint8),
          "actions": r.normal(size=(num, length, 7)).astype(np.float32),
          "instruction": np.array([words[i % 3] for i in range(num)])}


def planner_cfg(**train):
  c = planner_config.get_config("tiny")
  c.video.num_frames, c.video.stride = 4, 2
  c.train.update(train)
  return c


def idm_cfg(**train):
  c = idm_config.get_config("tiny")
  c.idm.action_space = "joints_raw"   # the raw 7-D action, what PairMLP outputs
  c.train.update(train)
  return c


@pytest.fixture
def helpers():
  """The helpers above as one namespace."""
  return types.SimpleNamespace(MLPDenoiser=MLPDenoiser, Embedder=Embedder, PairMLP=PairMLP,
                               episodes=episodes, planner_cfg=planner_cfg, idm_cfg=idm_cfg)
