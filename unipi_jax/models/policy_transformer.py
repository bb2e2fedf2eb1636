"""The transformer behaviour-cloning baselines of Table 1 (paper Appendix B).

One network serves three baselines, told apart by its inputs and its horizon:

  * State + Transformer BC: a context of arm joint states -> the next action.
  * Image + Transformer BC: a context of frames -> the next action.
  * Image + TT (Trajectory-Transformer style): a context of frames -> the next
    `horizon` actions at once.

Architecture as the appendix gives it: the transformer of the 10M model of
Multi-Game Decision Transformers (4 layers, 8 heads, width 512); images go
through a 3x3 convolution and 4 residual 3x3 convolution layers, then (one token
per frame) strided convolutions and a dense projection of the flattened map, so
the token keeps where things are; the context is 4 observations 4 control steps
apart (like UniPi's inverse dynamics). The instruction enters as the text
encoder's token embeddings, projected to the width, before the observation
tokens. The actions are read off the last observation token.

Input convention: `obs` float[B, C, H, W, 3] in [-1, 1] (image) or float[B, C, S]
(state), oldest first; `text` float[B, L, D] with `text_mask` bool[B, L].
Output float32[B, horizon, action_dim] in the run's action space (normalised
targets and a suction logit, `planning.actions`).
"""
import dataclasses

import flax.linen as nn
import jax
import jax.numpy as jnp

from unipi_jax.models.configs import DTYPES

OBSERVATIONS = ("image", "state")


def _check(ok, message):
  if not ok:
    raise ValueError(message)


@dataclasses.dataclass(frozen=True)
class PolicyTransformerConfig:
  """Sizes of `PolicyTransformer` (static, hashable).

  Attributes:
    observation: "image" (frames) or "state" (arm joint angles).
    context: observations per prediction (appendix: 4).
    horizon: actions predicted at once (BC: 1; TT: 8).
    action_dim: size of one action.
    width: transformer width (appendix: 512).
    num_layers: transformer layers (appendix: 4).
    num_heads: attention heads (appendix: 8).
    mlp_ratio: MLP hidden width / width.
    conv_features: channels of the image encoder's residual convolutions.
    conv_layers: residual 3x3 convolution layers of the image encoder (appendix: 4).
    downsample: stride-2 convolutions before the image token's projection.
    token_features: channels of the map that is flattened into a frame token.
    num_groups: GroupNorm groups of the image encoder.
    dropout: dropout rate in the transformer (train=True only).
    dtype: compute dtype name; params are float32.
  """
  observation: str = "image"
  context: int = 4
  horizon: int = 1
  action_dim: int = 4
  width: int = 512
  num_layers: int = 4
  num_heads: int = 8
  mlp_ratio: int = 4
  conv_features: int = 64
  conv_layers: int = 4
  downsample: int = 3
  token_features: int = 32
  num_groups: int = 8
  dropout: float = 0.0
  dtype: str = "float32"

  def __post_init__(self):
    _check(self.observation in OBSERVATIONS,
           f"observation={self.observation!r}, expected one of {OBSERVATIONS}")
    _check(self.dtype in DTYPES, f"dtype={self.dtype!r}, expected one of {tuple(DTYPES)}")
    for name in ("context", "horizon", "action_dim", "width", "num_layers", "num_heads",
                 "mlp_ratio", "conv_features", "token_features"):
      _check(getattr(self, name) >= 1, f"{name}={getattr(self, name)!r}, expected >= 1")
    _check(self.width % self.num_heads == 0,
           f"width={self.width} not divisible by num_heads={self.num_heads}")
    _check(self.conv_features % self.num_groups == 0,
           f"conv_features={self.conv_features} not divisible by num_groups={self.num_groups}")
    _check(0.0 <= self.dropout < 1.0, f"dropout={self.dropout}, expected in [0, 1)")

  @property
  def compute_dtype(self):
    return DTYPES[self.dtype]


POLICY_CONFIGS = {
    # Appendix B: the 10M transformer (4 layers, 8 heads, 512 wide).
    "paper": PolicyTransformerConfig(),
    "gpu": PolicyTransformerConfig(),
    "tiny": PolicyTransformerConfig(width=32, num_layers=1, num_heads=2, conv_features=8,
                                    conv_layers=1, downsample=1, token_features=4,
                                    num_groups=4),
}


def get_policy_config(name, **overrides):
  """Named `PolicyTransformerConfig` with field overrides; ValueError on unknown names."""
  if name not in POLICY_CONFIGS:
    raise ValueError(f"unknown policy transformer config {name!r}, expected one of "
                     f"{sorted(POLICY_CONFIGS)}")
  fields = {f.name for f in dataclasses.fields(PolicyTransformerConfig)}
  bad = sorted(set(overrides) - fields)
  if bad:
    raise ValueError(f"unknown policy transformer config fields {bad}, expected some of "
                     f"{sorted(fields)}")
  return dataclasses.replace(POLICY_CONFIGS[name], **overrides)


class FrameEncoder(nn.Module):
  """One frame [N, H, W, C] -> one token float[N, width] (see the module docstring)."""
  config: PolicyTransformerConfig

  @nn.compact
  def __call__(self, x):
    cfg, dt = self.config, self.config.compute_dtype
    x = nn.Conv(cfg.conv_features, (3, 3), padding="SAME", dtype=dt, name="conv_in")(x.astype(dt))
    for i in range(cfg.conv_layers):
      y = nn.GroupNorm(cfg.num_groups, dtype=jnp.float32, name=f"norm{i}")(x.astype(jnp.float32))
      y = nn.Conv(cfg.conv_features, (3, 3), padding="SAME", dtype=dt, name=f"res{i}")(
          jax.nn.silu(y).astype(dt))
      x = x + y
    for i in range(cfg.downsample):
      ch = cfg.token_features if i == cfg.downsample - 1 else cfg.conv_features
      x = nn.Conv(ch, (3, 3), strides=(2, 2), padding="SAME", dtype=dt, name=f"down{i}")(
          jax.nn.silu(x).astype(dt))
    if not cfg.downsample:
      x = nn.Conv(cfg.token_features, (1, 1), dtype=dt, name="down_proj")(x)
    x = x.reshape(x.shape[0], -1).astype(jnp.float32)
    return nn.Dense(cfg.width, name="token")(jax.nn.silu(x))


class Block(nn.Module):
  """Pre-LayerNorm transformer block (self-attention over all tokens, then MLP)."""
  config: PolicyTransformerConfig

  @nn.compact
  def __call__(self, x, mask, train):
    cfg, dt = self.config, self.config.compute_dtype
    drop = lambda h: nn.Dropout(cfg.dropout, deterministic=not train)(h)
    h = nn.LayerNorm(dtype=jnp.float32, name="ln_attn")(x)
    h = nn.MultiHeadDotProductAttention(num_heads=cfg.num_heads, dtype=dt, name="attn")(
        h, h, mask=mask[:, None, None, :])
    x = x + drop(h.astype(jnp.float32))
    h = nn.LayerNorm(dtype=jnp.float32, name="ln_mlp")(x)
    h = nn.Dense(cfg.width * cfg.mlp_ratio, dtype=dt, name="mlp_in")(h)
    h = nn.Dense(cfg.width, dtype=dt, name="mlp_out")(jax.nn.gelu(h))
    return x + drop(h.astype(jnp.float32))


class PolicyTransformer(nn.Module):
  """(observation context, text) -> the next `horizon` actions; see the module docstring.

  Attributes:
    config: sizes (`PolicyTransformerConfig`).
    text_encoder: `text_encoder(ids, mask) -> [B, L, D]` trained jointly, or None
      when the condition carries embeddings (frozen encoder, cached).
  """
  config: PolicyTransformerConfig
  text_encoder: nn.Module = None

  @nn.compact
  def __call__(self, obs, cond, *, train: bool = False):
    cfg = self.config
    validate_obs(cfg, obs)
    mask = cond["text_mask"].astype(bool)
    if "text_ids" in cond:
      if self.text_encoder is None:
        raise ValueError("cond has 'text_ids' but the policy has no text encoder; "
                         "pass cached embeddings as cond['text'] instead")
      text = self.text_encoder(cond["text_ids"], mask)
    else:
      text = cond["text"]
    b, c = obs.shape[:2]
    if cfg.observation == "image":
      tokens = FrameEncoder(cfg, name="frame_encoder")(obs.reshape(b * c, *obs.shape[2:]))
    else:
      tokens = nn.Dense(cfg.width, name="state_in")(obs.reshape(b * c, -1).astype(jnp.float32))
    tokens = tokens.reshape(b, c, cfg.width)
    text = nn.Dense(cfg.width, name="text_in")(text.astype(jnp.float32))
    text = text * mask[..., None]
    x = jnp.concatenate([text, tokens], axis=1)
    pos = self.param("pos_embed", nn.initializers.normal(0.02), (x.shape[1], cfg.width))
    kind = self.param("type_embed", nn.initializers.normal(0.02), (2, cfg.width))
    is_obs = (jnp.arange(x.shape[1]) >= text.shape[1]).astype(jnp.int32)
    x = x + pos[None] + kind[is_obs][None]
    attend = jnp.concatenate([mask, jnp.ones((b, c), bool)], axis=1)
    for i in range(cfg.num_layers):
      x = Block(cfg, name=f"block{i}")(x, attend, train)
    x = nn.LayerNorm(dtype=jnp.float32, name="ln_out")(x[:, -1])
    out = nn.Dense(cfg.horizon * cfg.action_dim, kernel_init=nn.initializers.zeros,
                   name="head")(x)
    return out.reshape(b, cfg.horizon, cfg.action_dim)


def validate_obs(cfg: PolicyTransformerConfig, obs):
  """Raises ValueError unless `obs` is [B, context, H, W, C] (image) or [B, context, S] (state)."""
  want = 5 if cfg.observation == "image" else 3
  if obs.ndim != want or obs.shape[1] != cfg.context:
    layout = "[B, context, H, W, C]" if cfg.observation == "image" else "[B, context, S]"
    raise ValueError(f"obs shape {obs.shape}; expected {layout} with context={cfg.context} "
                     f"for observation={cfg.observation!r}")
