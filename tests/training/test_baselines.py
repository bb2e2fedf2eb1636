"""Baseline examples and losses: hand-computed indices, round trips, and that the losses fall."""
import dataclasses

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
import optax
import pytest

from unipi_jax.diffusion.schedules import cosine_schedule
from unipi_jax.models import policy_transformer as pt
from unipi_jax.models.configs import get_unet_config
from unipi_jax.models.unet3d import UNet3D
from unipi_jax.planning import actions as actions_lib
from unipi_jax.training import baselines as bl
from unipi_jax.models.video_model import ConditionalVideoModel

T, E, H, W = 16, 3, 8, 8


def _config(kind="bc", observation="image", horizon=2):
  c = ml_collections.ConfigDict()
  c.kind = kind
  c.video = dict(num_frames=3, start_stride=4, random_start=0.5)
  c.bc = dict(observation=observation, context=3, context_stride=4, horizon=horizon)
  c.idm = dict(action_space="tip", suction_weight=1.0)
  c.diffusion = dict(cond_drop=0.0, prediction="v", weighting="v")
  return c


def _data():
  rng = np.random.default_rng(0)
  frames = np.arange(T + 1, dtype=np.uint8)[None, :, None, None, None] * np.ones(
      (E, 1, H, W, 3), np.uint8) + 10 * np.arange(E, dtype=np.uint8)[:, None, None, None, None]
  q = np.asarray(actions_lib.get_space("joints").center)
  actions = np.concatenate([q + 0.01 * rng.standard_normal((E, T, 6)),
                            (rng.random((E, T, 1)) > 0.5)], -1).astype(np.float32)
  actions[..., 0] = np.arange(T)[None] + 100 * np.arange(E)[:, None]   # index marker in joint 0
  return {"frames": frames, "actions": actions,
          "qpos": np.arange(T + 1, dtype=np.float32)[None, :, None] * np.ones((E, 1, 6), np.float32),
          "instr": np.array([0, 1, 0], np.int32),
          "text_ids": np.array([[3, 4, 0], [5, 6, 7]], np.int32),
          "text_mask": np.array([[1, 1, 0], [1, 1, 1]], bool)}


def test_action_and_context_times():
  s = np.array([0, 8])
  np.testing.assert_array_equal(bl.action_times(s, 3, 4), [[3, 7, 11], [11, 15, 19]])
  np.testing.assert_array_equal(bl.context_times(s, 3, 4), [[0, 0, 0], [0, 4, 8]])


def test_select_bc_image_state_and_diffuser():
  data = _data()
  idx = {"episode": np.array([1, 2]), "start": np.array([0, 12])}
  b = bl.select(_config(), data, idx)
  # frames hold (time + 10 * episode): contexts (0, 0, 0) of episode 1, (4, 8, 12) of episode 2
  np.testing.assert_array_equal(b["obs"][:, :, 0, 0, 0], [[10, 10, 10], [24, 28, 32]])
  # actions at t + 3, t + 7, clipped to the last one (15): joint 0 holds t + 100 * episode
  np.testing.assert_array_equal(b["action"][:, :, 0], [[103, 107], [215, 215]])
  np.testing.assert_array_equal(b["text_ids"], [[5, 6, 7], [3, 4, 0]])
  s = bl.select(_config(observation="state"), data, idx)
  np.testing.assert_array_equal(s["obs"][:, :, 0], [[0, 0, 0], [4, 8, 12]])
  d = bl.select(_config("diffuser"), data, idx)
  assert "obs" not in d and d["action"].shape == (2, 3, 7)
  np.testing.assert_array_equal(d["first_frame"][:, 0, 0, 0], [10, 32])
  # frames stored every 4th step (step=4): the same times read the same frames
  sub = dict(data, frames=data["frames"][:, ::4])
  np.testing.assert_array_equal(bl.select(_config(), sub, idx, step=4)["obs"], b["obs"])


def test_step_starts_are_stride_multiples_in_range():
  rng = np.random.default_rng(1)
  s = bl.step_starts(_config(), rng, 1000, T)
  assert set(np.unique(s)) == {0, 4, 8, 12}
  d = bl.step_starts(_config("diffuser"), rng, 1000, T)
  assert 0.35 < np.mean(d > 0) < 0.45        # half random, of which 3/4 are not 0


def test_action_video_round_trip():
  space = actions_lib.get_space("tip")
  demo = jnp.array([[[0.0] * 6 + [1.0], [0.1] * 6 + [0.0]]])
  targets = bl.action_targets(_config(), demo)
  video = bl.action_video(targets, H, W)
  assert video.shape == (1, 2, H, W, 4)
  np.testing.assert_array_equal(video[0, :, 3, 5, 3], [1.0, -1.0])
  decoded = bl.decode_action_video(video, space)
  np.testing.assert_allclose(decoded, space.labels(demo), atol=1e-5)


def _fit(loss, params, steps, lr=3e-3):
  tx = optax.adam(lr)
  opt = tx.init(params)

  @jax.jit
  def step(p, o, r):
    (value, _), g = jax.value_and_grad(loss, has_aux=True)(p, r)
    u, o = tx.update(g, o, p)
    return optax.apply_updates(p, u), o, value

  values = []
  for i in range(steps):
    params, opt, v = step(params, opt, jax.random.key(i))
    values.append(float(v))
  return values


@pytest.mark.parametrize("observation", ["image", "state"])
def test_bc_loss_falls(observation):
  config = _config(observation=observation)
  data = _data()
  batch = jax.tree.map(jnp.asarray, bl.select(config, data, {"episode": np.array([0, 1, 2, 1]),
                                                             "start": np.array([0, 4, 8, 12])}))
  cfg = dataclasses.replace(pt.get_policy_config("tiny"), observation=observation, context=3,
                            horizon=2, action_dim=4)
  model = pt.PolicyTransformer(cfg, text_encoder=lambda ids, mask: jax.nn.one_hot(ids, 8))
  obs, cond = bl.bc_inputs(config, batch)
  params = model.init(jax.random.key(0), obs, cond)["params"]
  values = _fit(lambda p, r: bl.bc_loss(p, batch, r, model=model, config=config), params, 120)
  assert np.isfinite(values).all() and values[-1] < 0.5 * values[0]


def test_diffuser_loss_falls():
  config = _config("diffuser")
  batch = jax.tree.map(jnp.asarray, bl.select(config, _data(), {"episode": np.array([0, 1]),
                                                                 "start": np.array([0, 4])}))
  cond_text = {"text": jax.nn.one_hot(batch["text_ids"], 8), "text_mask": batch["text_mask"]}
  batch = dict({k: v for k, v in batch.items() if k != "text_ids"}, **cond_text)
  unet = UNet3D(get_unet_config("tiny", out_channels=4, cond_channels=3))
  model = ConditionalVideoModel(unet=unet)
  z = jnp.zeros((2, 3, H, W, 4))
  params = model.init(jax.random.key(0), z, jnp.zeros(2),
                      dict(cond_text, first_frame=jnp.zeros((2, H, W, 3))))["params"]
  schedule = cosine_schedule(-20.0, 20.0, 1.0)
  loss = lambda p, r: bl.diffuser_loss(p, batch, jax.random.key(7), model=model, config=config,
                                       schedule=schedule)
  values = _fit(loss, params, 60)
  assert np.isfinite(values).all() and values[-1] < 0.7 * values[0]


def test_bad_configs_raise():
  with pytest.raises(ValueError, match="kind='gail'"):
    bl.check_config(_config("gail"), T)
  bad = _config()
  bad.bc.observation = "pixels"
  with pytest.raises(ValueError, match="bc.observation='pixels'"):
    bl.check_config(bad, T)
  bad = _config()
  bad.bc.context_stride = 6
  with pytest.raises(ValueError, match="context_stride=6 is not a multiple"):
    bl.check_config(bad, T)
  bad = _config()
  bad.bc.horizon = 0
  with pytest.raises(ValueError, match="bc.horizon=0"):
    bl.check_config(bad, T)
