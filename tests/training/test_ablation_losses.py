"""Table 3's ablated planners train: the video diffusion loss falls with the observed frame at
every frame (UniPi), at the first frame only (no consistency) and not at all (no frame
condition), on one fixed batch with a fixed noise draw."""
import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
import optax
import pytest

from unipi_jax.models.configs import get_unet_config
from unipi_jax.models.unet3d import UNet3D
from unipi_jax.models.video_model import ConditionalVideoModel
from unipi_jax.training import steps

B, T, H, W, L, D = 2, 3, 8, 8, 3, 8


def _config():
  c = ml_collections.ConfigDict()
  c.diffusion = dict(cond_drop=0.0, prediction="v", weighting="v", logsnr_min=-20.0,
                     logsnr_max=20.0, shift=1.0, change_weight=0.0)
  return c


def _batch():
  rng = np.random.default_rng(0)
  first = rng.integers(0, 256, (B, H, W, 3), dtype=np.uint8)
  video = np.stack([np.roll(first, t, axis=2) for t in range(1, T + 1)], 1)   # a moving scene
  return {"video": jnp.asarray(video), "first_frame": jnp.asarray(first),
          "text": jax.nn.one_hot(jnp.array([[1, 2, 0], [3, 4, 5]]), D),
          "text_mask": jnp.array([[1, 1, 0], [1, 1, 1]], bool)}


@pytest.mark.parametrize("frame_condition", ["tiled", "first_only", "none"])
def test_ablated_planner_loss_falls(frame_condition):
  cfg = get_unet_config("tiny", frame_condition=frame_condition, channel_mult=(1,),
                        attention_heights=(8,))
  model = ConditionalVideoModel(unet=UNet3D(cfg))
  batch, config = _batch(), _config()
  cond = steps.video_cond(batch)
  params = model.init(jax.random.key(0), jnp.zeros((B, T, H, W, 3)), jnp.zeros(B), cond)["params"]
  loss = lambda p: steps.video_loss(p, batch, jax.random.key(7), model=model, config=config)[0]
  tx = optax.adam(3e-3)

  @jax.jit
  def step(p, o):
    value, g = jax.value_and_grad(loss)(p)
    u, o = tx.update(g, o, p)
    return optax.apply_updates(p, u), o, value

  opt, values = tx.init(params), []
  for _ in range(60):
    params, opt, v = step(params, opt)
    values.append(float(v))
  assert np.isfinite(values).all() and values[-1] < 0.7 * values[0], values[::10]
