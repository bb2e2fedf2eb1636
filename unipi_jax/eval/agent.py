"""A UniPi agent from three trained runs (planner, temporal SR, inverse dynamics).

The runs are loaded with `eval.trained.load_trained`; `make_agent` checks that
their clip geometry agrees and binds them into a `UniPiAgent` (static structure)
and its parameters (the EMA parameters the agent samples and acts with).
"""
from __future__ import annotations

import dataclasses
from typing import Optional

from unipi_jax.eval.rollout import UniPiAgent, idm_pair_apply
from unipi_jax.eval.trained import Trained
from unipi_jax.planning import planner as planner_lib
from unipi_jax.planning import policy as policy_lib
from unipi_jax.planning.actions import space_of_config
from unipi_jax.training.steps import noise_schedule


def video_apply(model):
  """`(params, z_t, logsnr, cond) -> output` of a ConditionalVideoModel."""
  return lambda params, z, logsnr, cond: model.apply({"params": params}, z, logsnr, cond)


def planner_models(coarse: Trained, tsr: Optional[Trained],
                   frame_stride: int) -> planner_lib.PlannerModels:
  """The planner's static structure from restored video models (`tsr` None: coarse only)."""
  cv = coarse.config.video
  return planner_lib.PlannerModels(
      coarse_apply=video_apply(coarse.model),
      tsr_apply=video_apply(tsr.model) if tsr is not None else None,
      schedule=noise_schedule(coarse.config), coarse_frames=cv.num_frames,
      fine_frames=tsr.config.video.num_frames if tsr is not None else cv.num_frames,
      frame_stride=frame_stride, prediction=coarse.config.diffusion.prediction)


def check_geometry(coarse: Trained, tsr: Optional[Trained], idm: Trained):
  """ValueError where the plan's frame stride, the TSR clip or the diffusion settings disagree."""
  cv = coarse.config.video
  frame_stride = idm.config.idm.frame_gap
  fine_frames, fine_stride = (tsr.config.video.num_frames, tsr.config.video.stride) if tsr else (
      cv.num_frames, cv.stride)
  if fine_stride != frame_stride:
    raise ValueError(f"plan frames are {fine_stride} control steps apart but the inverse dynamics "
                     f"was trained on pairs {frame_stride} steps apart (idm.frame_gap)")
  if tsr is not None and (tsr.config.video.lowres_stride != cv.stride
                          or fine_frames * fine_stride != cv.num_frames * cv.stride):
    raise ValueError(f"TSR clip ({fine_frames} x {fine_stride}, lowres stride "
                     f"{tsr.config.video.lowres_stride}) does not match the coarse clip "
                     f"({cv.num_frames} x {cv.stride})")
  dc, dt = coarse.config.diffusion, (tsr or coarse).config.diffusion
  for key in ("prediction", "logsnr_min", "logsnr_max", "shift"):
    if dc[key] != dt[key]:
      raise ValueError(f"diffusion.{key}: coarse model {dc[key]!r} != TSR model {dt[key]!r}")


def make_agent(coarse: Trained, tsr: Optional[Trained], idm: Trained, *,
               coarse_sampling: planner_lib.SampleConfig,
               tsr_sampling: Optional[planner_lib.SampleConfig] = None,
               execution: policy_lib.ExecutionConfig = policy_lib.ExecutionConfig()):
  """(UniPiAgent, params) from loaded models; checks their clip geometry agrees."""
  check_geometry(coarse, tsr, idm)
  models = planner_models(coarse, tsr, idm.config.idm.frame_gap)
  execution = idm_execution(idm, execution)
  agent = UniPiAgent(planner=models, idm_apply=idm_pair_apply(idm.model, execution.action_space),
                     coarse=coarse_sampling, tsr=tsr_sampling or coarse_sampling,
                     execution=execution)
  params = {"coarse": coarse.params, "tsr": tsr.params if tsr is not None else None,
            "idm": idm.params}
  return agent, params


def idm_execution(idm: Trained, execution: Optional[policy_lib.ExecutionConfig] = None
                  ) -> policy_lib.ExecutionConfig:
  """`execution` with the frame stride and action space of the inverse dynamics run `idm`."""
  return dataclasses.replace(execution or policy_lib.ExecutionConfig(),
                             frame_stride=idm.config.idm.frame_gap,
                             action_space=space_of_config(idm.config).name).validate()


def host_planner(coarse: Trained, tsr: Optional[Trained],
                 coarse_sampling: planner_lib.SampleConfig,
                 tsr_sampling: Optional[planner_lib.SampleConfig] = None,
                 frame_stride: int = 4) -> planner_lib.HostPlanner:
  """A numpy-in/numpy-out planner (`HostPlanner`) from restored video models.

  `planner(first_frame uint8[H, W, 3], "put a red block in the box", seed)` ->
  uint8[T, H, W, 3].
  """
  tok = lambda m: (lambda texts: m.tokenizer.encode(texts, m.config.text.max_len))
  return planner_lib.HostPlanner(
      planner_models(coarse, tsr, frame_stride),
      {"coarse": coarse.params, "tsr": tsr.params if tsr is not None else None},
      tok(coarse), coarse_sampling, tsr_sampling, tsr_tokenize=tok(tsr) if tsr is not None else None)
