"""Inverse dynamics: shapes, input checks, frame pairing, and that it can fit a tiny batch."""
import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from unipi_jax.models.random_params import random_params as make_random_params
from unipi_jax.models import configs, idm

CFG = configs.get_idm_config("tiny")


def test_shapes_with_leading_dims():
  model = idm.InverseDynamics(CFG)
  params = make_random_params(model, jnp.zeros((1, 2, 8, 8, 3)))
  frames = jnp.zeros((3, 2, 8, 8, 3))
  assert model.apply({"params": params}, frames).shape == (3, 7)
  video_pairs = jnp.zeros((2, 5, 2, 8, 8, 3))
  assert model.apply({"params": params}, video_pairs).shape == (2, 5, 7)


def test_bad_frames_raise():
  params = make_random_params(idm.InverseDynamics(CFG), jnp.zeros((1, 2, 8, 8, 3)))
  with pytest.raises(ValueError, match="a pair of consecutive frames"):
    idm.InverseDynamics(CFG).apply({"params": params}, jnp.zeros((3, 8, 8, 3)))


def test_frame_pairs_and_contact():
  video = jnp.arange(4.0).reshape(1, 4, 1, 1, 1)
  pairs = idm.frame_pairs(video)
  assert pairs.shape == (1, 3, 2, 1, 1, 1)
  np.testing.assert_array_equal(pairs[0, :, :, 0, 0, 0], [[0, 1], [1, 2], [2, 3]])
  act = jnp.zeros((2, 7)).at[0, 6].set(0.7).at[1, 6].set(0.4)
  np.testing.assert_array_equal(idm.contact_on(act), [True, False])


def test_pair_order_matters():
  params = make_random_params(idm.InverseDynamics(CFG), jnp.zeros((1, 2, 8, 8, 3)), seed=1)
  frames = jax.random.uniform(jax.random.key(2), (2, 2, 8, 8, 3), minval=-1, maxval=1)
  apply = jax.jit(lambda f: idm.InverseDynamics(CFG).apply({"params": params}, f))
  assert float(jnp.max(jnp.abs(apply(frames) - apply(frames[:, ::-1])))) > 1e-4


def test_overfits_tiny_batch():
  k1, k2, k3 = jax.random.split(jax.random.key(3), 3)
  frames = jax.random.uniform(k1, (8, 2, 8, 8, 3), minval=-1, maxval=1)
  targets = jax.random.uniform(k2, (8, 7), minval=-1, maxval=1)
  model = idm.InverseDynamics(CFG)
  params = make_random_params(model, frames, seed=3)
  opt = optax.adam(3e-3)

  def loss_fn(p):
    return jnp.mean((model.apply({"params": p}, frames) - targets) ** 2)

  def step(carry, _):
    p, s = carry
    loss, g = jax.value_and_grad(loss_fn)(p)
    upd, s = opt.update(g, s, p)
    return (optax.apply_updates(p, upd), s), loss

  (params, _), losses = jax.jit(lambda p: jax.lax.scan(step, (p, opt.init(p)), None, 400))(params)
  final = float(loss_fn(params))
  assert float(losses[0]) > 0.2      # uniform targets in [-1, 1]: variance 1/3
  assert final < 0.01 * float(losses[0])


@pytest.mark.parametrize("head", configs.IDM_HEADS)
def test_heads_output_shapes(head):
  cfg = configs.get_idm_config("tiny", head=head, action_dim=4, keypoints=5, downsample=2,
                               flatten_features=3)
  model = idm.InverseDynamics(cfg)
  params = make_random_params(model, jnp.zeros((1, 2, 12, 16, 3)))
  out = model.apply({"params": params}, jnp.zeros((3, 2, 12, 16, 3)))
  assert out.shape == (3, 4)
  mlp_in = params["mlp_hidden"]["kernel"].shape[0]
  # spatial softmax: 2 coordinates per keypoint + the 16 mean-pooled features;
  # flatten: 2 stride-2 convs, 12x16 -> 3x4, 3 channels
  assert mlp_in == {"mean_pool": 16, "spatial_softmax": 2 * 5 + 16, "flatten": 3 * 4 * 3}[head]


def test_spatial_softmax_keypoint_follows_a_bright_pixel():
  """A keypoint's expected coordinates are those of the pixel its logits single out."""
  cfg = configs.get_idm_config("tiny", head="spatial_softmax", keypoints=1)
  x = jnp.zeros((1, 5, 7, 16)).at[0, 1, 5, :].set(40.0)     # one hot pixel at (y=1, x=5)
  params = {"keypoint_logits": {"kernel": jnp.ones((1, 1, 16, 1)), "bias": jnp.zeros(1)}}
  feats = nn_apply_head(cfg, params, x)
  np.testing.assert_allclose(feats[0, :2], [-1 + 2 * 1 / 4, -1 + 2 * 5 / 6], atol=1e-4)


def nn_apply_head(cfg, params, x):
  import flax.linen as nn

  class Head(nn.Module):
    @nn.compact
    def __call__(self, x):
      return idm._head(cfg, x)
  return Head().apply({"params": params}, x)


def test_unknown_head_raises():
  with pytest.raises(ValueError, match="head='avg'"):
    configs.get_idm_config("tiny", head="avg")
