"""Hierarchical video planner (paper 3.1): coarse video diffusion, then temporal SR.

Both stages are text- and first-frame-conditioned video diffusion models. The
coarse model samples `coarse_frames` frames at a long stride (paper A.1: 10
frames, every 8th control step); the temporal super-resolution (TSR) model
samples `fine_frames` frames at the control stride of the inverse dynamics
(20 frames, every 4th control step) conditioned on the coarse video through
`cond["lowres"]`. The first frame x0 is never part of the plan: `plan[i]` is the
observation `(i + 1) * frame_stride` control steps after x0.

Everything here is a pure function of (params, arrays); the structure (apply
functions, schedule, frame counts) lives in the static `PlannerModels`.
`sample_plan` is jittable and vmappable. `HostPlanner` wraps it for numpy in/out.
"""
from __future__ import annotations

import dataclasses
from typing import Any, Callable, Optional

import jax
import jax.numpy as jnp
import numpy as np

from unipi_jax import diffusion
from unipi_jax.diffusion.guidance import null_text
from unipi_jax.models.frames import to_float, to_uint8

ApplyFn = Callable[[Any, jax.Array, jax.Array, dict], jax.Array]


@dataclasses.dataclass(frozen=True)
class PlannerModels:
  """Static structure of the hierarchical planner.

  Attributes:
    coarse_apply: `(params, z_t [B,Tc,H,W,C], logsnr [B], cond) -> output`, the
      coarse first-frame-conditioned video denoiser.
    tsr_apply: same signature for the temporal SR denoiser (cond also holds
      "lowres" [B,Tc,H,W,C]); None plans without the temporal hierarchy.
    schedule: `diffusion.Schedule` both stages were trained with.
    coarse_frames: frames sampled by the coarse stage (paper: 10).
    fine_frames: frames of the final plan (paper: 20).
    frame_stride: control steps between consecutive plan frames (paper: 4).
    prediction: what the denoisers predict ("v", "eps" or "x0").
  """
  coarse_apply: ApplyFn
  tsr_apply: Optional[ApplyFn]
  schedule: Any
  coarse_frames: int = 10
  fine_frames: int = 20
  frame_stride: int = 4
  prediction: str = "v"

  @property
  def horizon(self) -> int:
    """Frames in the final plan (= actions the policy derives from it)."""
    return self.fine_frames if self.tsr_apply is not None else self.coarse_frames

  @property
  def coarse_stride(self) -> int:
    """Control steps between coarse frames."""
    return self.frame_stride * self.fine_frames // self.coarse_frames


@dataclasses.dataclass(frozen=True)
class SampleConfig:
  """How to sample one stage.

  Attributes:
    guidance_weight: classifier-free guidance weight w in (1 + w) s(c, x0) - w s(x0):
      the unconditional branch keeps the first frame (and the TSR's low-res video)
      and drops the text.
    sampler: "ddim" or "ancestral".
    num_steps: number of reverse-process steps.
    clip_x0: clip the x0 estimate to [-clip_x0, clip_x0] at every step (frames
      live in [-1, 1]); None disables it.
  """
  guidance_weight: float = 1.0
  sampler: str = "ddim"
  num_steps: int = 32
  clip_x0: Optional[float] = 1.0

  def validate(self, name: str) -> "SampleConfig":
    if self.sampler not in diffusion.SAMPLERS:
      raise ValueError(f"{name}.sampler={self.sampler!r}; expected one of {diffusion.SAMPLERS}")
    if int(self.num_steps) < 1:
      raise ValueError(f"{name}.num_steps={self.num_steps!r}; expected an integer >= 1")
    if float(self.guidance_weight) < 0:
      raise ValueError(f"{name}.guidance_weight={self.guidance_weight!r}; expected >= 0")
    return self


def _check_inputs(models: PlannerModels, first_frame, text) -> None:
  if first_frame.ndim != 4:
    raise ValueError(f"first_frame has shape {first_frame.shape}; expected [B, H, W, C]")
  keys = sorted(text) if isinstance(text, dict) else None
  if keys not in (["text_ids", "text_mask"], ["text", "text_mask"]):
    raise ValueError(f"text must be a dict {{'text_ids', 'text_mask'}} (token ids, encoded by the "
                     f"models' own text encoders) or {{'text', 'text_mask'}} (embeddings); got "
                     f"{type(text).__name__} with keys {keys}")
  if models.fine_frames % models.coarse_frames:
    raise ValueError(f"fine_frames={models.fine_frames} must be a multiple of "
                     f"coarse_frames={models.coarse_frames}")


def _sample_stage(apply_fn, params, rng, shape, cond, models, cfg: SampleConfig, prior,
                  x_start=None, t_start=1.0):
  """One stage; guidance's unconditional branch drops the text only (`null_text`):
  the first frame and the low-res video condition both branches. With `x_start` the
  chain starts part-way, from x_start noised to `t_start` (SDEdit)."""
  denoise_fn = lambda z, logsnr, c: apply_fn(params, z, logsnr, c)
  w = float(cfg.guidance_weight)
  return diffusion.sample(
      denoise_fn, rng, shape, cond=cond, schedule=models.schedule,
      num_steps=int(cfg.num_steps), sampler=cfg.sampler,
      guidance_weight=w, prior=prior, uncond=null_text(cond) if w else None,
      prediction=models.prediction, clip_x0=cfg.clip_x0, x_start=x_start, t_start=t_start)


def coarse_frames_of(models: PlannerModels, video):
  """The coarse stage's frames [B, coarse_frames, ...] of a fine video [B, fine_frames, ...]:
  coarse frame j is the observation (j + 1) * coarse_stride steps after x0, fine frame
  (j + 1) * fine_frames / coarse_frames - 1."""
  r = models.fine_frames // models.coarse_frames
  return video[:, r - 1::r]


def denoise_plan(coarse_params, tsr_params, first_frame, text, video, rng, *,
                 models: PlannerModels, t_start: float, coarse: SampleConfig,
                 tsr: Optional[SampleConfig] = None, tsr_text: Optional[dict] = None):
  """The planner's version of a given video: SDEdit through both stages. Pure; jit-able.

  `video` float[B, horizon, H, W, C] in [-1, 1] is laid out like a plan (frame i the
  observation (i + 1) * frame_stride steps after `first_frame`), e.g. a demo's frames.
  The coarse stage denoises the video's coarse frames from noise level `t_start`
  (static, in (0, 1]); the TSR stage then denoises the whole video from `t_start`,
  conditioned on that coarse result, as it is on a coarse plan at test time. The
  output keeps the demo's motion (more of it the smaller t_start) in the look of the
  planner's frames; the demo's actions remain its labels (the IDM's
  `data.denoised` training set). `coarse.num_steps` / `tsr.num_steps` steps span
  [t_start, 0]. Returns float[B, horizon, H, W, C] in [-1, 1].
  """
  _check_inputs(models, first_frame, text)
  tsr_text = text if tsr_text is None else tsr_text
  coarse = coarse.validate("coarse")
  tsr = (tsr or coarse).validate("tsr")
  b, h, w, c = first_frame.shape
  if tuple(video.shape) != (b, models.horizon, h, w, c):
    raise ValueError(f"video has shape {tuple(video.shape)}; expected [B, horizon, H, W, C] = "
                     f"{(b, models.horizon, h, w, c)}")
  rng_coarse, rng_tsr = jax.random.split(rng)
  lowres = video if models.tsr_apply is None else coarse_frames_of(models, video)
  out = _sample_stage(models.coarse_apply, coarse_params, rng_coarse, tuple(lowres.shape),
                      dict(text, first_frame=first_frame), models, coarse, None,
                      x_start=lowres, t_start=t_start)
  out = jnp.clip(out, -1.0, 1.0)
  if models.tsr_apply is not None:
    out = _sample_stage(models.tsr_apply, tsr_params, rng_tsr, tuple(video.shape),
                        dict(tsr_text, first_frame=first_frame, lowres=out), models, tsr, None,
                        x_start=video, t_start=t_start)
    out = jnp.clip(out, -1.0, 1.0)
  return out


def sample_plan(coarse_params, tsr_params, first_frame, text, rng, *,
                models: PlannerModels, coarse: SampleConfig, tsr: Optional[SampleConfig] = None,
                prior=None, tsr_prior=None, tsr_text: Optional[dict] = None,
                return_coarse: bool = False):
  """Samples a video plan tau = [x_1..x_H] from (x0, text). Pure; jit/vmap-able.

  Args:
    coarse_params, tsr_params: params of the two denoisers (tsr ignored when
      `models.tsr_apply` is None).
    first_frame: float[B, H, W, C] in [-1, 1], the observation x0.
    text: {"text_ids", "text_mask"} token ids or {"text", "text_mask"} embeddings,
      batch B; merged into both stages' conditions as is.
    rng: PRNG key.
    models: static structure.
    coarse, tsr: sampling settings of each stage (tsr defaults to coarse).
    prior: h(tau) of the coarse stage (e.g. `diffusion.DiracPrior` on frames of
      shape [B, coarse_frames, H, W, C]); None for the plain conditional model.
    tsr_prior: h(tau) of the temporal-SR stage, on [B, fine_frames, H, W, C].
    tsr_text: the TSR stage's text condition when it differs from the coarse
      stage's (e.g. ids of its own tokenizer); defaults to `text`.
    return_coarse: also return the coarse video.

  Returns:
    float[B, horizon, H, W, C] in [-1, 1] (and the coarse video if asked).
  """
  _check_inputs(models, first_frame, text)
  tsr_text = text if tsr_text is None else tsr_text
  _check_inputs(models, first_frame, tsr_text)
  coarse = coarse.validate("coarse")
  tsr = (tsr or coarse).validate("tsr")
  b, h, w, c = first_frame.shape
  cond = dict(text, first_frame=first_frame)
  rng_coarse, rng_tsr = jax.random.split(rng)
  video = _sample_stage(models.coarse_apply, coarse_params, rng_coarse,
                        (b, models.coarse_frames, h, w, c), cond, models, coarse, prior)
  video = jnp.clip(video, -1.0, 1.0)
  coarse_video = video
  if models.tsr_apply is not None:
    video = _sample_stage(models.tsr_apply, tsr_params, rng_tsr,
                          (b, models.fine_frames, h, w, c),
                          dict(tsr_text, first_frame=first_frame, lowres=coarse_video),
                          models, tsr, tsr_prior)
    video = jnp.clip(video, -1.0, 1.0)
  return (video, coarse_video) if return_coarse else video


class HostPlanner:
  """Numpy in/out convenience wrapper around `sample_plan` (jits once per shape).

  Attributes:
    models: static structure.
    params: dict with "coarse" and "tsr" params.
    tokenize: `list[str] -> (ids int32[N, L], mask bool[N, L])` (host side) of the
      coarse model; `tsr_tokenize` the same for the TSR model (default: tokenize).
    coarse, tsr: sampling settings.
  """

  def __init__(self, models: PlannerModels, params: dict, tokenize: Callable,
               coarse: SampleConfig = SampleConfig(), tsr: Optional[SampleConfig] = None,
               tsr_tokenize: Optional[Callable] = None):
    self.models, self.params = models, params
    self.tokenize, self.tsr_tokenize = tokenize, tsr_tokenize or tokenize
    self.coarse, self.tsr = coarse.validate("coarse"), (tsr or coarse).validate("tsr")
    self._fn = jax.jit(lambda p, x0, text, tsr_text, rng: sample_plan(
        p["coarse"], p.get("tsr"), to_float(x0), text, rng,
        models=self.models, coarse=self.coarse, tsr=self.tsr, tsr_text=tsr_text))

  def _text(self, tokenize, instructions):
    ids, mask = tokenize(list(instructions))
    return {"text_ids": jnp.asarray(ids), "text_mask": jnp.asarray(mask)}

  def __call__(self, first_frame: np.ndarray, instructions, seed: int = 0) -> np.ndarray:
    """first_frame uint8 [B,H,W,3] or [H,W,3]; instructions str or list[str].

    Returns uint8 [B, horizon, H, W, 3] (no batch dim if the input had none).
    """
    first_frame = np.asarray(first_frame)
    single = first_frame.ndim == 3
    if single:
      first_frame = first_frame[None]
    if isinstance(instructions, str):
      instructions = [instructions]
    if first_frame.dtype != np.uint8 or first_frame.ndim != 4:
      raise ValueError(f"first_frame is {first_frame.dtype}{list(first_frame.shape)}; "
                       f"expected uint8 [B, H, W, 3] or [H, W, 3]")
    if len(instructions) != first_frame.shape[0]:
      raise ValueError(f"{len(instructions)} instructions for {first_frame.shape[0]} frames")
    video = self._fn(self.params, jnp.asarray(first_frame),
                     self._text(self.tokenize, instructions),
                     self._text(self.tsr_tokenize, instructions), jax.random.PRNGKey(seed))
    video = np.asarray(to_uint8(video))
    return video[0] if single else video
