"""The diagnostic ladder on a main-job workdir: every link of the UniPi chain on its own.

  python -m experiments.ladder --workdir DIR [--rungs replay,sensitivity,idm,planner,choice]
      [--episodes N] [--batch B] [--planner_episodes N] [--splits seen,novel]
  python -m experiments.ladder --pretrained [DIR] ...   # the shipped weights -> runs/pretrained_ladder

Rungs (unipi_jax.eval.ladder): replay (the demos' plan-level labels through the
executor), sensitivity (replay under joint noise and tip bias: table + PNG), idm
(the inverse dynamics alone: tip error per oracle phase, suction on switches,
idm_oracle success), planner (plans against the oracle's video from the same
reset), choice (whether the plans go to the bowl the instruction names: each scene
planned once per bowl colour with the same noise, the bowl read off the IDM's tip path). Writes DIR/ladder/<rung>.json (each with a one-line summary that the
main job's report lists) and prints the lines.
"""
import argparse
import json
import os
import sys

from experiments.cli import run_main
from unipi_jax.eval import ladder, pretrained
from unipi_jax.eval import workdir as workdir_lib
from unipi_jax.planning import ExecutionConfig, SampleConfig


DEFAULT_PRETRAINED = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                                  "pretrained", "paint_place")
PRETRAINED_OUT = os.path.join("runs", "pretrained_ladder")


def parse_args(argv):
  p = argparse.ArgumentParser(prog="python -m experiments.ladder", description=__doc__,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
  p.add_argument("--workdir", default=None)
  p.add_argument("--pretrained", nargs="?", const=DEFAULT_PRETRAINED, default=None, metavar="DIR",
                 help=f"the shipped weights (default {DEFAULT_PRETRAINED}); the rows go to "
                      f"{PRETRAINED_OUT}/ladder, the shipped folder is only read")
  p.add_argument("--rungs", default=",".join(ladder.RUNGS),
                 help=f"comma-separated subset of {ladder.RUNGS}")
  p.add_argument("--episodes", type=int, default=256, help="scenes per split")
  p.add_argument("--batch", type=int, default=64, help="scenes per jitted batch")
  p.add_argument("--planner_episodes", type=int, default=0,
                 help="scenes per split of the planner and choice rungs (0: --episodes)")
  p.add_argument("--seed", type=int, default=0)
  p.add_argument("--splits", default="seen,novel")
  p.add_argument("--guidance_coarse", type=float, default=1.0)
  p.add_argument("--guidance_tsr", type=float, default=None)
  p.add_argument("--num_steps", type=int, default=32, help="coarse sampling steps")
  p.add_argument("--tsr_num_steps", type=int, default=None)
  p.add_argument("--suction_threshold", type=float, default=None,
                 help="the executor's suction threshold in the choice rung's episodes (default "
                      "0.5, or the shipped weights' setting)")
  for k in ("data", "planner", "tsr", "idm"):
    p.add_argument(f"--{k}_dir", default=None, help=f"override DIR/{k}")
  return p.parse_args(argv)


def main(argv=None):
  a = parse_args(sys.argv[1:] if argv is None else argv)
  rungs = ladder.check_rungs(a.rungs)   # before anything loads or compiles
  if (a.workdir is None) == (a.pretrained is None):
    raise ValueError("give --workdir DIR (a main-job workdir) or --pretrained [DIR], not both")
  if a.pretrained is not None:
    if not pretrained.is_exported(os.path.join(a.pretrained, "planner")):
      raise FileNotFoundError(f"--pretrained {a.pretrained}: no planner/params.json (expected a "
                              "folder written by experiments.export_pretrained)")
    for k in ("data", "planner", "tsr", "idm"):
      setattr(a, f"{k}_dir", getattr(a, f"{k}_dir") or os.path.join(a.pretrained, k))
    a.workdir = PRETRAINED_OUT
    if a.suction_threshold is None:
      a.suction_threshold = pretrained.shipped_eval(a.pretrained).get("suction_threshold")
  else:   # a main-job workdir whose redraw stage fine-tuned the IDM: that IDM, at its threshold
    a.idm_dir, a.suction_threshold, note = workdir_lib.idm_for(a.workdir, a.idm_dir,
                                                               a.suction_threshold)
    if note:
      print(f"[ladder] {note}", flush=True)
  a.suction_threshold = 0.5 if a.suction_threshold is None else a.suction_threshold
  coarse = SampleConfig(a.guidance_coarse, "ddim", a.num_steps)
  tsr = SampleConfig(a.guidance_coarse if a.guidance_tsr is None else a.guidance_tsr, "ddim",
                     a.tsr_num_steps or a.num_steps)
  dirs = {k: getattr(a, f"{k}_dir") for k in ("data", "planner", "tsr", "idm")
          if getattr(a, f"{k}_dir")}
  execution = ExecutionConfig(suction_threshold=a.suction_threshold).validate()
  rows = ladder.run_ladder(a.workdir, rungs, episodes=a.episodes, batch_size=a.batch,
                           seed=a.seed, splits=tuple(a.splits.split(",")),
                           planner_episodes=a.planner_episodes or None, dirs=dirs,
                           coarse_sampling=coarse, tsr_sampling=tsr, execution=execution)
  print(json.dumps({r: row["line"] for r, row in rows.items()}, indent=1))
  return rows


if __name__ == "__main__":
  run_main(main, prog="experiments.ladder")
