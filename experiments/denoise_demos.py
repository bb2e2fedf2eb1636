"""Demos redrawn by the trained planner: a training set for the inverse dynamics.

  python -m experiments.denoise_demos --pretrained [DIR] --data DEMOS --out OUT \
      [--episodes N] [--t_start 0.3,0.5,0.7] [--batch 16] [--seed 0]
  python -m experiments.denoise_demos --workdir RUN --data DEMOS --out OUT ...

Each demo of DEMOS (a dataset of experiments.generate_data, frames stored every
1 or every plan-stride steps) is noised to a level t_start and denoised by the
planner from its own first frame and instruction (unipi_jax.data.denoised). OUT
is a dataset with the planner's frames and the demos' actions, stored at the
plan's stride; fine-tune an IDM on it with

  python -m experiments.train --config experiments/configs/idm.py:gpu \
      --config.data.dir=OUT --config.train.init_from=DIR/idm --config.train.num_steps=S

Sampling defaults to the shipped weights' evaluation settings (PROVENANCE.json);
each level samples round(num_steps * t_start) steps. Resumable: rerun the same
command after a kill.
"""
import argparse
import json
import os
import sys

import jax.numpy as jnp

from experiments.cli import run_main
from experiments.evaluate import DEFAULT_PRETRAINED
from unipi_jax.data import denoised
from unipi_jax.eval import agent, pretrained
from unipi_jax.eval import workdir as workdir_lib
from unipi_jax.eval.trained import load_trained
from unipi_jax.planning import SampleConfig


def parse_args(argv):
  p = argparse.ArgumentParser(prog="python -m experiments.denoise_demos", description=__doc__,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
  p.add_argument("--workdir", default=None, help="a main-job workdir (its planner/ and tsr/)")
  p.add_argument("--pretrained", nargs="?", const=DEFAULT_PRETRAINED, default=None, metavar="DIR",
                 help=f"shipped weights (default {DEFAULT_PRETRAINED})")
  p.add_argument("--data", required=True, help="the demos to redraw")
  p.add_argument("--out", required=True, help="output dataset directory")
  p.add_argument("--episodes", type=int, default=0, help="first N demos (0: all)")
  p.add_argument("--t_start", default="0.3,0.5,0.7",
                 help="comma-separated noise levels in [0, 1], assigned to the demos in turn "
                      "(0: kept as rendered)")
  p.add_argument("--batch", type=int, default=16, help="demos per jitted call")
  p.add_argument("--seed", type=int, default=0)
  p.add_argument("--episodes_per_shard", type=int, default=256)
  p.add_argument("--num_steps", type=int, default=None, help="coarse steps of a full chain")
  p.add_argument("--tsr_num_steps", type=int, default=None)
  p.add_argument("--guidance_coarse", type=float, default=None)
  p.add_argument("--guidance_tsr", type=float, default=None)
  p.add_argument("--overwrite", action="store_true")
  p.add_argument("--no_progress", action="store_true")
  return p.parse_args(argv)


def sampling(a):
  """(coarse, tsr) SampleConfigs of the flags, defaults from PROVENANCE.json's eval (pretrained)."""
  prov = {}
  if a.pretrained is not None:
    path = os.path.join(a.pretrained, pretrained.PROVENANCE_FILE)
    if not os.path.exists(path):
      raise FileNotFoundError(f"--pretrained {a.pretrained}: no {pretrained.PROVENANCE_FILE}")
    prov = pretrained.shipped_eval(a.pretrained)
  pick = lambda v, k, d: v if v is not None else prov.get(k, d)
  steps = pick(a.num_steps, "num_steps", 32)
  coarse = SampleConfig(guidance_weight=pick(a.guidance_coarse, "guidance_weight", 1.0),
                        num_steps=steps).validate("coarse")
  tsr = SampleConfig(guidance_weight=pick(a.guidance_tsr, "tsr_guidance_weight",
                                          coarse.guidance_weight),
                     num_steps=pick(a.tsr_num_steps, "tsr_num_steps", steps)).validate("tsr")
  return coarse, tsr


def redraw_demos(root, data, out, *, coarse_sampling, tsr_sampling, t_starts, episodes=0,
                 batch=16, seed=0, episodes_per_shard=256, overwrite=False, progress=True):
  """The demos of `data` redrawn by the planner of `root` (a main-job workdir or a folder of
  shipped weights: its planner/ and, when present, tsr/) into the dataset `out`; its manifest.

  `episodes` 0 redraws all of them. Resumable (`data.denoised.write_denoised`).
  """
  t_starts = denoised.check_t_starts(t_starts)
  env = workdir_lib.env_from_dataset(data)
  shape = (env.config.height, env.config.width, 3)
  dirs = workdir_lib.paths(root)
  coarse = load_trained(dirs["planner"], frame_shape=shape)
  tsr = load_trained(dirs["tsr"], frame_shape=shape) if os.path.isdir(dirs["tsr"]) else None
  stride = (tsr or coarse).config.video.stride
  models = agent.planner_models(coarse, tsr, stride)

  def text_fn(instructions):
    as_jnp = lambda d: {k: jnp.asarray(v) for k, v in d.items()}
    text = as_jnp(coarse.text_cond(instructions))
    return text, as_jnp((tsr or coarse).text_cond(instructions))

  episodes = episodes or len(denoised.DemoDataset.open(data))
  return denoised.write_denoised(
      data, out, models=models, params={"coarse": coarse.params,
                                        "tsr": tsr.params if tsr else None},
      text_fn=text_fn, coarse_sampling=coarse_sampling, tsr_sampling=tsr_sampling,
      t_starts=t_starts, episodes=episodes, batch_size=batch, seed=seed,
      episodes_per_shard=episodes_per_shard, overwrite=overwrite, progress=progress,
      provenance={"planner": os.path.abspath(dirs["planner"]), "planner_step": coarse.step,
                  "tsr": os.path.abspath(dirs["tsr"]) if tsr else None,
                  "tsr_step": tsr.step if tsr else None})


def main(argv=None):
  a = parse_args(sys.argv[1:] if argv is None else argv)
  if (a.workdir is None) == (a.pretrained is None):
    raise ValueError("give --workdir DIR (a main-job workdir) or --pretrained [DIR], not both")
  t_starts = denoised.check_t_starts(a.t_start.split(","))   # before anything loads
  if a.batch < 1 or a.episodes < 0:
    raise ValueError(f"--batch={a.batch}, --episodes={a.episodes}; expected >= 1 and >= 0")
  coarse_cfg, tsr_cfg = sampling(a)
  m = redraw_demos(a.pretrained or a.workdir, a.data, a.out, coarse_sampling=coarse_cfg,
                   tsr_sampling=tsr_cfg, t_starts=t_starts, episodes=a.episodes, batch=a.batch,
                   seed=a.seed, episodes_per_shard=a.episodes_per_shard, overwrite=a.overwrite,
                   progress=not a.no_progress)
  print(json.dumps({"out": a.out, "episodes": m["episodes"], "t_starts": list(t_starts)}))
  return m


if __name__ == "__main__":
  run_main(main, prog="experiments.denoise_demos")
