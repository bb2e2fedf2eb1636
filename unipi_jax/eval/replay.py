"""The demos' plan-level labels replayed through the executor (a perfect planner and IDM).

The oracle runs from each fresh reset; its actions at control steps
k * frame_stride + action_offset (the inverse dynamics' labels, in the IDM run's
action space) are executed open-loop through `policy.execute_actions` from the
same reset, optionally perturbed (`Perturbation`: joint noise, a tool-tip bias
in z). The ceiling of any UniPi policy with this executor; the ladder's replay
and sensitivity rungs and the `replay` policy of `eval.policies` run it.
"""
from __future__ import annotations

import dataclasses
from typing import Callable, Optional

import jax
import jax.numpy as jnp

from unipi_jax.envs import robot
from unipi_jax.eval import rollout as rollout_lib
from unipi_jax.eval import workdir as workdir_lib
from unipi_jax.models.frames import to_uint8
from unipi_jax.planning import policy as policy_lib
from unipi_jax.planning.actions import space_of_config

NOISE_SALT = 0x5EED   # folded into an episode's key for its joint noise
_REPLAY_CACHE: dict = {}   # replay_setup's programs: one for the replay and every perturbation


@dataclasses.dataclass(frozen=True)
class Perturbation:
  """An error added to the replayed labels.

  Attributes:
    joint_noise: standard deviation (rad) of Gaussian noise on the 6 joint targets.
    tip_bias_z: tool-tip offset in z (m), applied through IK for joint actions.
  """
  joint_noise: float = 0.0
  tip_bias_z: float = 0.0

  @property
  def name(self) -> str:
    if self.joint_noise and self.tip_bias_z:
      return f"joint noise σ {self.joint_noise:g} rad, tip {1000 * self.tip_bias_z:+g} mm"
    if self.joint_noise:
      return f"joint noise σ {self.joint_noise:g} rad"
    if self.tip_bias_z:
      return f"tip {1000 * self.tip_bias_z:+g} mm (z)"
    return "none"


def perturb_labels(labels: jax.Array, keys: jax.Array, joint_noise, tip_bias_z, space,
                   ik_iterations: int = 12) -> jax.Array:
  """Adds a tip bias in z and joint noise to plan-level labels float[B, N, dim]; pure.

  joint_noise and tip_bias_z may be traced scalars (one program for all values).
  Joint spaces: the biased target is IK(fk(q) + (0, 0, bias)) top-down at
  `robot.TOOL_YAW`, warm-started at q (q itself where the bias is 0), then
  noise N(0, joint_noise^2) from fold_in(key_b, NOISE_SALT) on the 6 joints.
  "tip": the bias is added to z; joint noise does not apply (ValueError when
  it is a Python number > 0).
  """
  if space.is_tip:
    if isinstance(joint_noise, (int, float)) and joint_noise > 0:
      raise ValueError(f"joint_noise={joint_noise}: joint noise needs a joint action space, "
                       f"not {space.name!r}")
    return labels.at[..., 2].add(jnp.asarray(tip_bias_z, labels.dtype))
  b, n = labels.shape[:2]
  q = labels[..., :6]
  rot = robot.top_down_rot(jnp.float32(robot.TOOL_YAW))
  dz = jnp.asarray(tip_bias_z, jnp.float32)

  def bias_one(qi):
    tip, _ = robot.fk(qi)
    return robot.ik(tip + jnp.stack([0.0, 0.0, dz]), rot, qi, iterations=ik_iterations)

  biased = jax.vmap(bias_one)(q.reshape(-1, 6).astype(jnp.float32)).reshape(q.shape)
  q = jnp.where(dz != 0, biased.astype(q.dtype), q)
  noise = jax.vmap(lambda k: jax.random.normal(jax.random.fold_in(k, NOISE_SALT), (n, 6)))(keys)
  q = q + jnp.asarray(joint_noise, q.dtype) * noise.astype(q.dtype)
  return jnp.concatenate([q, labels[..., 6:]], axis=-1)


def demo_labels(controls: jax.Array, frame_stride: int, action_offset: int, num_actions: int):
  """Plan-level demo actions float[B, num_actions, 7]: control step k * stride + offset."""
  return controls[:, action_offset::frame_stride][:, :num_actions]


def replay_episodes(env, goal: jax.Array, keys: jax.Array, joint_noise=0.0, tip_bias_z=0.0, *,
                    num_actions: int, execution, action_offset: int, oracle_action: Callable,
                    render: bool = True) -> rollout_lib.Rollout:
  """B episodes replaying the demos' plan-level labels through the executor; pure.

  The oracle runs from the reset of each scene (`env.reset(key, goal)`, as the
  demos do) for num_actions * frame_stride control steps; its actions at steps
  k * frame_stride + action_offset are the labels the IDM is trained on, turned
  into `execution.action_space` targets, perturbed (`perturb_labels`) and
  executed open-loop from the same reset. With `render`, frames (x0 then one
  per plan action) and the oracle's video (as `plans`) are recorded for GIFs;
  without, both have no frames (the rung's physics only).
  """
  stride = int(execution.frame_stride)
  if not 0 <= action_offset < stride:
    raise ValueError(f"action_offset={action_offset}; expected 0 <= offset < frame_stride={stride}")
  steps = num_actions * stride
  states = jax.vmap(env.reset)(keys, goal)
  h, w = env.config.height, env.config.width
  if render:
    ref = rollout_lib.oracle_episodes(env, goal, keys, num_steps=steps, frame_stride=stride,
                                      oracle_action=oracle_action)
    controls, video = ref.controls, ref.frames
  else:
    def control(st, _):
      a = jax.vmap(oracle_action)(st)
      return jax.vmap(env.step)(st, a), a
    _, acts = jax.lax.scan(control, states, None, length=steps)
    controls, video = jnp.swapaxes(acts, 0, 1), jnp.zeros((goal.shape[0], 0, h, w, 3), jnp.uint8)
  space = execution.space
  labels = space.labels(demo_labels(controls, stride, action_offset, num_actions))
  labels = perturb_labels(labels, keys, joint_noise, tip_bias_z, space)
  observe = rollout_lib._observe(env) if render else (lambda st: jnp.zeros((goal.shape[0], 0)))
  final, _, frames, sent = policy_lib.execute_actions(
      jax.vmap(env.step), states, jax.vmap(env.arm_qpos)(states), labels, execution, observe)
  if render:
    frames = jnp.concatenate([video[:, :1], to_uint8(frames)], axis=1)
    plans = video[:, None, 1:]
  else:
    frames = plans = jnp.zeros((goal.shape[0], 0, h, w, 3), jnp.uint8)
    plans = plans[:, None]
  return rollout_lib.Rollout(success=jax.vmap(env.success)(final), goal=goal, frames=frames,
                             plans=plans, controls=sent,
                             progress=rollout_lib.final_progress(env, final))


def replay_episode_fn(env, execution, action_offset: int, num_actions: int,
                      render: bool = True) -> rollout_lib.BoundJit:
  """jit((noise, bias, goal, keys) -> Rollout), noise = bias = 0 bound (a BoundJit).

  `with_perturbation(fn, p)` rebinds the noise and bias; the program is the same
  for every perturbation (they are array arguments).
  """
  execution = execution.validate()
  if num_actions * execution.frame_stride > env.config.episode_length:
    raise ValueError(f"num_actions={num_actions} x frame_stride={execution.frame_stride} exceeds "
                     f"episode_length={env.config.episode_length}")
  if not 0 <= action_offset < execution.frame_stride:
    raise ValueError(f"action_offset={action_offset}; expected 0 <= offset < "
                     f"frame_stride={execution.frame_stride}")
  fn = jax.jit(lambda noise, bias, goal, keys: replay_episodes(
      env, goal, keys, noise, bias, num_actions=num_actions, execution=execution,
      action_offset=action_offset, oracle_action=env.oracle_action,
      render=render))
  return rollout_lib.BoundJit(fn, (jnp.float32(0.0), jnp.float32(0.0)))


def with_perturbation(fn: rollout_lib.BoundJit, p: Perturbation) -> rollout_lib.BoundJit:
  """`fn` of `replay_episode_fn` with the noise and bias of `p` bound (the same program)."""
  if p.joint_noise < 0:
    raise ValueError(f"joint_noise={p.joint_noise}; expected >= 0")
  return rollout_lib.BoundJit(fn.fn, (jnp.float32(p.joint_noise), jnp.float32(p.tip_bias_z)))


def replay_setup(paths: dict, *, frame_stride: Optional[int] = None,
                 action_offset: Optional[int] = None, action_space: Optional[str] = None,
                 render: bool = True,
                 action_mode: str = "interpolate"):
  """(env, episode fn, settings) of the replay on the environment of a workdir's `paths`.

  frame_stride, action_offset and the action space default to the workdir's IDM
  run (its frame_gap, action_offset, action space), else 4, stride - 1 and the
  joint-space action the demos store. The executor is open-loop with `action_mode`.
  """
  env = workdir_lib.env_from_dataset(paths[workdir_lib.DATA])
  cfg = workdir_lib.idm_config(paths[workdir_lib.IDM])
  key = (workdir_lib.manifest_text(paths[workdir_lib.DATA]), frame_stride, action_offset, action_space, render, action_mode,
         None if cfg is None else cfg.to_json())
  if key in _REPLAY_CACHE:
    return _REPLAY_CACHE[key]
  if cfg is not None:
    frame_stride = frame_stride or int(cfg.idm.frame_gap)
    action_offset = int(cfg.idm.action_offset) if action_offset is None else action_offset
    if action_space is None:
      action_space = space_of_config(cfg).name
  frame_stride = frame_stride or 4
  action_offset = frame_stride - 1 if action_offset is None else action_offset
  execution = policy_lib.ExecutionConfig(frame_stride=frame_stride, action_mode=action_mode)
  if action_space is not None:
    execution = dataclasses.replace(execution, action_space=action_space)
  execution = execution.validate()
  n = -(-env.config.episode_length // frame_stride)
  fn = replay_episode_fn(env, execution, action_offset, n, render=render)
  settings = {"frame_stride": frame_stride, "action_offset": action_offset,
              "action_space": execution.action_space, "plan_actions": n,
              "execution": str(execution)}
  _REPLAY_CACHE[key] = (env, fn, settings)
  return env, fn, settings
