"""Transformer BC / TT baseline network: shapes, input checks, what it attends to, sizes."""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from unipi_jax.models import policy_transformer as pt
from unipi_jax.models.configs import get_unet_config
from unipi_jax.models.unet3d import UNet3D, dummy_inputs

TINY = pt.get_policy_config("tiny")


def _cond(b=2, length=5, dim=6, seed=0):
  text = jax.random.normal(jax.random.key(seed), (b, length, dim))
  mask = jnp.arange(length)[None] < jnp.array([3, 5])[:b, None]
  return {"text": text, "text_mask": mask}


def _init(cfg, obs, cond, seed=0):
  model = pt.PolicyTransformer(cfg)
  return model, model.init(jax.random.key(seed), obs, cond)["params"]


@pytest.mark.parametrize("observation,horizon", [("image", 1), ("image", 8), ("state", 1)])
def test_output_shape(observation, horizon):
  cfg = dataclasses.replace(TINY, observation=observation, horizon=horizon)
  obs = (jnp.zeros((2, 4, 8, 8, 3)) if observation == "image" else jnp.zeros((2, 4, 6)))
  model, params = _init(cfg, obs, _cond())
  out = model.apply({"params": params}, obs, _cond())
  assert out.shape == (2, horizon, 4) and out.dtype == jnp.float32


def test_padding_tokens_are_ignored_and_observations_matter():
  cfg = dataclasses.replace(TINY, observation="state")
  obs = jax.random.normal(jax.random.key(1), (2, 4, 6))
  cond = _cond()
  model, params = _init(cfg, obs, cond)
  # a non-zero head, so that the output depends on the inputs
  params = jax.tree.map(lambda p: p, params)
  params["head"]["kernel"] = jax.random.normal(jax.random.key(2), params["head"]["kernel"].shape)
  base = model.apply({"params": params}, obs, cond)
  # episode 0 has 3 real tokens: changing its padded tokens 3..4 changes nothing
  other = dict(cond, text=cond["text"].at[0, 3:].set(100.0))
  np.testing.assert_allclose(model.apply({"params": params}, obs, other)[0], base[0], atol=1e-5)
  # the oldest observation of the context is seen
  moved = obs.at[:, 0].add(1.0)
  assert np.abs(np.asarray(model.apply({"params": params}, moved, cond) - base)).max() > 1e-4


def test_fits_a_tiny_batch():
  cfg = dataclasses.replace(TINY, horizon=2)
  obs = jax.random.uniform(jax.random.key(3), (4, 4, 8, 8, 3), minval=-1, maxval=1)
  cond = _cond(b=2)
  cond = jax.tree.map(lambda x: jnp.concatenate([x, x]), cond)
  target = jax.random.normal(jax.random.key(4), (4, 2, 4))
  model, params = _init(cfg, obs, cond)
  tx = optax.adam(3e-3)
  opt = tx.init(params)
  loss = lambda p: jnp.mean((model.apply({"params": p}, obs, cond) - target) ** 2)
  first = float(loss(params))
  step = jax.jit(lambda p, o: (lambda l, g: (optax.apply_updates(p, tx.update(g, o, p)[0]),
                                             tx.update(g, o, p)[1], l))(*jax.value_and_grad(loss)(p)))
  for _ in range(150):
    params, opt, _ = step(params, opt)
  assert float(loss(params)) < 0.1 * first


def test_bad_inputs_and_configs_raise():
  model, params = _init(TINY, jnp.zeros((1, 4, 8, 8, 3)), _cond(b=1))
  with pytest.raises(ValueError, match=r"context=4"):
    model.apply({"params": params}, jnp.zeros((1, 3, 8, 8, 3)), _cond(b=1))
  with pytest.raises(ValueError, match="observation='pixels'"):
    pt.get_policy_config("tiny", observation="pixels")
  with pytest.raises(ValueError, match="not divisible by num_heads"):
    pt.get_policy_config("tiny", width=30, num_heads=4)
  with pytest.raises(ValueError, match="unknown policy transformer config 'huge'"):
    pt.get_policy_config("huge")
  with pytest.raises(ValueError, match=r"fields \['depth'\]"):
    pt.get_policy_config("tiny", depth=3)
  with pytest.raises(ValueError, match="no text encoder"):
    model.apply({"params": params}, jnp.zeros((1, 4, 8, 8, 3)),
                {"text_ids": jnp.zeros((1, 5), jnp.int32), "text_mask": jnp.ones((1, 5), bool)})


def test_paper_size_is_the_10m_transformer():
  """Appendix B: 4 layers, 8 heads, width 512 (the 10M model of Multi-Game DT)."""
  cfg = pt.get_policy_config("paper")
  assert (cfg.num_layers, cfg.num_heads, cfg.width, cfg.context) == (4, 8, 512, 4)
  obs = jax.ShapeDtypeStruct((1, 4, 48, 64, 3), jnp.float32)
  cond = {"text": jax.ShapeDtypeStruct((1, 16, 256), jnp.float32),
          "text_mask": jax.ShapeDtypeStruct((1, 16), bool)}
  shapes = jax.eval_shape(lambda o, c: pt.PolicyTransformer(cfg).init(jax.random.key(0), o, c),
                          obs, cond)
  blocks = sum(int(np.prod(x.shape)) for k, v in shapes["params"].items() if k.startswith("block")
               for x in jax.tree.leaves(v))
  # 4 x (4 * 512^2 attention + 2 * 512 * 2048 MLP) weights, plus biases and norms
  assert 12.5e6 < blocks < 12.7e6


def test_unet_with_action_channels_and_rgb_first_frame():
  """The state-based diffusion baseline: actions (4 channels) from an RGB first frame."""
  cfg = get_unet_config("tiny", out_channels=4, cond_channels=3)
  z, logsnr, cond = dummy_inputs(cfg, frames=4, height=8, width=8, text_dim=8)
  assert z.shape[-1] == 4 and cond["first_frame"].shape[-1] == 3
  params = UNet3D(cfg).init(jax.random.key(0), z, logsnr, cond)["params"]
  assert UNet3D(cfg).apply({"params": params}, z, logsnr, cond).shape == z.shape
  with pytest.raises(ValueError, match=r"first_frame'\] shape \(1, 8, 8, 4\)"):
    UNet3D(cfg).apply({"params": params}, z, logsnr, dict(cond, first_frame=jnp.zeros((1, 8, 8, 4))))
  with pytest.raises(ValueError, match="cond_channels=0"):
    get_unet_config("tiny", cond_channels=0)
