"""Per-step functions: losses of the three trainable kinds and the update step.

Everything here is pure; `loop.py` jits it with shardings and donation.

planner: first-frame + text conditioned video diffusion on the coarse clip.
tsr:     the same objective on the fine clip, also conditioned on the coarse clip.
idm:     inverse dynamics, MSE between predicted and demonstrated 7-D actions.
"""
import functools

import jax
import jax.numpy as jnp
import optax

from unipi_jax.diffusion.guidance import TEXT_KEYS, drop_condition
from unipi_jax.diffusion.objectives import diffusion_loss
from unipi_jax.diffusion.schedules import cosine_schedule
from unipi_jax.training import batches
from unipi_jax.training.modules import to_float
from unipi_jax.training.state import ema_decay_at, step_rng


def video_cond(batch):
  """The model condition of a video batch: text, first frame and (tsr) low-res clip."""
  cond = {k: batch[k] for k in TEXT_KEYS if k in batch}
  cond["first_frame"] = to_float(batch["first_frame"])
  if "lowres" in batch:
    cond["lowres"] = to_float(batch["lowres"])
  return cond


def make_schedule(config):
  d = config.diffusion
  return cosine_schedule(d.logsnr_min, d.logsnr_max, d.shift)


def video_loss(params, batch, rng, *, model, config):
  """Diffusion loss of one video batch with condition dropout (classifier-free guidance)."""
  r_loss, r_dropout = jax.random.split(rng)

  def denoise_fn(z_t, logsnr, c):
    return model.apply({"params": params}, z_t, logsnr, c, train=True,
                       rngs={"dropout": r_dropout})

  # classifier-free guidance drops the text only (first frame and low-res clip kept),
  # with the key diffusion_loss would draw its dropout from
  p = config.diffusion.cond_drop
  cond = video_cond(batch)
  if not (isinstance(p, (int, float)) and p == 0):
    cond = drop_condition(cond, jax.random.split(r_loss, 3)[2], p, keys=TEXT_KEYS)
  loss = diffusion_loss(
      denoise_fn, to_float(batch["video"]), r_loss, cond=cond,
      schedule=make_schedule(config), prediction=config.diffusion.prediction,
      weighting=config.diffusion.weighting, cond_drop_prob=0.0)
  return loss, {}


def idm_loss(params, batch, rng, *, model, config):
  """Mean squared error of the predicted action (paper A.2)."""
  del config
  pred = model.apply({"params": params}, to_float(batch["frames"]), rngs={"dropout": rng})
  err = jnp.square(pred.astype(jnp.float32) - batch["action"])
  return jnp.mean(err), {"action_mae": jnp.mean(jnp.abs(pred - batch["action"]))}


def loss_fn(config, model):
  """`(params, batch, rng) -> (loss, aux)` for `config.kind`."""
  if config.kind not in batches.KINDS:
    raise ValueError(f"kind={config.kind!r}; expected one of {batches.KINDS}")
  fn = idm_loss if config.kind == "idm" else video_loss
  return functools.partial(fn, model=model, config=config)


def make_train_step(config, model, lr_schedule):
  """`train_step(state, batch) -> (state, metrics)`; one update, pure."""
  loss = loss_fn(config, model)

  def train_step(state, batch):
    rng = step_rng(state)
    (value, aux), grads = jax.value_and_grad(loss, has_aux=True)(state.params, batch, rng)
    decay = ema_decay_at(state.step, config.optim.ema_decay, config.optim.ema_warmup)
    new_state = state.apply_gradients(grads, ema_decay=decay)
    metrics = {"loss": value, "grad_norm": optax.tree.norm(grads),
               "lr": lr_schedule(state.step), **aux}
    return new_state, metrics
  return train_step


def make_resident_step(config, train_step, batch_sharding, frame_step=1):
  """`step(state, data, idx)`: cuts the batch out of a device-resident dataset, then trains."""
  def step(state, data, idx):
    batch = batches.select(config, data, idx, frame_step)
    batch = jax.lax.with_sharding_constraint(batch, batch_sharding)
    return train_step(state, batch)
  return step


def make_eval_step(config, model):
  """`eval_step(params, batch, rng) -> loss` (no dropout of the condition for idm; same
  objective otherwise), used on held-out episodes with the EMA parameters."""
  loss = loss_fn(config, model)
  return lambda params, batch, rng: loss(params, batch, rng)[0]
