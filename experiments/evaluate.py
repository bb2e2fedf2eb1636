"""Evaluate UniPi (or the scripted oracle, the IDM on the oracle's video, or the replayed demo labels) on seen and novel instructions.

  python -m experiments.evaluate --workdir DIR --episodes N [--policy unipi|oracle|idm_oracle|replay] [--batch B]

  python -m experiments.evaluate --pretrained [DIR]     # the shipped weights, on a CPU too

  # store the plans of an open-loop evaluation, then execute the same plans with another
  # inverse dynamics or executor (no planner: minutes on a CPU instead of the planner's time)
  python -m experiments.evaluate --pretrained --seed 5 --save_plans --out runs/p5
  python -m experiments.evaluate --pretrained --seed 5 --policy plans --plans_dir runs/p5 \
      --idm_dir OTHER_IDM --suction_threshold 0.9 --out runs/p5_other

  # a multi-task run on held-out tasks: one harness cell per task, per-task success +- s.e.
  python -m experiments.evaluate --workdir DIR --episodes N --suite cliport_test
  python -m experiments.evaluate --workdir DIR --episodes N --tasks a,b [--policy baseline]

DIR is a main-job workdir (see experiments/reproduce.py): DIR/data holds the
dataset (the environment is rebuilt from its manifest), DIR/{planner,tsr,idm}
the training runs. Writes DIR/eval_<policy>/{results.json, report.md, *.gif}
and prints the results table; with --tasks / --suite, DIR/eval_<policy>/<task>/ per task
and DIR/eval_<policy>/{results.json, report.md} with the per-task table. With --pretrained, DIR is an exported folder
(default pretrained/paint_place, see experiments/export_pretrained.py), the
episodes and sampling settings default to those recorded with the weights
(PROVENANCE.json "eval"; on a CPU, the steps of a CPU profile "eval_cpu" where the
folder has one), and the output goes to runs/pretrained_eval.
"""
import argparse
import json
import os
import sys

import jax

from experiments import cli
from experiments.cli import run_main
from experiments.configs.common import eval_config
from unipi_jax.envs import suites
from unipi_jax.eval import policies, pretrained
from unipi_jax.eval import workdir as workdir_lib


def parse_args(argv):
  p = argparse.ArgumentParser(prog="python -m experiments.evaluate", description=__doc__,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
  p.add_argument("--workdir", default=None)
  p.add_argument("--pretrained", nargs="?", const=DEFAULT_PRETRAINED, default=None, metavar="DIR",
                 help=f"evaluate shipped weights (default {DEFAULT_PRETRAINED})")
  p.add_argument("--episodes", type=int, default=None,
                 help=f"episodes per split (required with --workdir; {PRETRAINED_EPISODES} with "
                      "--pretrained)")
  p.add_argument("--policy", default="unipi", choices=policies.POLICIES,
                 help="idm_oracle: the inverse dynamics on the oracle's video (a perfect planner); "
                 "replay: the demos' plan-level labels through the executor; plans: the plans "
                 "stored in --plans_dir (--save_plans) executed by this IDM and executor")
  p.add_argument("--batch", type=int, default=16, help="scenes per jitted batch")
  p.add_argument("--seed", type=int, default=0)
  p.add_argument("--splits", default="seen,novel")
  p.add_argument("--tasks", default=None, help="evaluate on these tasks (comma-separated "
                 "registry names or suites), each on its own split, instead of --splits")
  p.add_argument("--suite", default=None, help="evaluate on the tasks of this suite "
                 "(unipi_jax.envs.suites, e.g. cliport_test)")
  p.add_argument("--out", default=None, help="output directory (default DIR/eval_<policy>)")
  p.add_argument("--guidance_coarse", "--guidance_weight", dest="guidance_weight", type=float,
                 default=None, help="classifier-free guidance weight w of the coarse planner "
                 "(default 1, or the shipped weights' setting; the null condition drops the text only)")
  p.add_argument("--sampler", default="ddim", choices=("ddim", "ancestral"))
  p.add_argument("--num_steps", type=int, default=None, help="coarse sampling steps (default 32, "
                 "or the shipped weights' setting)")
  p.add_argument("--guidance_tsr", "--tsr_guidance_weight", dest="tsr_guidance_weight",
                 type=float, default=None, help="guidance weight of the temporal SR stage "
                 "(default: the coarse weight)")
  p.add_argument("--tsr_num_steps", type=int, default=None)
  p.add_argument("--no_tsr", action="store_true", help="plan without temporal super-resolution")
  p.add_argument("--replan_every", type=int, default=0,
                 help="closed loop: replan after this many plan actions (0: open loop)")
  p.add_argument("--replan_t_start", type=float, default=1.0,
                 help="closed loop: each replan denoises the previous plan's remainder from this "
                      "noise level in (0, 1] with that share of the sampling steps (1: a fresh "
                      "plan from pure noise)")
  p.add_argument("--action_mode", default="interpolate", choices=("interpolate", "hold"))
  p.add_argument("--suction_threshold", type=float, default=None,
                 help="suction is on where the IDM's suction probability exceeds this (default "
                      "0.5, or the shipped weights' setting)")
  p.add_argument("--num_actions", type=int, default=0, help="plan actions per episode (0: cover it)")
  p.add_argument("--videos", type=int, default=4, help="plan/rollout GIFs per split")
  p.add_argument("--save_plans", action="store_true",
                 help="store every plan (open-loop unipi) in OUT/plans-<split>.npz")
  for k in DIRS:
    p.add_argument(f"--{k}_dir", default=None, help=f"override DIR/{k}")
  p.add_argument("--plans_dir", default=None,
                 help="with --policy plans: an evaluation's --out that stored its plans")
  p.add_argument("--no_compile_cache", action="store_true",
                 help="do not keep XLA compilations (default: in DIR/.jax_cache with --workdir, "
                      "where the main job compiled its evaluation; with --pretrained in "
                      "~/.cache/unipi_jax/jax_cache, so that a second evaluation loads them)")
  return p.parse_args(argv)


SPLITS = ("seen", "novel")
DIRS = ("data", "planner", "tsr", "idm", "policy")
DEFAULT_PRETRAINED = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                                  "pretrained", "paint_place")
PRETRAINED_EPISODES = 16
PRETRAINED_OUT = os.path.join("runs", "pretrained_eval")


def apply_defaults(a):
  """Fills --workdir/--episodes/sampling defaults (from the shipped weights' PROVENANCE.json)."""
  if a.pretrained is not None:
    if a.workdir is not None:
      raise ValueError("--workdir and --pretrained name two models; give one")
    prov_path = os.path.join(a.pretrained, pretrained.PROVENANCE_FILE)
    if not os.path.exists(prov_path):
      raise FileNotFoundError(f"--pretrained {a.pretrained}: no {pretrained.PROVENANCE_FILE} "
                              "(expected a folder written by experiments.export_pretrained)")
    # on a CPU the folder's CPU profile (fewer sampling steps), where it has one
    cpu = jax.default_backend() == "cpu"
    table = pretrained.shipped_eval(a.pretrained)
    sampling = pretrained.shipped_eval(a.pretrained, cpu=True) if cpu else table
    a.workdir = a.pretrained
    a.episodes = PRETRAINED_EPISODES if a.episodes is None else a.episodes
    a.out = a.out or PRETRAINED_OUT
    profiled = []
    for k in ("num_steps", "tsr_num_steps", "guidance_weight", "tsr_guidance_weight",
              "suction_threshold"):
      if getattr(a, k) is None and k in sampling:
        setattr(a, k, sampling[k])
        if sampling[k] != table.get(k):
          profiled.append(f"--{k} {sampling[k]} (the shipped table's: {table.get(k)})")
    if profiled:
      print(f"[evaluate] on the CPU, the shipped CPU sampling: {', '.join(profiled)}; give the "
            "flags to change them", flush=True)
  if a.workdir is None:
    raise ValueError("give --workdir DIR (a main-job workdir) or --pretrained [DIR]")
  # a main-job workdir whose redraw stage fine-tuned the IDM: that IDM, at its threshold
  if a.pretrained is None and a.policy in ("unipi", "idm_oracle", "plans"):
    a.idm_dir, a.suction_threshold, note = workdir_lib.idm_for(a.workdir, a.idm_dir,
                                                               a.suction_threshold)
    if note:
      print(f"[evaluate] {note}", flush=True)
  if a.episodes is None:
    raise ValueError("--episodes is required with --workdir")
  a.num_steps = 32 if a.num_steps is None else a.num_steps
  a.guidance_weight = 1.0 if a.guidance_weight is None else a.guidance_weight
  a.suction_threshold = 0.5 if a.suction_threshold is None else a.suction_threshold
  return a


def check_args(a):
  """ValueError naming a bad --splits / --episodes / --batch value, before anything loads."""
  splits = tuple(a.splits.split(","))
  bad = [s for s in splits if s not in SPLITS]
  if bad or len(set(splits)) != len(splits):
    raise ValueError(f"--splits={a.splits!r}: {bad or 'a repeated split'}; expected a "
                     f"comma-separated subset of {','.join(SPLITS)}")
  if not 0.0 < a.suction_threshold < 1.0:
    raise ValueError(f"--suction_threshold={a.suction_threshold}; expected a probability in (0, 1)")
  if a.save_plans and (a.tasks or a.suite or a.policy != "unipi"):
    raise ValueError(f"--save_plans with --policy {a.policy}"
                     f"{' and a task list' if a.tasks or a.suite else ''}: only a unipi "
                     "evaluation of one task stores its plans")
  if (a.plans_dir is None) != (a.policy != "plans"):
    raise ValueError(f"--plans_dir={a.plans_dir!r} with --policy {a.policy}: --policy plans "
                     "executes the plans of --plans_dir, and only it reads them")
  if a.replan_t_start != 1.0 and a.replan_every <= 0:
    raise ValueError(f"--replan_t_start={a.replan_t_start} warm-starts the closed loop's replans; "
                     "expected --replan_every K > 0 with it (open loop plans once)")
  for name in ("episodes", "batch", "num_steps"):
    if getattr(a, name) < 1:
      raise ValueError(f"--{name}={getattr(a, name)}; expected >= 1")
  return splits


def eval_section(a):
  """The `eval` config section (experiments/configs/common.py) of the flags, as the main job has it."""
  e = eval_config()
  e.update(dict(
      episodes=a.episodes, batch=a.batch, seed=a.seed, sampler=a.sampler,
      guidance_weight=a.guidance_weight, num_steps=a.num_steps,
      tsr_guidance_weight=(a.guidance_weight if a.tsr_guidance_weight is None
                           else a.tsr_guidance_weight),
      tsr_num_steps=a.tsr_num_steps or a.num_steps, replan_every=a.replan_every,
      replan_t_start=a.replan_t_start,
      action_mode=a.action_mode, suction_threshold=a.suction_threshold,
      num_actions=a.num_actions, use_tsr=not a.no_tsr,
      videos=a.videos))
  return e


def compile_cache_dir(a):
  """Where the evaluation keeps its compilations: a main-job workdir's own cache (its
  eval_compile stage filled it), or the user's cache for shipped weights (their folder is
  the repository's)."""
  if a.pretrained is not None:
    return cli.user_cache_dir("jax_cache")
  return os.path.join(a.workdir, cli.WORKDIR_CACHE)


def main(argv=None):
  a = apply_defaults(parse_args(sys.argv[1:] if argv is None else argv))
  splits = check_args(a)
  if not a.no_compile_cache:
    cli.use_compile_cache(compile_cache_dir(a))
  e = eval_section(a)
  dirs = {k: getattr(a, f"{k}_dir") for k in DIRS + (policies.PLANS,) if getattr(a, f"{k}_dir")}
  if a.tasks and a.suite:
    raise ValueError(f"--tasks {a.tasks!r} and --suite {a.suite!r}: give one")
  if a.tasks or a.suite:
    results = policies.evaluate_tasks(
        a.workdir, policies.options_from_config(e), tasks=suites.resolve(a.tasks or a.suite),
        policy=a.policy, episodes=e.episodes, batch_size=e.batch, seed=e.seed, out_dir=a.out,
        max_videos=e.videos, dirs=dirs)
    print(results["markdown_table"])
    print(json.dumps({"out": results["out_dir"]}))
    return results
  results = policies.evaluate_workdir(
      a.workdir, policies.options_from_config(e), policy=a.policy, episodes=e.episodes,
      batch_size=e.batch, seed=e.seed, out_dir=a.out, splits=splits, max_videos=e.videos,
      dirs=dirs, concurrent=jax.default_backend() == "cpu",   # the splits at once: 30% less time
      save_plans=a.save_plans)
  print(results["markdown_table"])
  if results.get("breakdown_markdown"):
    print(results["breakdown_markdown"])
  print(json.dumps({"out": results["out_dir"]}))
  return results


if __name__ == "__main__":
  run_main(main, prog="experiments.evaluate")
