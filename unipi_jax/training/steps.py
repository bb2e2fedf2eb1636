"""Per-step functions: losses of the three trainable kinds and the update step.

Everything here is pure; `loop.py` jits it with shardings and donation.

planner: first-frame + text conditioned video diffusion on the coarse clip.
tsr:     the same objective on the fine clip, also conditioned on the coarse clip.
idm:     inverse dynamics on frame pairs, labels in the run's action space
         (`planning.actions`), optionally on augmented frames.
"""
import functools

import jax
import jax.numpy as jnp
import optax

from unipi_jax.diffusion.guidance import TEXT_KEYS, drop_condition
from unipi_jax.diffusion.objectives import diffusion_loss
from unipi_jax.diffusion.schedules import cosine_schedule
from unipi_jax.models import to_float
from unipi_jax.planning import actions as actions_lib
from unipi_jax.training import augment as augment_lib
from unipi_jax.training import baselines, batches
from unipi_jax.training.optim import schedule_count
from unipi_jax.training.state import ema_decay_at, step_rng


def video_cond(batch):
  """The model condition of a video batch: text, first frame and (tsr) low-res clip."""
  cond = {k: batch[k] for k in TEXT_KEYS if k in batch}
  cond["first_frame"] = to_float(batch["first_frame"])
  if "lowres" in batch:
    cond["lowres"] = to_float(batch["lowres"])
  return cond


def noise_schedule(config):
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
  video = to_float(batch["video"])
  loss = diffusion_loss(
      denoise_fn, video, r_loss, cond=cond,
      schedule=noise_schedule(config), prediction=config.diffusion.prediction,
      weighting=config.diffusion.weighting, cond_drop_prob=0.0,
      pixel_weight=change_weight(video, to_float(batch["first_frame"]),
                                 float(config.diffusion.get("change_weight", 0.0))))
  return loss, {}


CHANGE_THRESHOLD = 0.1  # in [-1, 1] pixel units: about 13 of 255 grey levels


def change_weight(video, first_frame, weight):
  """Per-pixel loss weights float[B, T, H, W, 1]: 1 + `weight` where a frame differs from the
  first frame (max over channels > CHANGE_THRESHOLD), i.e. on the arm and the moved blocks; None
  when `weight` is 0. Most pixels of a table-top video never change; these are the ones the
  plan is about."""
  if weight == 0:
    return None
  if weight < 0:
    raise ValueError(f"diffusion.change_weight={weight}; expected >= 0")
  diff = jnp.max(jnp.abs(video - first_frame[:, None]), axis=-1, keepdims=True)
  return 1.0 + weight * (diff > CHANGE_THRESHOLD).astype(jnp.float32)


def idm_loss(params, batch, rng, *, model, config, augment=True):
  """Inverse-dynamics loss of one batch of frame pairs and demo actions.

  The labels come from the demo actions in the run's action space
  (`planning.actions`): "joints_raw" is the paper's MSE on the raw 7-D action
  (A.2); "joints" / "tip" regress the normalised target (MSE) and classify
  suction with sigmoid cross-entropy on the last output's logit, weighted by
  `idm.suction_weight`. With `augment`, the frames are augmented first
  (`training.augment`, settings `idm.augment`). Aux metrics: "action_mae" (of
  the network outputs against their targets), "tip_err_cm" (mean tool-tip error
  by forward kinematics), "suction_acc". "action_mae" is over the regressed
  channels (all 7 for "joints_raw", the normalised position otherwise).
  """
  space = actions_lib.space_of_config(config)
  frames = to_float(batch["frames"])
  idm_cfg = config.get("idm", {})
  aug = augment_lib.from_config(idm_cfg.get("augment", None))
  r_model, r_aug = jax.random.fold_in(rng, 0), jax.random.fold_in(rng, 1)
  if augment and aug.active:
    frames = augment_lib.augment_pairs(frames, r_aug, aug)
  pred = model.apply({"params": params}, frames, rngs={"dropout": r_model}).astype(jnp.float32)
  return baselines.action_loss(pred, batch["action"].astype(jnp.float32), space,
                               idm_cfg.get("suction_weight", 1.0))


def loss_fn(config, model):
  """`(params, batch, rng) -> (loss, aux)` for `config.kind`."""
  if config.kind not in batches.KINDS:
    raise ValueError(f"kind={config.kind!r}; expected one of {batches.KINDS}")
  if config.kind == "bc":
    return functools.partial(baselines.bc_loss, model=model, config=config)
  if config.kind == "diffuser":
    return functools.partial(baselines.diffuser_loss, model=model, config=config,
                             schedule=noise_schedule(config))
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
               "lr": lr_schedule(schedule_count(state.opt_state, state.step)), **aux}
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
  if config.kind == "idm":
    loss = functools.partial(idm_loss, model=model, config=config, augment=False)
  return lambda params, batch, rng: loss(params, batch, rng)[0]
