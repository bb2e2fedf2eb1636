"""Classifier-free guidance (paper Sec. 2.3) and the conditioning dropout that trains it.

A condition `cond` is any pytree whose leaves share a leading batch dim B. The
generic null (unconditional) condition is the all-zero pytree `null_condition(cond)`.

The video models' null condition drops the text only (`null_text(cond)`): the
text leaves ("text_ids", "text" embeddings, "text_mask") become zero / False,
while the observed first frame and the temporal-SR model's low-frame-rate video
are kept, so that guidance sharpens what the instruction asks for and not what
the first frame shows (paper Sec. 2.3: s(z | c, x0) against s(z | x0)). An
all-False text mask is well defined in the models: the text encoder returns zero
embeddings for masked tokens (its attention uses a finite mask bias), the pooled
text is a masked mean (0 with no tokens), and cross-attention attends to a
learned null token only. Training drops the same leaves (`drop_condition(...,
keys=TEXT_KEYS)`), so the unconditional branch the sampler calls is the one the
model was trained on.

Guided denoiser (paper): s_hat(z | c, x0) = (1 + w) s(z | c, x0) - w s(z).

Which space: the combination is applied to the raw model output, whatever its
parametrisation (v by default). Because the conversions eps <-> v <-> x0 are
affine in the prediction with coefficients that depend only on (z, logsnr), and
the two guidance weights (1 + w) and -w sum to one, guiding the v output and then
converting to eps gives exactly the eps-space guidance of Ho & Salimans (2022)
(the standard choice), and the same holds for x0. Guiding the native output
avoids an extra conversion and is therefore the one computed.
"""
import jax
import jax.numpy as jnp


TEXT_KEYS = ("text_ids", "text", "text_mask")


def null_condition(cond):
  """The unconditional condition: zeros shaped like `cond` (False for bool leaves)."""
  return jax.tree.map(jnp.zeros_like, cond)


def _check_keys(cond, keys):
  if not isinstance(cond, dict):
    raise ValueError(f"dropping the condition keys {tuple(keys)} needs a dict condition, got "
                     f"{type(cond).__name__}")
  if not any(k in cond for k in keys):
    raise ValueError(f"the condition has none of the keys {tuple(keys)}; got keys {sorted(cond)}")


def null_text(cond, keys=TEXT_KEYS):
  """The video models' null condition: `cond` with its text leaves zeroed (mask False).

  Leaves under the top-level keys `keys` (default: token ids, embeddings and the
  text mask) become zeros; every other entry (first frame, low-res video) is
  kept. ValueError if `cond` is not a dict holding at least one of `keys`.
  """
  _check_keys(cond, keys)
  return {k: jax.tree.map(jnp.zeros_like, v) if k in keys else v for k, v in cond.items()}


def cond_batch_size(cond):
  """Leading dim shared by every leaf of `cond`; ValueError if leaves disagree."""
  leaves, _ = jax.tree.flatten_with_path(cond)
  sizes = {}
  for path, leaf in leaves:
    shape = jnp.shape(leaf)
    if len(shape) == 0:
      raise ValueError(f"cond leaf {jax.tree_util.keystr(path)} is a scalar; every leaf "
                       "needs a leading batch dim")
    sizes[jax.tree_util.keystr(path)] = shape[0]
  if len(set(sizes.values())) > 1:
    raise ValueError(f"cond leaves disagree on the batch dim: {sizes}")
  return next(iter(sizes.values())) if sizes else None


def drop_condition(cond, rng, p, keys=None):
  """Replaces each example's condition by the null condition with probability p.

  keys=None drops the whole condition (`null_condition`); otherwise only the
  entries of the dict `cond` under `keys` (e.g. `TEXT_KEYS`: the text, as
  `null_text` does), the same examples for every key.
  """
  if isinstance(p, (int, float)) and not 0.0 <= p <= 1.0:
    raise ValueError(f"condition dropout probability must be in [0, 1], got {p!r}")
  if keys is not None:
    _check_keys(cond, keys)
  batch = cond_batch_size(cond)
  if batch is None:
    return cond
  keep = jax.random.uniform(rng, (batch,)) >= p

  def drop(leaf):
    mask = jnp.reshape(keep, (batch,) + (1,) * (jnp.ndim(leaf) - 1))
    return jnp.where(mask, leaf, jnp.zeros_like(leaf))

  if keys is None:
    return jax.tree.map(drop, cond)
  return {k: jax.tree.map(drop, v) if k in keys else v for k, v in cond.items()}


def _concat(a, b):
  return jax.tree.map(lambda x, y: jnp.concatenate([x, y], axis=0), a, b)


def guided_denoise(denoise_fn, z, logsnr, cond, guidance_weight, uncond=None):
  """Model output with classifier-free guidance, both branches in ONE batched call.

  Args:
    denoise_fn: `denoise_fn(z, logsnr [B], cond) -> output [B, ...]`.
    z: noisy sample [B, ...]; logsnr: float32[B]; cond: condition pytree (batch B).
    guidance_weight: w, a Python float or a float array of shape [] or [B]. A Python 0
      skips the unconditional
      branch; otherwise the model is called once on a batch of 2B (cond then uncond).
    uncond: the unconditional condition; defaults to `null_condition(cond)` (all
      zero); the planner passes `null_text(cond)`.

  Returns:
    (1 + w) * denoise_fn(z, logsnr, cond) - w * denoise_fn(z, logsnr, uncond).
  """
  if isinstance(guidance_weight, (int, float)) and guidance_weight == 0:
    return denoise_fn(z, logsnr, cond)
  if cond is None:
    raise ValueError("classifier-free guidance needs a condition, got cond=None with "
                     f"guidance_weight={guidance_weight!r}")
  uncond = null_condition(cond) if uncond is None else uncond
  out = denoise_fn(jnp.concatenate([z, z], axis=0), jnp.concatenate([logsnr, logsnr], axis=0),
                   _concat(cond, uncond))
  out_c, out_u = jnp.split(out, 2, axis=0)
  w = jnp.asarray(guidance_weight, out.dtype)
  if w.ndim == 1:  # one weight per example
    w = jnp.reshape(w, w.shape + (1,) * (out_c.ndim - 1))
  return (1.0 + w) * out_c - w * out_u
