"""Training examples and losses of the Table 1 baselines (paper Appendix B).

Two trainable kinds beside UniPi's planner, TSR and IDM:

  bc        `models.policy_transformer.PolicyTransformer`: a context of
            `bc.context` observations `bc.context_stride` control steps apart
            (frames for `bc.observation="image"`, arm joint angles for "state"),
            oldest first, and the instruction -> the next `bc.horizon` plan-level
            actions. Horizon 1 is Transformer BC, 8 is Image + TT.
  diffuser  the state-based diffusion baseline: the first-frame + text conditioned
            U-Net of the planner, diffusing the next `video.num_frames` plan-level
            actions instead of frames, each action replicated over the pixels of
            its "frame".

Every baseline uses UniPi's demonstrations, text encoder, action space and
executor: the label of the plan-level action taken at control step t is the demo
action at t + stride - 1 (the inverse dynamics' convention, `idm.action_offset`),
in the space `idm.action_space` (`planning.actions`), and the policies' outputs
are decoded into that space's targets, which `planning.policy` executes.

Examples start at a multiple of the context stride; context slots before the
episode start repeat its first observation, and actions after its end repeat its
last action (the arm rests), as the evaluation sees them (`planning.context_policy`).
"""
import jax
import jax.numpy as jnp
import numpy as np
import optax

from unipi_jax.diffusion.guidance import TEXT_KEYS, drop_condition
from unipi_jax.diffusion.objectives import diffusion_loss
from unipi_jax.planning import actions as actions_lib
from unipi_jax.models.frames import to_float

KINDS = ("bc", "diffuser")


def action_times(start, horizon, stride):
  """int[B, K] demo-action indices of the K plan-level actions from `start` int[B]."""
  xp = np if isinstance(start, np.ndarray) else jnp
  return start[:, None] + stride * xp.arange(horizon)[None] + (stride - 1)


def context_times(start, context, stride):
  """int[B, C] observation times of the context ending at `start` (oldest first, >= 0)."""
  xp = np if isinstance(start, np.ndarray) else jnp
  return xp.maximum(start[:, None] - stride * xp.arange(context - 1, -1, -1)[None], 0)


def _take(x, episode, times, step=1):
  xp = np if isinstance(x, np.ndarray) else jnp
  return x[episode[:, None], xp.clip(times // step, 0, x.shape[1] - 1)]


def horizon(config):
  """Plan-level actions one example predicts."""
  return int(config.bc.horizon) if config.kind == "bc" else int(config.video.num_frames)


def select(config, data, idx, step=1):
  """The batch of a baseline kind at `idx` ({"episode", "start"} int[B]).

  bc: "obs" = uint8 frames [B, C, H, W, 3] or float qpos [B, C, 6]; diffuser:
  "first_frame" uint8[B, H, W, 3]. Both: "action" = demo actions float[B, K, 7],
  plus the text. `step` is the frame subsampling of `data["frames"]`.
  """
  e, s = idx["episode"], idx["start"]
  stride = int(config.video.start_stride)
  times = action_times(s, horizon(config), stride)
  actions = _take(data["actions"], e, times)
  i = data["instr"][e]
  key = "text" if "text" in data else "text_ids"
  batch = {"action": actions, key: data[key][i], "text_mask": data["text_mask"][i]}
  if config.kind == "diffuser":
    batch["first_frame"] = data["frames"][e, s // step]
    return batch
  ctx = context_times(s, int(config.bc.context), int(config.bc.context_stride))
  if config.bc.observation == "state":
    batch["obs"] = _take(data["qpos"], e, ctx)
  else:
    batch["obs"] = _take(data["frames"], e, ctx, step)
  return batch


def step_starts(config, rng, batch_size, episode_len):
  """Example starts int[B]: uniform multiples of the stride in [0, T - stride] (bc), or the
  planner's rule (diffuser: frame 0, a fraction `video.random_start` mid-episode)."""
  g = int(config.video.start_stride)
  n = max(episode_len - g, 0) // g + 1
  start = g * rng.integers(0, n, size=batch_size)
  if config.kind == "diffuser":
    p = float(config.video.random_start)
    start = np.where(rng.random(batch_size) < p, start, 0)
  return start


def _text_cond(batch):
  return {k: batch[k] for k in TEXT_KEYS if k in batch}


def bc_inputs(config, batch):
  """(obs, cond) of `PolicyTransformer.apply`: frames in [-1, 1] or joint angles."""
  obs = batch["obs"]
  obs = to_float(obs) if config.bc.observation == "image" else obs.astype(jnp.float32)
  return obs, _text_cond(batch)


def action_targets(config, demo):
  """Demo actions float[..., 7] -> normalised targets float[..., dim] (suction 0/1 last)."""
  space = actions_lib.space_of_config(config)
  return space.normalise(space.labels(demo))


def action_loss(pred, demo, space, suction_weight):
  """(loss, aux) of network outputs float[..., dim] against demo actions float[..., 7]: the
  inverse dynamics' loss, shared by it and the transformer baselines.

  "joints_raw": MSE on the raw 7-D action (A.2); "joints" / "tip": MSE on the
  normalised target plus `suction_weight` x sigmoid cross-entropy of the suction
  logit. Aux: "action_mae" (outputs against targets, over the regressed channels),
  "tip_err_cm" (tool-tip error by forward kinematics), "suction_acc" (and, with a
  logit, "pos_mse", "suction_bce").
  """
  target = space.normalise(space.labels(demo))
  decoded = space.decode(pred)
  regressed = slice(None, -1) if space.suction_logit else slice(None)
  aux = {"action_mae": jnp.mean(jnp.abs(pred[..., regressed] - target[..., regressed])),
         "tip_err_cm": jnp.mean(actions_lib.tip_error_cm(decoded, demo, space)),
         "suction_acc": jnp.mean(actions_lib.suction_correct(decoded, demo).astype(jnp.float32))}
  if not space.suction_logit:
    return jnp.mean(jnp.square(pred - target)), aux
  pos = jnp.mean(jnp.square(pred[..., :-1] - target[..., :-1]))
  bce = jnp.mean(optax.sigmoid_binary_cross_entropy(pred[..., -1], target[..., -1]))
  aux.update(pos_mse=pos, suction_bce=bce)
  return pos + float(suction_weight) * bce, aux


def bc_loss(params, batch, rng, *, model, config):
  """The inverse dynamics' loss (`action_loss`) over the predicted horizon."""
  obs, cond = bc_inputs(config, batch)
  pred = model.apply({"params": params}, obs, cond, train=True,
                     rngs={"dropout": rng}).astype(jnp.float32)
  return action_loss(pred, batch["action"].astype(jnp.float32),
                     actions_lib.space_of_config(config), config.idm.suction_weight)


def action_video(targets, height, width):
  """Normalised targets float[B, K, dim] (suction 0/1 last) -> the diffused "video"
  float[B, K, H, W, dim]: suction mapped to {-1, 1}, every value replicated over the pixels."""
  x = jnp.concatenate([targets[..., :-1], 2.0 * targets[..., -1:] - 1.0], axis=-1)
  return jnp.broadcast_to(x[:, :, None, None, :], x.shape[:2] + (height, width, x.shape[-1]))


def decode_action_video(video, space):
  """The diffused "video" [B, K, H, W, dim] -> targets float[B, K, dim] (mean over pixels;
  suction as a probability, (x + 1) / 2 clipped to [0, 1])."""
  x = jnp.mean(video.astype(jnp.float32), axis=(2, 3))
  pos = space.denormalise(x)[..., :-1]
  suction = jnp.clip((x[..., -1:] + 1.0) / 2.0, 0.0, 1.0)
  return jnp.concatenate([pos, suction], axis=-1)


def diffuser_loss(params, batch, rng, *, model, config, schedule):
  """The planner's diffusion loss on the action video, text dropped at `diffusion.cond_drop`."""
  r_loss, r_dropout = jax.random.split(rng)
  first = to_float(batch["first_frame"])
  h, w = first.shape[1:3]
  video = action_video(action_targets(config, batch["action"].astype(jnp.float32)), h, w)

  def denoise_fn(z_t, logsnr, c):
    return model.apply({"params": params}, z_t, logsnr, c, train=True, rngs={"dropout": r_dropout})

  cond = dict(_text_cond(batch), first_frame=first)
  p = config.diffusion.cond_drop
  if not (isinstance(p, (int, float)) and p == 0):
    cond = drop_condition(cond, jax.random.split(r_loss, 3)[2], p, keys=TEXT_KEYS)
  loss = diffusion_loss(denoise_fn, video, r_loss, cond=cond, schedule=schedule,
                        prediction=config.diffusion.prediction,
                        weighting=config.diffusion.weighting, cond_drop_prob=0.0)
  return loss, {}


def check_config(config, episode_len):
  """ValueError unless a baseline config fits episodes of T control steps."""
  if config.kind not in KINDS:
    raise ValueError(f"kind={config.kind!r}; expected one of {KINDS}")
  g = int(config.video.start_stride)
  if g < 1 or g > episode_len:
    raise ValueError(f"video.start_stride={g}; expected 1 <= stride <= T={episode_len}")
  if config.kind == "bc":
    bc = config.bc
    if bc.observation not in ("image", "state"):
      raise ValueError(f"bc.observation={bc.observation!r}; expected 'image' or 'state'")
    for name in ("context", "context_stride", "horizon"):
      if int(bc[name]) < 1:
        raise ValueError(f"bc.{name}={bc[name]!r}; expected >= 1")
    if int(bc.context_stride) % g:
      raise ValueError(f"bc.context_stride={bc.context_stride} is not a multiple of "
                       f"video.start_stride={g}")
  elif int(config.video.num_frames) < 1:
    raise ValueError(f"video.num_frames={config.video.num_frames}; expected >= 1")
