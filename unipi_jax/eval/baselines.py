"""The Table 1 baselines as policies: a trained `bc` / `diffuser` run -> its act function.

  trained = load_trained("runs/table1/image_bc/policy")
  act, context, execute_every, execution = baseline_policy(trained, options)

`act(params, frames [B,C,H,W,3], joints [B,C,6], text, rng) -> float[B,K,dim]` gives
decoded plan-level actions in the run's action space, executed by UniPi's executor
through `planning.context_policy`:

  bc        the transformer on the last `bc.context` observations (frames in [-1, 1],
            or the arm joint angles); `bc.execute_every` of its `bc.horizon` actions
            are executed before it predicts again.
  diffuser  the U-Net samples the next `video.num_frames` actions from the newest
            frame and the text (DDIM / ancestral as `options.coarse_sampling` says,
            text-only classifier-free guidance), executed open loop unless the
            execution replans.
"""
from __future__ import annotations

import dataclasses
from typing import Callable

from unipi_jax import diffusion
from unipi_jax.diffusion.guidance import null_text
from unipi_jax.planning import actions as actions_lib
from unipi_jax.planning import policy as policy_lib
from unipi_jax.planning.planner import SampleConfig
from unipi_jax.training import baselines
from unipi_jax.training.steps import noise_schedule

KINDS = baselines.KINDS
OPEN_LOOP = policy_lib.ExecutionConfig().replan_every


def execution_of(trained, execution: policy_lib.ExecutionConfig) -> policy_lib.ExecutionConfig:
  """`execution` with the run's plan-frame stride (`video.start_stride`) and action space."""
  return dataclasses.replace(execution, frame_stride=int(trained.config.video.start_stride),
                             action_space=actions_lib.space_of_config(trained.config).name
                             ).validate()


def bc_act(trained) -> Callable:
  """The transformer baseline's act function (see the module docstring)."""
  model, config = trained.model, trained.config
  space = actions_lib.space_of_config(config)
  state = config.bc.observation == "state"

  def act(params, frames, joints, text, rng):
    obs = joints if state else frames
    return space.decode(model.apply({"params": params}, obs, text))
  return act


def diffuser_act(trained, sampling: SampleConfig) -> Callable:
  """The state-based diffusion baseline's act function (see the module docstring)."""
  model, config = trained.model, trained.config
  space = actions_lib.space_of_config(config)
  schedule = noise_schedule(config)
  sampling = sampling.validate("diffuser")
  k, w = int(config.video.num_frames), float(sampling.guidance_weight)

  def act(params, frames, joints, text, rng):
    first = frames[:, -1]
    b, h, wd = first.shape[:3]
    cond = dict(text, first_frame=first)
    video = diffusion.sample(
        lambda z, logsnr, c: model.apply({"params": params}, z, logsnr, c), rng,
        (b, k, h, wd, space.dim), cond=cond, schedule=schedule,
        num_steps=int(sampling.num_steps), sampler=sampling.sampler, guidance_weight=w,
        uncond=null_text(cond) if w else None, prediction=config.diffusion.prediction,
        clip_x0=sampling.clip_x0)
    return baselines.decode_action_video(video, space)
  return act


def baseline_policy(trained, sampling: SampleConfig, execution: policy_lib.ExecutionConfig):
  """(act, context, execute_every, execution) of a trained bc / diffuser run.

  `execution.replan_every` other than open loop overrides how many predicted actions
  are executed before predicting again (bc: `bc.execute_every`; diffuser: all).
  """
  config = trained.config
  if config.kind not in KINDS:
    raise ValueError(f"a {config.kind!r} run is not a baseline; expected one of {KINDS}")
  execution = execution_of(trained, execution)
  replan = int(execution.replan_every)
  if config.kind == "bc":
    horizon = int(config.bc.horizon)
    every = int(config.bc.execute_every) if replan == OPEN_LOOP else replan
    if every > horizon:
      raise ValueError(f"execute_every={every} exceeds the run's bc.horizon={horizon}")
    return bc_act(trained), int(config.bc.context), every, execution
  horizon = int(config.video.num_frames)
  return diffuser_act(trained, sampling), 1, min(replan, horizon), execution
