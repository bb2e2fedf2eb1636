"""Warm-up schedule and clipping, hand-checked."""
import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from unipi_jax.training.optim import make_optimizer, lr_schedule


def test_linear_warmup_then_constant(helpers):
  c = helpers.idm_cfg()
  c.optim.lr, c.optim.warmup_steps = 1e-3, 4
  lr = lr_schedule(c)
  # lr * min(step, 4) / 4: 0, 0.25e-3, 0.5e-3, 0.75e-3, then 1e-3 for good.
  got = [float(lr(s)) for s in range(7)]
  np.testing.assert_allclose(got, [0, 2.5e-4, 5e-4, 7.5e-4, 1e-3, 1e-3, 1e-3], rtol=1e-6)


def test_cosine_decay_after_warmup(helpers):
  c = helpers.idm_cfg()
  c.optim.lr, c.optim.warmup_steps, c.optim.decay = 1.0, 2, "cosine"
  c.train.num_steps = 6
  lr = lr_schedule(c)
  # after warm-up: 0.5 * (1 + cos(pi * k / 4)) for k = 0..4
  np.testing.assert_allclose([float(lr(s)) for s in (2, 4, 6)], [1.0, 0.5, 0.0], atol=1e-6)


def test_global_norm_clip_before_adam(helpers):
  c = helpers.idm_cfg()
  c.optim.b1 = 0.9
  tx = make_optimizer(c)
  params = {"w": jnp.zeros(2)}
  _, state = tx.update({"w": jnp.array([3.0, 4.0])}, tx.init(params), params)
  # norm 5 -> clipped to [0.6, 0.8]; Adam's first moment is (1 - b1) * g.
  adam_state = state[1][0]
  np.testing.assert_allclose(adam_state.mu["w"], [0.06, 0.08], rtol=1e-6)


def test_bad_decay_is_refused(helpers):
  c = helpers.idm_cfg()
  c.optim.decay = "linear"
  with pytest.raises(ValueError, match="optim.decay='linear'"):
    lr_schedule(c)


def test_ema_decay_warmup_hand_values():
  from unipi_jax.training.state import ema_decay_at
  # min(0.999, (1 + s) / (10 + s)): 0.1, 0.5 at s=8, 0.9 at s=80, capped at 0.999 from s=8990
  got = [float(ema_decay_at(s, 0.999)) for s in (0, 8, 80, 8990, 100_000)]
  np.testing.assert_allclose(got, [0.1, 0.5, 0.9, 0.999, 0.999], rtol=1e-6)
  assert float(ema_decay_at(0, 0.999, warmup=False)) == pytest.approx(0.999)


def test_ema_follows_params_with_warmup():
  import optax
  from unipi_jax.training.state import TrainState, ema_decay_at
  # SGD(lr=1) on the constant gradient -1: params p_k = k; ema_k = d_k ema_{k-1} + (1 - d_k) p_k.
  state = TrainState.create(params={"w": jnp.zeros(())}, tx=optax.sgd(1.0), rng=jnp.zeros(2, jnp.uint32))
  for _ in range(3):
    state = state.apply_gradients({"w": -jnp.ones(())},
                                  ema_decay=ema_decay_at(state.step, 0.999))
  # d = 0.1, 2/11, 3/12: ema = 0.9; 2/11*0.9 + 9/11*2 = 1.8; 0.25*1.8 + 0.75*3 = 2.7
  np.testing.assert_allclose(float(state.ema_params["w"]), 2.7, rtol=1e-6)
  np.testing.assert_allclose(float(state.params["w"]), 3.0)


def test_trainable_updates_only_the_matched_parameters_and_clips_over_them(helpers):
  c = helpers.idm_cfg()
  c.optim.lr, c.optim.warmup_steps, c.optim.b1 = 1e-3, 0, 0.9
  c.optim.trainable = "^mlp_out/"
  tx = make_optimizer(c)
  params = {"trunk": {"kernel": jnp.zeros(2)}, "mlp_out": {"kernel": jnp.zeros(2)}}
  grads = {"trunk": {"kernel": jnp.array([30.0, 40.0])}, "mlp_out": {"kernel": jnp.array([3.0, 4.0])}}
  updates, state = tx.update(grads, tx.init(params), params)
  np.testing.assert_array_equal(updates["trunk"]["kernel"], [0.0, 0.0])
  # the norm is the trained gradient's alone (5, not sqrt(2525)): clipped to [0.6, 0.8], and
  # Adam's first step is -lr * sign(g)
  np.testing.assert_allclose(updates["mlp_out"]["kernel"], [-1e-3, -1e-3], rtol=1e-4)
  adam_state = state.inner_states["train"].inner_state[1][0]
  np.testing.assert_allclose(adam_state.mu["mlp_out"]["kernel"], [0.06, 0.08], rtol=1e-6)


def test_trainable_matching_nothing_is_refused_with_the_names(helpers):
  c = helpers.idm_cfg()
  c.optim.trainable = "^head/"
  tx = make_optimizer(c)
  with pytest.raises(ValueError, match=r"optim.trainable='\^head/' matches no parameter.*mlp_out/kernel"):
    tx.init({"trunk": {"kernel": jnp.zeros(2)}, "mlp_out": {"kernel": jnp.zeros(2)}})
  c.optim.trainable = "mlp_out/(kernel"
  with pytest.raises(ValueError, match=r"optim.trainable='mlp_out/\(kernel' is not a regular"):
    make_optimizer(c)


@pytest.mark.parametrize("trainable", ["", "^w$"])
def test_schedule_count_is_the_optimizer_count_not_the_train_step(helpers, trainable):
  """After a warm start the train step is the export's, the optimizer count is fresh: the
  applied (and logged) learning rate is the warm-up's."""
  from unipi_jax.training.optim import schedule_count
  c = helpers.idm_cfg()
  c.optim.lr, c.optim.warmup_steps, c.optim.trainable = 1e-3, 4, trainable
  tx, lr = make_optimizer(c), lr_schedule(c)
  params = {"w": jnp.zeros(2), "b": jnp.zeros(1)}
  state = tx.init(params)
  for _ in range(3):
    _, state = tx.update(jax.tree.map(jnp.ones_like, params), state, params)
  count = schedule_count(state, default=6000)
  assert int(count) == 3
  np.testing.assert_allclose(float(lr(count)), 0.75e-3, rtol=1e-6)    # 1e-3 * 3 / 4
  assert schedule_count(optax.sgd(0.1).init(params), default=7) == 7   # no schedule: the step
