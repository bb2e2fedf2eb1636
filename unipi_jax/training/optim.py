"""Optimizer: Adam with linear warm-up and global-norm clipping (paper A.1, A.2)."""
import re

import jax
import optax

from unipi_jax.params import param_name


def lr_schedule(config):
  """Learning rate per step: linear warm-up from 0 to `lr`, then constant or cosine.

  `lr(step) = lr * min(step, warmup_steps) / warmup_steps` during warm-up
  (step 0 takes no step at all), then `lr` (decay="constant") or a cosine decay
  to `lr * final_lr_fraction` at `num_steps` (decay="cosine").
  """
  o = config.optim
  if o.decay not in ("constant", "cosine"):
    raise ValueError(f"optim.decay={o.decay!r}; expected 'constant' or 'cosine'")
  if o.warmup_steps < 0 or o.lr <= 0:
    raise ValueError(f"optim.warmup_steps={o.warmup_steps}, optim.lr={o.lr}: "
                     "expected warmup_steps >= 0 and lr > 0")
  warm = optax.linear_schedule(0.0, o.lr, max(o.warmup_steps, 1))
  if o.decay == "constant":
    after = optax.constant_schedule(o.lr)
  else:
    decay_steps = max(config.train.num_steps - o.warmup_steps, 1)
    after = optax.cosine_decay_schedule(o.lr, decay_steps, alpha=o.final_lr_fraction)
  if o.warmup_steps == 0:
    return after
  return optax.join_schedules([warm, after], [o.warmup_steps])


def schedule_count(opt_state, default):
  """The update count that the optimizer's learning-rate schedule reads: the count of the
  first `ScaleByScheduleState` in `opt_state`, else `default` (the train state's step).

  After a warm start (`train.init_from`) the optimizer state is fresh, so this count starts
  at 0 while the train state's step is the export's; the applied learning rate (warm-up
  included) follows this count.
  """
  found = [s for s in jax.tree.leaves(
      opt_state, is_leaf=lambda x: isinstance(x, optax.ScaleByScheduleState))
      if isinstance(s, optax.ScaleByScheduleState)]
  return found[0].count if found else default


def trainable_labels(pattern: str):
  """params -> the same tree of "train" / "frozen" labels: "train" where `pattern` (a regular
  expression) is found in the parameter's name (`param_name`). Raises ValueError naming the
  pattern when it is not a regular expression, and with some of the names when it matches
  no parameter."""
  try:
    regex = re.compile(pattern)
  except re.error as e:
    raise ValueError(f"optim.trainable={pattern!r} is not a regular expression: {e}") from None

  def labels(params):
    named = jax.tree_util.tree_map_with_path(lambda path, _: param_name(path), params)
    names = jax.tree.leaves(named)
    hits = [n for n in names if regex.search(n)]
    if not hits:
      raise ValueError(f"optim.trainable={pattern!r} matches no parameter; the names are like "
                       f"{names[:4]} ... {names[-2:]}")
    return jax.tree.map(lambda n: "train" if regex.search(n) else "frozen", named)
  return labels


def make_optimizer(config):
  """`clip_by_global_norm(grad_clip)` then Adam(W) on the schedule above.

  `optim.trainable` (a regular expression; "" trains every parameter) restricts the
  updates to the parameters whose names it matches (`unipi_jax.params.param_name`, the
  keys of an export's params.json, e.g. "mlp_out/kernel"); the others keep their values
  (a fine-tune of a head on a trained trunk). The clipping norm is over the trained
  parameters' gradients.
  """
  o = config.optim
  schedule = lr_schedule(config)
  if o.weight_decay:
    opt = optax.adamw(schedule, b1=o.b1, b2=o.b2, eps=o.eps, weight_decay=o.weight_decay)
  else:
    opt = optax.adam(schedule, b1=o.b1, b2=o.b2, eps=o.eps)
  chain = [opt] if o.grad_clip is None or o.grad_clip <= 0 else [
      optax.clip_by_global_norm(o.grad_clip), opt]
  tx = optax.chain(*chain)
  pattern = o.get("trainable", "")
  if not pattern:
    return tx
  return optax.multi_transform({"train": tx, "frozen": optax.set_to_zero()},
                               trainable_labels(pattern))
