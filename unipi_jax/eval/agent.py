"""A UniPi agent from three training workdirs (planner, temporal SR, inverse dynamics).

Each workdir holds the run's `config.json`, orbax checkpoints and (video
models) the instruction tokenizer. The network is rebuilt from the config, the
abstract train state from `jax.eval_shape` of its initialisation, and the
latest checkpoint restored into it on one device; the EMA parameters are what
the agent samples and acts with.
"""
from __future__ import annotations

import dataclasses
import os
import types
from typing import Any, Optional

import jax
import jax.numpy as jnp
import numpy as np

from unipi_jax.eval import pretrained
from unipi_jax.eval.rollout import UniPiAgent, idm_pair_apply
from unipi_jax.planning import planner as planner_lib
from unipi_jax.planning import policy as policy_lib


@dataclasses.dataclass
class LoadedModel:
  """One trained network.

  Attributes:
    config: the run's ConfigDict.
    module: the flax module.
    params: its EMA parameters.
    tokenizer: the instruction tokenizer (video models) or None.
    step: the restored training step.
  """
  config: Any
  module: Any
  params: Any
  tokenizer: Optional[Any]
  step: int


def _example_args(config, frame_shape):
  h, w, c = frame_shape
  if config.kind == "idm":
    return (jnp.zeros((1, 2, h, w, c)),)
  t, length = config.video.num_frames, config.text.max_len
  cond = {"first_frame": jnp.zeros((1, h, w, c)), "text_mask": jnp.ones((1, length), bool)}
  if config.text.encoder == "learned":
    cond["text_ids"] = jnp.zeros((1, length), jnp.int32)
  else:
    raise ValueError(f"text.encoder={config.text.encoder!r}: evaluation supports the "
                     "jointly trained ('learned') encoder")
  if config.kind == "tsr":
    n_lo = t * config.video.stride // config.video.lowres_stride
    cond["lowres"] = jnp.zeros((1, n_lo, h, w, c))
  return (jnp.zeros((1, t, h, w, c)), jnp.zeros((1,)), cond)


def build_module(config, tokenizer):
  """The flax module a workdir's config trains (see training.networks)."""
  from unipi_jax.training import networks
  return networks.build_model(config, types.SimpleNamespace(tokenizer=tokenizer))


def load_model(workdir: str, frame_shape=(48, 64, 3), step: Optional[int] = None,
               abstract: bool = False) -> LoadedModel:
  """Restores the EMA parameters of the latest (or `step`) checkpoint of `workdir`.

  With `abstract`, no checkpoint is read: `params` are ShapeDtypeStructs with the
  sharding a restore gives (for compiling ahead of training's end; `step` is -1).
  Needs only the run's config.json and tokenizer, written when training starts.
  """
  from unipi_jax.text.tokenizer import Tokenizer
  from unipi_jax.training import checkpoint, inputs as inputs_lib
  from unipi_jax.training.optim import make_optimizer
  from unipi_jax.training.state import TrainState
  config = checkpoint.read_config(workdir)
  tokenizer = None
  if config.kind != "idm":
    path = os.path.join(workdir, inputs_lib.TOKENIZER_FILE)
    if not os.path.exists(path):
      raise FileNotFoundError(f"{path} not found; {workdir} is a {config.kind} run without tokenizer")
    tokenizer = Tokenizer.load(path)
  module = build_module(config, tokenizer)
  tx = make_optimizer(config)
  args = _example_args(config, frame_shape)

  def init(rng):
    params = module.init({"params": rng, "dropout": rng}, *args)["params"]
    return TrainState.create(params=params, tx=tx, rng=rng)

  shapes = jax.eval_shape(init, jax.random.PRNGKey(0))
  one = jax.sharding.SingleDeviceSharding(jax.devices()[0])
  shardings = jax.tree.map(lambda _: one, shapes)
  if abstract:
    params = jax.tree.map(lambda a, s: jax.ShapeDtypeStruct(a.shape, a.dtype, sharding=s),
                          shapes.ema_params, shardings.ema_params)
    return LoadedModel(config, module, params, tokenizer, -1)
  from unipi_jax.training.restore import check_finite
  if pretrained.is_exported(workdir):  # shipped weights (eval.pretrained), not a training run
    flat, step = pretrained.read_params(workdir, shapes.ema_params)
    params = pretrained.like(flat, shapes.ema_params,
                             lambda a, s: jax.device_put(jnp.asarray(a, s.dtype), one))
    check_finite(params, f"{workdir} (exported, step {step})")
    return LoadedModel(config, module, params, tokenizer, step)
  manager = checkpoint.make_manager(workdir, config)
  state, _, _ = checkpoint.restore(manager, shapes, shardings, step)
  check_finite(state.ema_params, f"{workdir} step {int(state.step)}")   # NaN: an error, not 0%
  return LoadedModel(config, module, state.ema_params, tokenizer, int(state.step))


def video_apply(module):
  """`(params, z_t, logsnr, cond) -> output` of a ConditionalVideoModel."""
  return lambda params, z, logsnr, cond: module.apply({"params": params}, z, logsnr, cond)


def make_agent(coarse: LoadedModel, tsr: Optional[LoadedModel], idm: LoadedModel, *,
               coarse_sampling: planner_lib.SampleConfig,
               tsr_sampling: Optional[planner_lib.SampleConfig] = None,
               execution: policy_lib.ExecutionConfig = policy_lib.ExecutionConfig()):
  """(UniPiAgent, params) from loaded models; checks their clip geometry agrees."""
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
  from unipi_jax.training.steps import make_schedule
  models = planner_lib.PlannerModels(
      coarse_apply=video_apply(coarse.module),
      tsr_apply=video_apply(tsr.module) if tsr is not None else None,
      schedule=make_schedule(coarse.config), coarse_frames=cv.num_frames,
      fine_frames=fine_frames, frame_stride=frame_stride,
      prediction=coarse.config.diffusion.prediction)
  execution = idm_execution(idm, execution)
  agent = UniPiAgent(planner=models, idm_apply=idm_pair_apply(idm.module, execution.action_space),
                     coarse=coarse_sampling,
                     tsr=tsr_sampling or coarse_sampling, execution=execution)
  params = {"coarse": coarse.params, "tsr": tsr.params if tsr is not None else None,
            "idm": idm.params}
  return agent, params


def idm_execution(idm: LoadedModel, execution: Optional[policy_lib.ExecutionConfig] = None
                  ) -> policy_lib.ExecutionConfig:
  """`execution` with the frame stride and action space of the inverse dynamics run `idm`."""
  from unipi_jax.planning.actions import space_of_config
  return dataclasses.replace(execution or policy_lib.ExecutionConfig(),
                             frame_stride=idm.config.idm.frame_gap,
                             action_space=space_of_config(idm.config).name).validate()


def count_params(tree) -> int:
  """Number of scalars in a parameter pytree."""
  return int(sum(np.prod(x.shape) for x in jax.tree.leaves(tree)))


def host_planner(coarse: LoadedModel, tsr: Optional[LoadedModel],
                 coarse_sampling: planner_lib.SampleConfig,
                 tsr_sampling: Optional[planner_lib.SampleConfig] = None,
                 frame_stride: int = 4) -> planner_lib.HostPlanner:
  """A numpy-in/numpy-out planner (`HostPlanner`) from restored video models.

  `planner(first_frame uint8[H, W, 3], "put a red block in the box", seed)` ->
  uint8[T, H, W, 3].
  """
  from unipi_jax.training.steps import make_schedule
  cv = coarse.config.video
  fine = tsr.config.video.num_frames if tsr is not None else cv.num_frames
  models = planner_lib.PlannerModels(
      coarse_apply=video_apply(coarse.module),
      tsr_apply=video_apply(tsr.module) if tsr is not None else None,
      schedule=make_schedule(coarse.config), coarse_frames=cv.num_frames, fine_frames=fine,
      frame_stride=frame_stride, prediction=coarse.config.diffusion.prediction)
  tok = lambda m: (lambda texts: m.tokenizer.encode(texts, m.config.text.max_len))
  return planner_lib.HostPlanner(
      models, {"coarse": coarse.params, "tsr": tsr.params if tsr is not None else None},
      tok(coarse), coarse_sampling, tsr_sampling, tsr_tokenize=tok(tsr) if tsr is not None else None)
