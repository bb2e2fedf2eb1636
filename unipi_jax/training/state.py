"""Training state: parameters, EMA parameters, optimizer state, step and rng."""
from typing import Any

import flax.struct
import jax
import jax.numpy as jnp
import optax


@flax.struct.dataclass
class TrainState:
  """Everything a training run carries from one step to the next.

  Attributes:
    step: int32 scalar, the number of updates applied so far.
    params: model parameters (a pytree of float32 arrays).
    ema_params: exponential moving average of `params`, used for sampling.
    opt_state: optax optimizer state for `params`.
    rng: base PRNG key (uint32[2]); each step uses `fold_in(rng, step)`.
    tx: the optax transformation (static, not part of the pytree).
  """
  step: jax.Array
  params: Any
  ema_params: Any
  opt_state: Any
  rng: jax.Array
  tx: optax.GradientTransformation = flax.struct.field(pytree_node=False)

  @classmethod
  def create(cls, *, params, tx, rng):
    """A fresh state at step 0 with EMA parameters equal to `params`."""
    return cls(step=jnp.zeros((), jnp.int32), params=params,
               ema_params=jax.tree.map(jnp.array, params),
               opt_state=tx.init(params), rng=rng, tx=tx)

  def apply_gradients(self, grads, *, ema_decay):
    """One optimizer update followed by an EMA update; returns the new state.

    `ema_decay`: a float or a traced scalar (see `ema_decay_at`).
    """
    updates, opt_state = self.tx.update(grads, self.opt_state, self.params)
    params = optax.apply_updates(self.params, updates)
    ema = jax.tree.map(lambda e, p: ema_decay * e + (1.0 - ema_decay) * p,
                       self.ema_params, params)
    return self.replace(step=self.step + 1, params=params, ema_params=ema,
                        opt_state=opt_state)

  def to_items(self):
    """The saved pytree (a plain dict; `tx` is rebuilt from the config)."""
    return {"step": self.step, "params": self.params, "ema_params": self.ema_params,
            "opt_state": self.opt_state, "rng": self.rng}

  def from_items(self, items):
    """A state like `self` holding the arrays of `items` (see `to_items`)."""
    return self.replace(**items)


def ema_decay_at(step, decay, warmup=True):
  """The EMA decay for the update taken at `step` (0 for the first update).

  With `warmup`, `min(decay, (1 + step) / (10 + step))`: 0.1 at the first update,
  0.5 at step 8, 0.9 at step 80, 0.99 at step 890, so that the average forgets
  the random initialisation in short runs (with a fixed 0.999 the initial
  parameters still weigh 0.999**1000 = 37% after 1000 updates). Without it, `decay`.
  """
  if not warmup:
    return jnp.asarray(decay, jnp.float32)
  step = jnp.asarray(step, jnp.float32)
  return jnp.minimum(jnp.float32(decay), (1.0 + step) / (10.0 + step))


def step_rng(state):
  """The PRNG key for the update that `state` is about to take."""
  return jax.random.fold_in(state.rng, state.step)
