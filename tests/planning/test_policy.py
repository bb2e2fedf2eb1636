"""Video -> inverse dynamics -> actions, action timing, open- and closed-loop execution.

A toy batched "environment" with perfect joint tracking (q <- target each
control step) and an observation that is an image filled with mean(q) makes
every quantity hand-computable.
"""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from unipi_jax.planning import policy as Pol

B, H, W, C, HORIZON, STRIDE = 2, 3, 4, 3, 6, 4


def test_pairs_start_with_the_observation():
  x0 = jnp.zeros((B, H, W, C))
  video = jnp.arange(1, 4, dtype=jnp.float32)[None, :, None, None, None] * jnp.ones((B, 3, H, W, C))
  idm = lambda p, prev, nxt: jnp.concatenate(
      [jnp.mean(nxt - prev, (1, 2, 3))[:, None] * jnp.ones((1, 6)),
       p * jnp.mean(prev, (1, 2, 3))[:, None]], axis=-1)
  acts = Pol.infer_actions(idm, 10.0, x0, video)
  assert acts.shape == (B, 3, 7)
  np.testing.assert_allclose(acts[..., 0], np.ones((B, 3)))       # consecutive differences
  np.testing.assert_allclose(acts[0, :, 6], [0.0, 10.0, 20.0])    # prev frames x0, v0, v1
  with pytest.raises(ValueError, match="first_frame"):
    Pol.infer_actions(idm, 1.0, x0[:, :2], video)


def test_control_targets_interpolate_and_hold():
  prev = jnp.zeros((1, 6))
  action = jnp.array([[4.0, 8.0, 0.0, 0.0, 0.0, -4.0, 0.7]])
  cfg = Pol.ExecutionConfig(frame_stride=4)
  c = Pol.control_targets(prev, action, cfg)
  assert c.shape == (4, 1, 7)
  np.testing.assert_allclose(c[:, 0, 0], [1.0, 2.0, 3.0, 4.0])
  np.testing.assert_allclose(c[:, 0, 5], [-1.0, -2.0, -3.0, -4.0])
  np.testing.assert_array_equal(c[:, 0, 6], np.ones(4))
  held = Pol.control_targets(prev, action.at[0, 6].set(0.2), Pol.ExecutionConfig(4, "hold"))
  np.testing.assert_allclose(held[:, 0, 1], [8.0] * 4)
  np.testing.assert_array_equal(held[:, 0, 6], np.zeros(4))
  with pytest.raises(ValueError, match="action_mode"):
    Pol.ExecutionConfig(action_mode="spline").validate()


def test_segment_lengths():
  assert Pol.segment_lengths(6, 100) == [6]
  assert Pol.segment_lengths(6, 2) == [2, 2, 2]
  assert Pol.segment_lengths(7, 3) == [3, 3, 1]


def _toy_fns(calls):
  step = lambda st, a: {"q": a[:, :6], "n": st["n"] + 1}
  observe = lambda st: jnp.broadcast_to(jnp.mean(st["q"], -1)[:, None, None, None], (B, H, W, C))

  def plan(x0, rng):  # frame i of a plan made from x0: x0 + 0.1 (i + 1)
    calls.append(1)
    return x0[:, None] + 0.1 * jnp.arange(1, HORIZON + 1)[None, :, None, None, None]

  def actions(x0, video):  # joints = mean of the next frame, suction on
    m = jnp.mean(video, (2, 3, 4))
    return jnp.concatenate([jnp.repeat(m[..., None], 6, -1), jnp.ones_like(m)[..., None]], -1)

  return Pol.EpisodeFns(step=step, observe=observe, arm_joints=lambda st: st["q"], plan=plan,
                        actions=actions)


@pytest.mark.parametrize("replan_every,num_plans", [(100, 1), (2, 4), (3, 3)])
def test_open_and_closed_loop(replan_every, num_plans):
  calls = []
  fns = _toy_fns(calls)
  state = {"q": jnp.zeros((B, 6)), "n": jnp.zeros((B,), jnp.int32)}
  num_actions = 8 if replan_every == 3 else (6 if replan_every == 100 else 8)
  cfg = Pol.ExecutionConfig(frame_stride=STRIDE, replan_every=replan_every)
  final, out = jax.jit(lambda s, r: Pol.run_policy(fns, s, r, num_actions=num_actions, cfg=cfg))(
      state, jax.random.PRNGKey(0))
  np.testing.assert_array_equal(final["n"], np.full(B, num_actions * STRIDE))
  # Perfect tracking of plans that add 0.1 per frame: observation after action i is 0.1 (i + 1),
  # whether or not the policy replanned in between.
  want = 0.1 * np.arange(num_actions + 1)
  np.testing.assert_allclose(out["frames"][0, :, 0, 0, 0], want, atol=1e-6)
  assert out["plans"].shape == (B, num_plans, HORIZON, H, W, C)
  k = min(replan_every, num_actions)
  starts = 0.1 * k * np.arange(num_plans)   # each plan is made from the observation at its start
  np.testing.assert_allclose(out["plans"][0, :, 0, 0, 0, 0], starts + 0.1, atol=1e-6)
  # the frame each action aimed at: action i of the plan made at step s is that plan's frame
  # i - s, 0.1 (i + 1) under perfect tracking; the executed parts of the plans, joined
  assert out["plan_frames"].shape == (B, num_actions, H, W, C)
  np.testing.assert_allclose(out["plan_frames"][0, :, 0, 0, 0], want[1:], atol=1e-6)
  lengths = Pol.segment_lengths(num_actions, replan_every)
  joined = np.concatenate([out["plans"][:, p, :n] for p, n in enumerate(lengths)], axis=1)
  np.testing.assert_array_equal(out["plan_frames"], joined)
  assert out["controls"].shape == (B, num_actions * STRIDE, 7)
  # interpolation inside the first action: 0 -> 0.1 over 4 control steps
  np.testing.assert_allclose(out["controls"][0, :4, 0], [0.025, 0.05, 0.075, 0.1], atol=1e-6)
  assert len(calls) == (1 if num_plans == 1 else (2 if replan_every == 3 else 1))  # traced once per scan


def test_replan_longer_than_horizon_is_rejected():
  fns = _toy_fns([])
  state = {"q": jnp.zeros((B, 6)), "n": jnp.zeros((B,), jnp.int32)}
  with pytest.raises(ValueError, match="exceeds the plan horizon"):
    Pol.run_policy(fns, state, jax.random.PRNGKey(0), num_actions=8,
                   cfg=Pol.ExecutionConfig(frame_stride=STRIDE, replan_every=8))


def test_warm_replans_start_from_the_previous_plan():
  """replan_t_start < 1: the first plan is fresh, every later one is `replan` of the previous
  plan shifted by the actions it ran (its last frame repeated past its end)."""
  calls, seen = [], []
  fns = _toy_fns(calls)

  def replan(x0, video, rng):   # records what it was given; returns it plus 1 (a marker)
    seen.append(video)
    return video + 1.0

  fns = Pol.EpisodeFns(fns.step, fns.observe, fns.arm_joints, fns.plan, fns.actions, replan)
  state = {"q": jnp.zeros((B, 6)), "n": jnp.zeros((B,), jnp.int32)}
  cfg = Pol.ExecutionConfig(frame_stride=STRIDE, replan_every=4, replan_t_start=0.5)
  _, out = Pol.run_policy(fns, state, jax.random.PRNGKey(0), num_actions=8, cfg=cfg)
  plans = np.asarray(out["plans"][0, :, :, 0, 0, 0])          # [2 plans, HORIZON]
  first = 0.1 * np.arange(1, HORIZON + 1)                      # the fresh plan from x0 = 0
  np.testing.assert_allclose(plans[0], first, atol=1e-6)
  shifted = first[np.minimum(np.arange(HORIZON) + 4, HORIZON - 1)]
  np.testing.assert_allclose(plans[1], shifted + 1.0, atol=1e-6)
  np.testing.assert_allclose(Pol.shift_plan(jnp.asarray(first)[None], 4)[0], shifted)
  # the executed parts: the first plan's frames 0-3, then the replan's 0-3
  np.testing.assert_allclose(out["plan_frames"][0, :, 0, 0, 0],
                             np.concatenate([first[:4], shifted[:4] + 1.0]), atol=1e-6)
  with pytest.raises(ValueError, match="EpisodeFns.replan is None"):
    Pol.run_policy(_toy_fns([]), state, jax.random.PRNGKey(0), num_actions=8, cfg=cfg)
  for bad in (0.0, 1.5, True):
    with pytest.raises(ValueError, match="replan_t_start"):
      Pol.ExecutionConfig(replan_t_start=bad).validate()
