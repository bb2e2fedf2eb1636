"""Policies that act from a context of recent observations (the Table 1 baselines).

UniPi plans a video from one observation and reads its actions off the plan
(`planning.policy.run_policy`). The behaviour-cloning baselines instead map the
last `context` observations (camera frames and arm joint states at plan-frame
times, `frame_stride` control steps apart, oldest first) and the instruction to
the next `horizon` plan-level actions; the first `execute_every` of them are
executed through the same executor as UniPi's actions
(`policy.execute_actions`: same action space, IK, interpolation and suction
threshold), then the policy predicts again from the updated context:

  * Transformer BC: horizon 1, execute_every 1 (a prediction every plan frame);
  * Image + TT: horizon 8, execute_every 8 by default (action chunks);
  * state-based diffusion: one prediction of the whole horizon from x0, executed
    open loop (execute_every >= num_actions), as UniPi's plans are.

Before an episode has `context` observations, the first one fills the missing
slots (the training examples are cut the same way, `training.baselines`).
Everything is pure and scans over the episode.
"""
from __future__ import annotations

import dataclasses
from typing import Any, Callable

import jax
import jax.numpy as jnp

from unipi_jax.planning import policy as policy_lib


@dataclasses.dataclass(frozen=True)
class ContextFns:
  """Static callables of one batched baseline episode.

  Attributes:
    step: batched `(state, action [B,7]) -> state`, one control step.
    observe: batched `state -> float[B,H,W,C]` in [-1, 1] (the camera image).
    arm_joints: batched `state -> float[B,6]` current arm joint angles.
    act: `(frames [B,C,H,W,3], joints [B,C,6], rng) -> float[B,K,dim]`, the next K
      plan-level actions decoded into the execution's action space.
  """
  step: Callable
  observe: Callable
  arm_joints: Callable
  act: Callable


def initial_context(obs: jax.Array, context: int) -> jax.Array:
  """[B, ...] -> [B, context, ...]: the first observation in every slot."""
  return jnp.broadcast_to(obs[:, None], (obs.shape[0], context) + obs.shape[1:])


def push_context(ctx: jax.Array, new: jax.Array) -> jax.Array:
  """Appends new [B, K, ...] to ctx [B, C, ...] and keeps the newest C (oldest first)."""
  c = ctx.shape[1]
  return jnp.concatenate([ctx, new], axis=1)[:, -c:]


def run_context_policy(fns: ContextFns, state: Any, rng: jax.Array, *, num_actions: int,
                       context: int, execute_every: int, cfg: policy_lib.ExecutionConfig):
  """Acts for `num_actions` plan-level actions from a rolling observation context; pure.

  Returns:
    (final state, dict with
      "frames": float[B, num_actions + 1, H, W, C] observations at plan-frame times
                (index 0 = x0),
      "plan_actions": float[B, num_predictions, K, dim] every prediction made,
      "controls": float[B, num_actions * frame_stride, 7] control actions sent).
  """
  cfg = cfg.validate()
  if int(context) < 1 or int(execute_every) < 1:
    raise ValueError(f"context={context}, execute_every={execute_every}: expected >= 1 each")
  lengths = policy_lib.segment_lengths(num_actions, execute_every)
  observe = lambda st: (fns.observe(st), fns.arm_joints(st))

  def segment(carry, seg_rng, k):
    state, prev, frames_ctx, joints_ctx = carry
    acts = fns.act(frames_ctx, joints_ctx, seg_rng)
    if k > acts.shape[1]:
      raise ValueError(f"execute_every={k} exceeds the {acts.shape[1]} actions predicted at once")
    state, prev, (frames, joints), controls = policy_lib.execute_actions(
        fns.step, state, prev, acts[:, :k], cfg, observe)
    carry = (state, prev, push_context(frames_ctx, frames), push_context(joints_ctx, joints))
    return carry, (acts, frames, controls)

  x0, q0 = observe(state)
  carry = (state, fns.arm_joints(state), initial_context(x0, context), initial_context(q0, context))
  carry, groups = policy_lib.scan_segments(segment, carry, rng, lengths)
  frames = policy_lib.join_segments(groups, 1, per_action=True)
  return carry[0], {"frames": jnp.concatenate([x0[:, None], frames], axis=1),
                    "plan_actions": policy_lib.join_segments(groups, 0),
                    "controls": policy_lib.join_segments(groups, 2, per_action=True)}
