"""Context policies (the baselines): rolling context, chunked execution, hand-computed values.

The toy batched "environment" of test_policy.py: perfect joint tracking (q <- target
every control step), the observation an image filled with mean(q).
"""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from unipi_jax.planning import context_policy as cp
from unipi_jax.planning import policy as Pol

B, H, W, C, STRIDE = 2, 3, 4, 3, 4


def _fns(seen):
  step = lambda st, a: {"q": a[:, :6], "n": st["n"] + 1}
  observe = lambda st: jnp.broadcast_to(jnp.mean(st["q"], -1)[:, None, None, None], (B, H, W, C))

  def act(frames, joints, rng):
    """K=3 actions: joints = (newest observed mean) + 1, 2, 3; suction on."""
    seen.append((frames, joints))
    newest = jnp.mean(frames[:, -1], (1, 2, 3))
    j = newest[:, None] + jnp.arange(1.0, 4.0)[None]
    return jnp.concatenate([jnp.repeat(j[..., None], 6, -1), jnp.ones_like(j)[..., None]], -1)

  return cp.ContextFns(step=step, observe=observe, arm_joints=lambda st: st["q"], act=act)


def test_push_and_initial_context():
  x = jnp.arange(2.0)[:, None]                    # [B=2, 1]
  ctx = cp.initial_context(x, 3)
  np.testing.assert_array_equal(ctx[..., 0], [[0, 0, 0], [1, 1, 1]])
  new = jnp.array([[[5.0], [6.0]], [[7.0], [8.0]]])
  np.testing.assert_array_equal(cp.push_context(ctx, new)[..., 0], [[0, 5, 6], [1, 7, 8]])


@pytest.mark.parametrize("execute_every,num_actions", [(1, 5), (3, 6), (2, 5)])
def test_chunks_and_context(execute_every, num_actions):
  seen = []
  state = {"q": jnp.zeros((B, 6)), "n": jnp.zeros((B,), jnp.int32)}
  cfg = Pol.ExecutionConfig(frame_stride=STRIDE, action_mode="hold")
  final, out = cp.run_context_policy(_fns(seen), state, jax.random.key(0), num_actions=num_actions,
                                     context=2, execute_every=execute_every, cfg=cfg)
  np.testing.assert_array_equal(final["n"], np.full(B, num_actions * STRIDE))
  # each chunk of k actions adds 1, 2, .. k to the newest observation: after action i (1-based)
  # of a chunk that started at value v the observation is v + i; chunks restart from the newest
  expected, v = [0.0], 0.0
  for k in Pol.segment_lengths(num_actions, execute_every):
    expected += [v + i for i in range(1, k + 1)]
    v = expected[-1]
  np.testing.assert_allclose(out["frames"][:, :, 0, 0, 0], np.tile(expected, (B, 1)), atol=1e-6)
  assert out["controls"].shape == (B, num_actions * STRIDE, 7)
  assert out["plan_actions"].shape[:3] == (B, len(Pol.segment_lengths(num_actions, execute_every)), 3)
  # the first prediction sees x0 twice (the context is filled with it)
  frames0, joints0 = seen[0]
  assert frames0.shape == (B, 2, H, W, C) and joints0.shape == (B, 2, 6)


def test_context_holds_the_last_observations_at_plan_frame_times():
  """One action per prediction, context 2, target = newest + 1 + oldest / 2: the observations
  are 0 -> 1 (context 0, 0) -> 2 (context 0, 1) -> 3.5 (context 1, 2) -> 5.5 (context 2, 3.5)."""
  state = {"q": jnp.zeros((B, 6)), "n": jnp.zeros((B,), jnp.int32)}
  cfg = Pol.ExecutionConfig(frame_stride=STRIDE, action_mode="hold")

  def act(frames, joints, rng):
    j = (jnp.mean(frames[:, -1], (1, 2, 3)) + 1.0 + 0.5 * jnp.mean(joints[:, 0], -1))[:, None]
    return jnp.concatenate([jnp.repeat(j[..., None], 6, -1), jnp.zeros_like(j)[..., None]], -1)

  fns = cp.ContextFns(step=lambda st, a: {"q": a[:, :6], "n": st["n"] + 1},
                      observe=lambda st: jnp.broadcast_to(jnp.mean(st["q"], -1)[:, None, None, None],
                                                          (B, H, W, C)),
                      arm_joints=lambda st: st["q"], act=act)
  _, out = jax.jit(lambda s, r: cp.run_context_policy(fns, s, r, num_actions=4, context=2,
                                                      execute_every=1, cfg=cfg))(
      state, jax.random.key(0))
  np.testing.assert_allclose(out["frames"][0, :, 0, 0, 0], [0, 1, 2, 3.5, 5.5], atol=1e-6)
  assert out["controls"][0, :, 6].max() == 0.0


def test_bad_arguments_raise():
  state = {"q": jnp.zeros((B, 6)), "n": jnp.zeros((B,), jnp.int32)}
  cfg = Pol.ExecutionConfig(frame_stride=STRIDE)
  with pytest.raises(ValueError, match="execute_every=4 exceeds the 3 actions"):
    cp.run_context_policy(_fns([]), state, jax.random.key(0), num_actions=8, context=2,
                          execute_every=4, cfg=cfg)
  with pytest.raises(ValueError, match="context=0"):
    cp.run_context_policy(_fns([]), state, jax.random.key(0), num_actions=8, context=0,
                          execute_every=1, cfg=cfg)
