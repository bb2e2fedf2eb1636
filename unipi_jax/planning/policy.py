"""Video plan -> actions (paper 3.2) and their execution in a batched environment.

Inverse dynamics runs on consecutive frame pairs of [x0, plan[0], ..., plan[H-1]]:
action i is inferred from (x_i, x_{i+1}) with x_0 the observation the plan was
made from, so H plan frames give H actions.

Timing. Plan frames are `frame_stride` control steps apart (paper A.1: 4), and
one environment step is one control step (one demo frame). The IDM action of
pair i is a 6-joint target + suction meant to bring the arm from the pose seen
in x_i to the one seen in x_{i+1}; it is executed over the `frame_stride`
control steps between them, either
  * "interpolate" (default): the joint target moves linearly from the previous
    target (at the first action: the current arm joints) to the predicted
    target, reaching it at the last of the steps; suction is held; or
  * "hold": the predicted target is held for all steps (the joint controller
    does the interpolation).
Suction is on when the predicted value exceeds 0.5 (paper A.3).

Action spaces (`planning.actions`). A joint-space action is the 6-joint target
+ suction above. A tool-tip action (`action_space="tip"`) is (x, y, z, suction):
the executor first solves IK for the tip position with the tool pointing straight
down at the demos' yaw (`robot.TOOL_YAW`), warm-started from the previous joint
target (at the first action: the current arm joints), then applies the
interpolate/hold logic to that joint target.

Open-loop (the paper's default) executes all H actions of one plan;
closed-loop replans from the current observation every `replan_every` actions
(model-predictive control). Both are pure and scan over the episode.

Warm-started replanning (`replan_t_start` < 1). A fresh plan at every replan is a
new sample: where the instruction leaves the planner a choice it may make a
different one each time, and one wrong choice in any plan fails the episode. With
`replan_t_start` t < 1 a replan starts from the previous plan instead: its frames
not yet reached, shifted to the new start (the last frame repeated past its end,
as the planner's training clips are padded), are noised to level t and denoised
from the current observation (SDEdit, `EpisodeFns.replan`). The new plan keeps the
old one's course where the observation agrees with it and corrects it where it
does not.
"""
from __future__ import annotations

import dataclasses
from typing import Any, Callable, Optional

import jax
import jax.numpy as jnp

from unipi_jax.envs import robot
from unipi_jax.planning import actions as actions_lib

ACTION_MODES = ("interpolate", "hold")


@dataclasses.dataclass(frozen=True)
class ExecutionConfig:
  """How plan-level actions become control steps.

  Attributes:
    frame_stride: control steps per plan frame (= per IDM action).
    action_mode: "interpolate" or "hold" (see module docstring).
    replan_every: actions executed before replanning; >= horizon is open-loop.
    suction_threshold: suction channel value above which suction is on.
    action_space: the plan-level action space (`planning.actions.SPACES`); set
      from the inverse dynamics run that produces the actions.
    ik_iterations: IK iterations per tool-tip action ("tip" space only).
    replan_t_start: closed loop: the noise level in (0, 1] from which a replan denoises the
      previous plan's remainder (`EpisodeFns.replan`); 1 replans from pure noise.
  """
  frame_stride: int = 4
  action_mode: str = "interpolate"
  replan_every: int = 10**9
  suction_threshold: float = 0.5
  action_space: str = actions_lib.LEGACY_SPACE
  ik_iterations: int = 30
  replan_t_start: float = 1.0

  @property
  def space(self) -> actions_lib.ActionSpace:
    return actions_lib.get_space(self.action_space)

  def validate(self) -> "ExecutionConfig":
    actions_lib.get_space(self.action_space)
    if int(self.ik_iterations) < 1:
      raise ValueError(f"ik_iterations={self.ik_iterations!r}; expected >= 1")
    if self.action_mode not in ACTION_MODES:
      raise ValueError(f"action_mode={self.action_mode!r}; expected one of {ACTION_MODES}")
    if int(self.frame_stride) < 1:
      raise ValueError(f"frame_stride={self.frame_stride!r}; expected >= 1")
    if int(self.replan_every) < 1:
      raise ValueError(f"replan_every={self.replan_every!r}; expected >= 1")
    if (isinstance(self.replan_t_start, bool) or not isinstance(self.replan_t_start, (int, float))
        or not 0.0 < float(self.replan_t_start) <= 1.0):
      raise ValueError(f"replan_t_start={self.replan_t_start!r}; expected a noise level in (0, 1]")
    if not 0.0 < float(self.suction_threshold) < 1.0:
      raise ValueError(f"suction_threshold={self.suction_threshold!r}; expected a probability "
                       "in (0, 1)")
    return self


def frame_pairs(first_frame: jax.Array, video: jax.Array) -> tuple[jax.Array, jax.Array]:
  """([B,H,W,C], [B,T,H,W,C]) -> (prev [B,T,H,W,C], next [B,T,H,W,C])."""
  if video.ndim != 5 or first_frame.shape != (video.shape[0], *video.shape[2:]):
    raise ValueError(f"first_frame {first_frame.shape} and video {video.shape}: expected "
                     f"[B,H,W,C] and [B,T,H,W,C]")
  prev = jnp.concatenate([first_frame[:, None], video[:, :-1]], axis=1)
  return prev, video


def infer_actions(idm_apply: Callable, idm_params: Any, first_frame: jax.Array,
                  video: jax.Array) -> jax.Array:
  """Inverse dynamics over consecutive pairs: returns float[B, T, dim].

  `idm_apply(params, prev [N,H,W,C], next [N,H,W,C]) -> float[N, dim]`, frames in
  [-1, 1], returning decoded plan-level actions (`actions.ActionSpace.decode`);
  all B*T pairs go through one batched call.
  """
  prev, nxt = frame_pairs(first_frame, video)
  b, t = video.shape[:2]
  flat = lambda x: x.reshape((b * t,) + x.shape[2:])
  actions = idm_apply(idm_params, flat(prev), flat(nxt))
  return actions.reshape((b, t) + actions.shape[1:])


def joint_targets(prev_target: jax.Array, action: jax.Array, cfg: ExecutionConfig) -> jax.Array:
  """A plan-level action float[..., dim] -> its joint-space action float[..., 7].

  Joint spaces: the action itself. "tip": IK of the tip position with the tool
  top-down at `robot.TOOL_YAW`, warm-started from prev_target float[..., 6].
  """
  space = cfg.space
  if action.shape[-1] != space.dim:
    raise ValueError(f"action shape {action.shape}; expected [..., {space.dim}] for the "
                     f"{space.name!r} action space")
  if not space.is_tip:
    return action
  rot = robot.top_down_rot(jnp.float32(robot.TOOL_YAW))
  solve = lambda tip, q0: robot.ik(tip, rot, q0, iterations=int(cfg.ik_iterations))
  lead = action.shape[:-1]
  q = jax.vmap(solve)(action[..., :3].reshape(-1, 3).astype(jnp.float32),
                      jnp.broadcast_to(prev_target, lead + (6,)).reshape(-1, 6))
  return jnp.concatenate([q.reshape(lead + (6,)).astype(action.dtype), action[..., 3:4]], axis=-1)


def to_env_controls(prev_target: jax.Array, action: jax.Array, cfg: ExecutionConfig):
  """One plan-level action (any space) -> (controls float[S, ..., 7], joint target float[..., 6]).

  The joint target is what the next action warm-starts / interpolates from.
  """
  joint_action = joint_targets(prev_target, action, cfg)
  return control_targets(prev_target, joint_action, cfg), joint_action[..., :6]


def control_targets(prev_target: jax.Array, action: jax.Array, cfg: ExecutionConfig) -> jax.Array:
  """One plan-level action -> `frame_stride` control actions, float[S, ..., 7].

  prev_target is float[..., 6] (joint target before this action). Suction
  becomes exactly 0 or 1.
  """
  s = int(cfg.frame_stride)
  joints, suction = action[..., :6], action[..., 6:7]
  suction = (suction > cfg.suction_threshold).astype(action.dtype)
  if cfg.action_mode == "interpolate":
    frac = (jnp.arange(1, s + 1, dtype=action.dtype) / s).reshape((s,) + (1,) * joints.ndim)
    path = prev_target[None] + frac * (joints - prev_target)[None]
  else:
    path = jnp.broadcast_to(joints[None], (s,) + joints.shape)
  suction = jnp.broadcast_to(suction[None], (s,) + suction.shape)
  return jnp.concatenate([path, suction], axis=-1)


def execute_actions(step_fn: Callable, state: Any, prev_target: jax.Array, actions: jax.Array,
                    cfg: ExecutionConfig, observe: Callable):
  """Runs plan-level actions float[B, K, dim] (dim: 7 joint space, 4 tip space) in the batched env.

  Args:
    step_fn: batched `(state, action [B,7]) -> state`.
    state: batched env state.
    prev_target: float[B, 6], the joint target in force before the first action.
    actions: float[B, K, dim] plan-level actions in `cfg.action_space`.
    cfg: execution settings.
    observe: `state -> obs` called after each plan-level action (e.g. a batched
      render), returning a pytree with batch-leading leaves.

  Returns:
    (state, last joint target [B, 6], observations stacked on axis 1 [B, K, ...],
     control actions actually sent [B, K * frame_stride, 7]).
  """
  def one_action(carry, action):
    st, prev = carry
    controls, target = to_env_controls(prev, action, cfg)    # [S, B, 7], [B, 6]
    st = jax.lax.fori_loop(0, controls.shape[0], lambda i, s_: step_fn(s_, controls[i]), st)
    return (st, target), (observe(st), controls)

  (state, prev_target), (obs, controls) = jax.lax.scan(
      one_action, (state, prev_target), jnp.swapaxes(actions, 0, 1))
  obs = jax.tree.map(lambda x: jnp.swapaxes(x, 0, 1), obs)
  b = actions.shape[0]
  controls = jnp.moveaxis(controls, 2, 0).reshape(b, -1, controls.shape[-1])
  return state, prev_target, obs, controls


def segment_lengths(num_actions: int, replan_every: int) -> list[int]:
  """Actions executed per plan: [k, k, ..., rest] summing to num_actions."""
  k = max(1, min(int(replan_every), int(num_actions)))
  lengths = [k] * (num_actions // k)
  if num_actions % k:
    lengths.append(num_actions % k)
  return lengths


def scan_segments(segment: Callable, carry: Any, rng: jax.Array, lengths: list[int]):
  """Runs `segment(carry, rng, k) -> (carry, out)` for every k of `lengths` (`segment_lengths`):
  the leading equal ones in one `lax.scan`, a shorter last one after it.

  Returns (carry, groups): one `out` pytree per group, leaves [B, segments of the group, ...].
  """
  rngs = jax.random.split(rng, len(lengths))
  groups = []
  n_full = lengths.count(lengths[0]) if len(set(lengths)) > 1 else len(lengths)
  if n_full:
    carry, out = jax.lax.scan(lambda c, r: segment(c, r, lengths[0]), carry, rngs[:n_full])
    groups.append(jax.tree.map(lambda x: jnp.swapaxes(x, 0, 1), out))   # [B, n, ...]
  if n_full < len(lengths):
    carry, out = segment(carry, rngs[-1], lengths[-1])
    groups.append(jax.tree.map(lambda x: x[:, None], out))
  return carry, groups


def join_segments(groups: list, index: int, per_action: bool = False) -> jax.Array:
  """Field `index` of every group joined on axis 1: [B, segments, ...], or with `per_action`
  (fields [B, segments, k, ...]) [B, actions, ...]."""
  parts = [g[index] for g in groups]
  if per_action:
    parts = [p.reshape((p.shape[0], -1) + p.shape[3:]) for p in parts]
  return jnp.concatenate(parts, axis=1)


@dataclasses.dataclass(frozen=True)
class EpisodeFns:
  """Static callables of one batched episode (closures over params and env).

  Attributes:
    step: batched `(state, action [B,7]) -> state`, one control step.
    observe: batched `state -> float[B,H,W,C]` in [-1, 1] (the camera image).
    arm_joints: batched `state -> float[B,6]` current arm joint angles.
    plan: `(first_frame [B,H,W,C], rng) -> video [B,T,H,W,C]`.
    actions: `(first_frame, video) -> float[B,T,dim]` (e.g. `infer_actions`).
    replan: `(first_frame, video [B,T,H,W,C], rng) -> video`, the planner's version of a
      given plan from a new observation (e.g. `planner.denoise_plan` at
      `ExecutionConfig.replan_t_start`); needed for warm-started replanning only.
  """
  step: Callable
  observe: Callable
  arm_joints: Callable
  plan: Callable
  actions: Callable
  replan: Optional[Callable] = None


def shift_plan(video: jax.Array, k: int) -> jax.Array:
  """A plan [B,T,...] made k actions ago, seen from now: frame i is its frame k + i, its last
  frame repeated past its end (how the planner's training clips are padded)."""
  t = video.shape[1]
  return video[:, jnp.minimum(jnp.arange(t) + int(k), t - 1)]


def run_policy(fns: EpisodeFns, state: Any, rng: jax.Array, *, num_actions: int,
               cfg: ExecutionConfig):
  """Plans and acts for `num_actions` plan-level actions; open- or closed-loop.

  Each plan covers the planner's horizon T from the current observation; the
  first `cfg.replan_every` of its actions are executed, then the policy replans
  (`replan_every >= num_actions`: one plan, open-loop). Pure and jittable.

  Returns:
    (final state, dict with
      "frames": float[B, num_actions + 1, H, W, C] observations at plan-frame times
                (index 0 = x0),
      "plans": float[B, num_plans, T, H, W, C] every plan made,
      "plan_actions": float[B, num_plans, T, dim] decoded IDM outputs of every plan,
      "plan_frames": float[B, num_actions, H, W, C] the plan frame each action aimed at (the
                     executed part of each plan, joined: what the closed loop followed),
      "controls": float[B, num_actions * frame_stride, 7] control actions sent).
  """
  cfg = cfg.validate()
  lengths = segment_lengths(num_actions, cfg.replan_every)
  warm = float(cfg.replan_t_start) < 1.0 and len(lengths) > 1
  if warm and fns.replan is None:
    raise ValueError(f"replan_t_start={cfg.replan_t_start} warm-starts the replans from the "
                     "previous plan; EpisodeFns.replan is None (expected the planner's "
                     "denoise-a-given-plan function)")

  def make_plan(x0, seg_rng, last):
    if not warm:
      return fns.plan(x0, seg_rng)
    video, first = last
    # every plan after the first: the previous plan's remainder (it ran lengths[0] actions)
    return jax.lax.cond(first, lambda: fns.plan(x0, seg_rng),
                        lambda: fns.replan(x0, shift_plan(video, lengths[0]), seg_rng))

  def segment(carry, seg_rng, k):
    state, prev, last = carry
    x0 = fns.observe(state)
    video = make_plan(x0, seg_rng, last)
    if k > video.shape[1]:
      raise ValueError(f"replan_every={k} exceeds the plan horizon {video.shape[1]}")
    acts = fns.actions(x0, video)
    state, prev, frames, controls = execute_actions(
        fns.step, state, prev, acts[:, :k], cfg, fns.observe)
    last = (video, jnp.zeros((), bool)) if warm else last
    return (state, prev, last), (video, acts, frames, controls, video[:, :k])

  x_first = fns.observe(state)
  last = ()
  if warm:   # the plan shape, without planning: the first segment plans afresh
    shape = jax.eval_shape(fns.plan, x_first, rng)
    last = (jnp.zeros(shape.shape, shape.dtype), jnp.ones((), bool))
  carry, groups = scan_segments(segment, (state, fns.arm_joints(state), last), rng, lengths)
  video, acts = join_segments(groups, 0), join_segments(groups, 1)
  frames = jnp.concatenate([x_first[:, None], join_segments(groups, 2, per_action=True)], axis=1)
  controls = join_segments(groups, 3, per_action=True)
  return carry[0], {"frames": frames, "plans": video, "plan_actions": acts,
                    "plan_frames": join_segments(groups, 4, per_action=True),
                    "controls": controls}
