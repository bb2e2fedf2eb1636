"""Jit-compiled batched rollouts: B fresh scenes, plan, act in MJX, check success.

One batch of episodes is one jitted function of (goals [B, G], episode keys
[B], instruction tokens [B, L]): reset B scenes with the given goals (vmap),
plan and act (`planning.run_policy`, `lax.scan` over plans and actions) and
evaluate the task's success on the final state. Goals are drawn and tokenised
on the host, so every batch of every split has the same shapes (one compile).
Episode i uses the key fold_in(key(seed), i), the demo generator's convention.
The oracle rollout uses the same reset and success check and scans the
scripted oracle over the episode's control steps, so the harness can be
checked against the oracle's own success.

Frames are recorded every `frame_stride` control steps (the plan's frame
times), x0 first, for the plan-beside-rollout GIFs.
"""
from __future__ import annotations

import dataclasses
import time
from typing import Callable, Optional

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np

from unipi_jax.models.frames import to_float, to_uint8
from unipi_jax.planning import actions as actions_lib
from unipi_jax.planning import context_policy
from unipi_jax.planning import planner as planner_lib
from unipi_jax.planning import policy as policy_lib


@flax.struct.dataclass
class Rollout:
  """Outcome of a batch of episodes (arrays with leading batch dim B).

  Attributes:
    success: bool[B] task success on the final state.
    goal: int32[B, G] the instruction goals (the env's `goal_table` rows).
    frames: uint8[B, N + 1, H, W, 3] observations every `frame_stride` control steps.
    plans: uint8[B, P, T, H, W, 3] the video plans made (P = 0 for the oracle).
    controls: float32[B, S, 7] the control actions sent to the environment.
    progress: bool[B, K] the env's task-progress flags on the final state
      (`env.progress`, stages `env.PROGRESS_STAGES`; K = 0 for an env without them).
    plan_frames: uint8[B, N, H, W, 3] the plan frame each action aimed at, the executed
      part of every plan joined (UniPi's episodes; None for other policies). Open loop it is
      the first plan; closed loop it shows the replanned frames the executor followed.
  """
  success: jax.Array
  goal: jax.Array
  frames: jax.Array
  plans: jax.Array
  controls: jax.Array
  progress: jax.Array
  plan_frames: Optional[jax.Array] = None


def final_progress(env, final) -> jax.Array:
  """bool[B, K]: `env.progress` of each final state (K = len(env.PROGRESS_STAGES), maybe 0)."""
  return jax.vmap(env.progress)(final).astype(bool)


@dataclasses.dataclass(frozen=True)
class UniPiAgent:
  """Static structure of a trained UniPi policy.

  Attributes:
    planner: the planner's `PlannerModels`.
    idm_apply: `(params, prev [N, H, W, C], next [N, H, W, C]) -> float[N, dim]`, inverse
      dynamics decoded into `execution.action_space` (`idm_pair_apply`).
    coarse: sampling settings of the coarse stage.
    tsr: sampling settings of the temporal-SR stage.
    execution: how plan-level actions become control steps (open/closed loop).
  """
  planner: planner_lib.PlannerModels
  idm_apply: Callable
  coarse: planner_lib.SampleConfig
  tsr: planner_lib.SampleConfig
  execution: policy_lib.ExecutionConfig


def sample_goals(goals: np.ndarray, num: int, seed: int, kinds: np.ndarray,
                 fractions=None) -> np.ndarray:
  """`num` goals of a split (host), stratified by goal kind: kind k (in index order, kinds
  with goals only) gets round(num * (f_0 + .. + f_k)) - round(num * (f_0 + .. + f_{k-1}))
  episodes, each drawn uniformly from the split's goals of that kind; then shuffled.

  `kinds` int[N] is `env.goal_kinds(goals)`; `fractions` (one per kind present, default
  equal) sum to 1. Stratifying keeps every kind's column populated (paint_place's splits
  have far more Relation than Place instructions).
  """
  goals = np.asarray(goals, np.int32)
  if goals.ndim != 2 or not len(goals):
    raise ValueError(f"goals has shape {goals.shape}; expected [N >= 1, G]")
  kinds = np.asarray(kinds).reshape(-1)
  if kinds.shape != (len(goals),):
    raise ValueError(f"kinds has shape {kinds.shape}; expected [{len(goals)}], one per goal")
  present = sorted(set(kinds.tolist()))
  fractions = [1.0 / len(present)] * len(present) if fractions is None else list(fractions)
  if len(fractions) != len(present):
    raise ValueError(f"{len(fractions)} fractions for {len(present)} goal kinds {present}")
  rng = np.random.default_rng(seed)
  bounds = [int(round(num * sum(fractions[:i]))) for i in range(len(present))] + [num]
  parts = []
  for i, k in enumerate(present):
    pool, n = goals[kinds == k], bounds[i + 1] - bounds[i]
    if n > 0:
      parts.append(pool[rng.integers(0, len(pool), n)])
  drawn = np.concatenate(parts) if parts else np.zeros((0, goals.shape[1]), np.int32)
  return drawn[rng.permutation(num)]


# the instruction splits of Table 1: their scenes do not depend on which splits an evaluation runs
NAMED_SPLITS = ("seen", "novel")


def split_seed(seed: int, split, index: int) -> int:
  """The seed of split `split`'s scenes in an evaluation of seed `seed`, where it is the
  `index`-th split run: seed + 1000 k, k the split's place in `NAMED_SPLITS` ("seen" 0,
  "novel" 1), so `splits=("novel",)` draws the novel scenes of the seen-and-novel run of the
  same seed; any other split (None, an env's own) takes k = `index`."""
  k = NAMED_SPLITS.index(split) if split in NAMED_SPLITS else int(index)
  return int(seed) + 1000 * k


def draw_goals(env, split, num: int, seed: int) -> np.ndarray:
  """`num` goals of the env's instruction split `split` (None: its config's), stratified by
  `env.goal_kinds` (`sample_goals`); checked by `env.check_goals`. Host."""
  table = split_goals(env, split)
  drawn = sample_goals(table, num, seed, env.goal_kinds(table))
  env.check_goals(drawn)
  return drawn


def encode_goals(tokenizer, goals: np.ndarray, max_len: int, instruction: Callable) -> dict:
  """{"text_ids": int32[B, L], "text_mask": bool[B, L]} of the goals' sentences
  (`instruction(goal) -> str`, the env's; host)."""
  ids, mask = tokenizer.encode([instruction(g) for g in goals], max_len)
  return {"text_ids": np.asarray(ids, np.int32), "text_mask": np.asarray(mask, bool)}


def idm_pair_apply(idm_module, action_space: str = "joints_raw") -> Callable:
  """`idm_apply(params, frames)` -> the policy's `(params, prev, next)` convention.

  The outputs are decoded into plan-level actions of `action_space` (the IDM
  run's `idm.action_space`, see `planning.actions`).
  """
  space = actions_lib.get_space(action_space)

  def apply(params, prev, nxt):
    return space.decode(idm_module.apply({"params": params}, jnp.stack([prev, nxt], axis=-4)))
  return apply


def _observe(env):
  return lambda states: to_float(jax.vmap(env.render)(states))


def unipi_episodes(env, agent: UniPiAgent, params: dict, goal: jax.Array, keys: jax.Array,
                   text: dict, tsr_text: dict, *, num_actions: int,
                   float_plans: bool = False) -> Rollout:
  """B UniPi episodes; pure (jit it with env, agent and num_actions static).

  Args:
    env: the environment (static structure; `step`, `render`, `arm_qpos`, `success`).
    agent: the policy's static structure.
    params: {"coarse", "tsr", "idm"} parameters.
    goal: int32[B, G] the instruction of each scene.
    keys: [B] PRNG keys, one per episode (`episode_keys`): the scene is
      `env.reset(key, goal)`, as in the demo generator.
    text, tsr_text: the instructions' tokens for the coarse and TSR models
      ({"text_ids", "text_mask"}, batch B; see `encode_goals`).
    num_actions: plan-level actions executed (x frame_stride control steps).
    float_plans: `plans` as the sampler made them (float32 in [-1, 1], what the inverse
      dynamics read) instead of uint8, to store them (`eval.stored_plans`).
  """
  states = jax.vmap(env.reset)(keys, goal)
  r_plan = jax.random.fold_in(keys[0], 1 << 20)
  plan = lambda x0, r: planner_lib.sample_plan(
      params["coarse"], params.get("tsr"), x0, text, r, models=agent.planner,
      coarse=agent.coarse, tsr=agent.tsr, tsr_text=tsr_text)
  fns = policy_lib.EpisodeFns(
      step=jax.vmap(env.step), observe=_observe(env), arm_joints=jax.vmap(env.arm_qpos),
      plan=plan,
      actions=lambda x0, v: policy_lib.infer_actions(agent.idm_apply, params["idm"], x0, v),
      replan=warm_replan(agent, params, text, tsr_text))
  final, out = policy_lib.run_policy(fns, states, r_plan, num_actions=num_actions,
                                     cfg=agent.execution)
  return Rollout(success=jax.vmap(env.success)(final), goal=goal,
                 frames=to_uint8(out["frames"]),
                 plans=out["plans"] if float_plans else to_uint8(out["plans"]),
                 controls=out["controls"], progress=final_progress(env, final),
                 plan_frames=to_uint8(out["plan_frames"]))


def warm_replan(agent: UniPiAgent, params: dict, text: dict, tsr_text: dict) -> Callable:
  """The closed loop's warm-started replan `(x0, shifted plan, rng) -> plan`: the planner's
  SDEdit (`planner.denoise_plan`) of the previous plan's remainder from the current
  observation, from noise level `agent.execution.replan_t_start`. Each stage takes the share
  t_start of its sampling steps (at least 1): the chain spans [t_start, 0] at the spacing of a
  fresh plan."""
  t = float(agent.execution.replan_t_start)
  part = lambda cfg: dataclasses.replace(cfg, num_steps=max(1, round(int(cfg.num_steps) * t)))
  return lambda x0, video, r: planner_lib.denoise_plan(
      params["coarse"], params.get("tsr"), x0, text, video, r, models=agent.planner,
      t_start=t, coarse=part(agent.coarse), tsr=part(agent.tsr) if agent.tsr else None,
      tsr_text=tsr_text)


def oracle_episodes(env, goal: jax.Array, keys: jax.Array, *, num_steps: int, frame_stride: int,
                    oracle_action: Callable) -> Rollout:
  """B episodes of the scripted oracle with the same reset and success check; pure.

  `oracle_action(state) -> float[7]` (one scene); `num_steps` control steps, a
  multiple of `frame_stride`.
  """
  if num_steps % frame_stride:
    raise ValueError(f"num_steps={num_steps} is not a multiple of frame_stride={frame_stride}")
  batch_size = goal.shape[0]
  states = jax.vmap(env.reset)(keys, goal)
  render = jax.vmap(env.render)

  def control(st, _):
    action = jax.vmap(oracle_action)(st)
    return jax.vmap(env.step)(st, action), action

  def block(st, _):
    st, actions = jax.lax.scan(control, st, None, length=frame_stride)
    return st, (render(st), actions)

  final, (frames, actions) = jax.lax.scan(block, states, None, length=num_steps // frame_stride)
  frames = jnp.concatenate([render(states)[:, None], jnp.swapaxes(frames, 0, 1)], axis=1)
  controls = jnp.moveaxis(actions.reshape((-1,) + actions.shape[2:]), 0, 1)
  h, w = frames.shape[2:4]
  return Rollout(success=jax.vmap(env.success)(final), goal=goal, frames=frames,
                 plans=jnp.zeros((batch_size, 0, 0, h, w, 3), jnp.uint8), controls=controls,
                 progress=final_progress(env, final))


def idm_oracle_episodes(env, idm_apply: Callable, idm_params, goal: jax.Array, keys: jax.Array, *,
                        num_actions: int, execution: policy_lib.ExecutionConfig,
                        oracle_action: Callable) -> Rollout:
  """B episodes of the inverse dynamics reading the scripted oracle's video; pure.

  A perfect planner: the "plan" is the oracle's own rendered video of the
  scene (frames every `execution.frame_stride` control steps after x0), the
  IDM infers an action from each pair of consecutive frames, and the actions
  are executed open-loop from the same reset, exactly as UniPi executes its
  plans. Its success isolates the IDM (and the execution convention) from the
  video model. `plans` holds the oracle video, [B, 1, num_actions, H, W, 3].
  """
  stride = int(execution.frame_stride)
  ref = oracle_episodes(env, goal, keys, num_steps=num_actions * stride, frame_stride=stride,
                        oracle_action=oracle_action)
  return video_episodes(env, idm_apply, idm_params, goal, keys, to_float(ref.frames[:, 1:]),
                        execution=execution)


def video_episodes(env, idm_apply: Callable, idm_params, goal: jax.Array, keys: jax.Array,
                   video: jax.Array, *, execution: policy_lib.ExecutionConfig) -> Rollout:
  """B episodes executing a given video open loop, as UniPi executes its plan; pure.

  From the reset `env.reset(key, goal)`, the inverse dynamics reads an action off
  each pair of consecutive frames of (x0, video) and the T actions run through
  the executor (`planning.policy.execute_actions`), exactly as an open-loop
  UniPi episode executes its plan. `video`: float[B, T, H, W, 3] in [-1, 1] (the
  oracle's rendered video for `idm_oracle_episodes`, a stored plan for
  `eval.stored_plans`). `plans` holds the video as uint8, [B, 1, T, H, W, 3].
  """
  states = jax.vmap(env.reset)(keys, goal)
  x0 = _observe(env)(states)
  actions = policy_lib.infer_actions(idm_apply, idm_params, x0, video)
  final, _, frames, controls = policy_lib.execute_actions(
      jax.vmap(env.step), states, jax.vmap(env.arm_qpos)(states), actions, execution,
      _observe(env))
  frames = jnp.concatenate([x0[:, None], frames], axis=1)
  return Rollout(success=jax.vmap(env.success)(final), goal=goal,
                 frames=to_uint8(frames), plans=to_uint8(video)[:, None],
                 controls=controls, progress=final_progress(env, final))


def context_episodes(env, act: Callable, params, goal: jax.Array, keys: jax.Array, text: dict, *,
                     num_actions: int, context: int, execute_every: int,
                     execution: policy_lib.ExecutionConfig) -> Rollout:
  """B episodes of a context policy (the Table 1 baselines, `planning.context_policy`); pure.

  `act(params, frames [B,C,H,W,3], joints [B,C,6], text, rng) -> float[B,K,dim]` returns
  decoded plan-level actions of `execution.action_space`; the same reset, executor and
  success check as UniPi's episodes. `plans` is empty ([B, 0, 0, H, W, 3]).
  """
  states = jax.vmap(env.reset)(keys, goal)
  r_act = jax.random.fold_in(keys[0], 1 << 20)
  fns = context_policy.ContextFns(
      step=jax.vmap(env.step), observe=_observe(env), arm_joints=jax.vmap(env.arm_qpos),
      act=lambda frames, joints, r: act(params, frames, joints, text, r))
  final, out = context_policy.run_context_policy(
      fns, states, r_act, num_actions=num_actions, context=context, execute_every=execute_every,
      cfg=execution)
  frames = to_uint8(out["frames"])
  h, w = frames.shape[2:4]
  return Rollout(success=jax.vmap(env.success)(final), goal=goal, frames=frames,
                 plans=jnp.zeros((goal.shape[0], 0, 0, h, w, 3), jnp.uint8),
                 controls=out["controls"], progress=final_progress(env, final))


def episode_keys(seed: int, indices: np.ndarray) -> jax.Array:
  """Key of episode i = fold_in(key(seed), i), the demo generator's convention."""
  base = jax.random.key(seed)
  return jax.vmap(lambda i: jax.random.fold_in(base, i))(jnp.asarray(indices, jnp.int32))


@dataclasses.dataclass(frozen=True)
class BoundJit:
  """A jitted function with its leading arguments bound (e.g. the parameters).

  Calls run `fn(*bound, *args)`; `lower(*args)` lowers the same program without
  running it (`.compile()` on the result fills the persistent compilation cache).
  """
  fn: Callable
  bound: tuple = ()

  def __call__(self, *args, **kwargs):
    return self.fn(*self.bound, *args, **kwargs)

  def lower(self, *args, **kwargs):
    return self.fn.lower(*self.bound, *args, **kwargs)


def run_batches(episode_fn: Callable, goals: np.ndarray, batch_size: int, seed: int,
                encode: Callable = lambda g: {}, lower_only: bool = False,
                progress: Optional[Callable] = None) -> Rollout:
  """Runs `episode_fn(goal [B,G], keys [B], **encode(goal))` over all goals in batches of B.

  Episode i (the i-th goal) uses `episode_keys(seed, i)`. The last batch is
  padded by repeating its last goal (fixed shapes, one compile); padded
  episodes are dropped. Returns host numpy arrays. With `lower_only`, returns
  `episode_fn.lower(...)` of the first batch instead (the one program every
  batch runs; `episode_fn` must then be a `BoundJit`). `progress(done, total,
  seconds)` is called after each batch (e.g. to print progress).
  """
  goals = np.asarray(goals, np.int32)
  t0 = time.perf_counter()
  if len(goals) < 1 or batch_size < 1:
    raise ValueError(f"{len(goals)} goals, batch_size={batch_size}: expected >= 1 each")
  outs = []
  for i in range(0, len(goals), batch_size):
    g = goals[i:i + batch_size]
    g = np.concatenate([g, np.repeat(g[-1:], batch_size - len(g), 0)])
    keys = episode_keys(seed, np.arange(i, i + batch_size))
    if lower_only:
      return episode_fn.lower(jnp.asarray(g), keys, **encode(g))
    outs.append(jax.device_get(episode_fn(jnp.asarray(g), keys, **encode(g))))
    if progress is not None:
      progress(min(i + batch_size, len(goals)), len(goals), time.perf_counter() - t0)
  return jax.tree.map(lambda *x: np.concatenate(x, axis=0)[:len(goals)], *outs)


def split_goals(env, name) -> np.ndarray:
  """int32[N, G] goals of the env's instruction split `name` (None: its config's)."""
  return np.asarray(env.goal_table(name), np.int32)
