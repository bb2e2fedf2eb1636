"""Demo generation throughput: episodes/s and frames/s of jit(vmap(reset, oracle, step, render)).

GPU:  python -m experiments.benchmark data --batch 1024,4096,8192 --reps 3
      python -m experiments.benchmark data --task cliport_train --batch 4096 --frame_stride 4 \
          --compile_processes 11
CPU:  python -m experiments.benchmark data --tiny
Each row times whole batches of full episodes (rendering every `--frame_stride`-th frame,
as a strided dataset stores them) after a compile call, on the device alone (no copy to the
host, no writing), and extrapolates the time 200k episodes would take. Each row is also
printed to stderr as soon as it is measured (`[data] {json}`), so that a run cut short keeps
the tasks it finished. The tasks' programs compile one after another, or with
`--compile_processes N` all at once first (as `generate_data` compiles a mixed dataset's, in N
processes into the persistent compilation cache, so that a rerun loads them; "compile_s" is
that compile's seconds). `--task` takes a
task, tasks separated by commas, or a suite (`unipi_jax.envs.suites`); with several tasks a
last row per batch size gives the mixed dataset's rate, the tasks sharing the episodes evenly
(the tasks' time per episode averaged: a harmonic mean of their rates).
"""
import json
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from unipi_jax.data import generate
from unipi_jax.envs import suites


def add_args(p):
  p.add_argument("--task", default="paint_place",
                 help="a task, tasks separated by commas, or a suite (e.g. cliport_train)")
  p.add_argument("--split", default="",
                 help="a split every task has (paint_place: seen, novel, all); default: each "
                      "task's own (paint_place: seen)")
  p.add_argument("--frame_stride", type=int, default=1,
                 help="render and return every k-th frame only (generate_data --frame_stride)")
  p.add_argument("--resolution", default="48x64")
  p.add_argument("--batch", default="1024,4096", help="comma-separated batch sizes")
  p.add_argument("--reps", type=int, default=3, help="timed batches per batch size")
  p.add_argument("--target_episodes", type=int, default=200_000)
  p.add_argument("--tiny", action="store_true", help="CPU smoke run: batch 8, one timed batch")
  p.add_argument("--collect", default="scan", choices=generate.COLLECT_MODES,
                 help="how frames are gathered in the episode loop (see data.generate.episode)")
  p.add_argument("--compile_processes", type=int, default=0, metavar="N",
                 help="compile every task's program at once first, in N processes (0: each "
                      "before its task is timed)")
  p.add_argument("--oracle_success", type=int, default=0, metavar="N",
                 help="instead: paint_place's oracle success over N episodes per split (seen, novel), "
                      "no rendering (any task: `experiments.benchmark oracle`)")


def _time_batch(batch_fn, key, goal_fn, batch, rep):
  idx = np.arange(rep * batch, (rep + 1) * batch, dtype=np.int32)
  goals = jnp.asarray(goal_fn(idx))
  t = time.perf_counter()
  out = batch_fn(key, jnp.asarray(idx), goals)
  jax.block_until_ready(out)
  return time.perf_counter() - t, out


def oracle_success(args):
  """Rows of oracle success per split and instruction kind over ``args.oracle_success`` episodes."""
  from unipi_jax.envs.tasks.paint_place import language
  env = generate.make_env(args.task, "all", generate.parse_resolution(args.resolution))
  length = env.config.episode_length
  fn = generate.make_success_fn(env, length)
  b = int(str(args.batch).split(",")[-1])
  rows = []
  for split_name in ("seen", "novel"):
    t = time.perf_counter()
    succ, kinds = [], []
    for start in range(0, args.oracle_success, b):
      idx = np.arange(start, start + b)
      goals = env.demo_goals(1, idx, split=split_name)
      key = jax.random.key(1 + (split_name == "novel"))
      succ.append(np.asarray(fn(key, jnp.asarray(idx, jnp.int32), jnp.asarray(goals))))
      kinds.append(goals[:, 0])
      done = np.concatenate(succ)[:args.oracle_success]
      print(f"oracle {split_name}: {done.sum()}/{done.size} successful "
            f"({time.perf_counter() - t:.0f} s)", file=sys.stderr, flush=True)
    succ = np.concatenate(succ)[:args.oracle_success]
    kinds = np.concatenate(kinds)[:args.oracle_success]
    for name, mask in (("all", kinds >= 0), ("place", kinds == language.PLACE),
                       ("relation", kinds == language.RELATION)):
      rows.append({"split": split_name, "kind": name, "episodes": int(mask.sum()),
                   "success": float(succ[mask].mean()) if mask.any() else float("nan"),
                   "seconds": time.perf_counter() - t, "device": jax.devices()[0].device_kind})
  return rows


def main(args):
  if args.oracle_success:
    return oracle_success(args)
  if args.frame_stride < 1:
    raise ValueError(f"--frame_stride {args.frame_stride}; expected >= 1")
  if args.compile_processes < 0 or (args.compile_processes and args.collect != "scan"):
    raise ValueError(f"--compile_processes {args.compile_processes} with --collect "
                     f"{args.collect}; expected >= 0, and > 0 with 'scan' only")
  batches = [8] if args.tiny else [int(b) for b in str(args.batch).split(",")]
  reps = 1 if args.tiny else args.reps
  tasks = suites.resolve(args.task)
  resolution = generate.parse_resolution(args.resolution)
  split = args.split or None
  envs = {t: generate.make_env(t, split, resolution) for t in tasks}
  lengths = {t: generate.check_demo_length(env, args.frame_stride) for t, env in envs.items()}
  if args.compile_processes:    # the processes hand their programs over in the cache
    from experiments.cli import use_compile_cache, user_cache_dir
    use_compile_cache(user_cache_dir("jax_cache"))
  rows = []
  for b in batches:
    per_task, fns, together_s = [], {}, None
    if args.compile_processes:
      jobs = {t: (env, lengths[t], b, generate.demo_goal_fn(env, 0)(np.arange(b, dtype=np.int32)),
                  args.frame_stride) for t, env in envs.items()}
      fns, together_s = generate.compile_batch_fns(jobs, processes=args.compile_processes)
      print(f"[data] batch {b}: {len(fns)} program(s) compiled at once in {together_s:.1f} s",
            file=sys.stderr, flush=True)
    for t, env in envs.items():
      length = lengths[t]
      batch_fn = (fns[t] if t in fns else
                  generate.make_batch_fn(env, length, args.collect, args.frame_stride))
      key = jax.random.key(0)
      goal_fn = generate.demo_goal_fn(env, 0)
      first_s, _ = _time_batch(batch_fn, key, goal_fn, b, reps)
      times, succ = [], []
      for r in range(reps):
        dt, out = _time_batch(batch_fn, key, goal_fn, b, r)
        times.append(dt)
        succ.append(np.asarray(out["success"]))
      dt = float(np.median(times))
      eps = b / dt
      kept = length // args.frame_stride + 1
      per_task.append(eps)
      rows.append({"task": t, "resolution": args.resolution, "batch": b, "steps": length,
                   "frame_stride": args.frame_stride, "first_call_s": first_s, "batch_s": dt,
                   "episodes_per_s": eps, "frames_per_s": eps * kept,
                   "oracle_success": float(np.concatenate(succ).mean()), "collect": args.collect,
                   f"est_s_for_{args.target_episodes}": args.target_episodes / eps,
                   "device": jax.devices()[0].device_kind})
      if together_s is not None:
        rows[-1]["compile_s"] = together_s
      print(f"[data] {json.dumps(rows[-1])}", file=sys.stderr, flush=True)
    if len(tasks) > 1:
      eps = mixed_rate(per_task)
      rows.append({"task": f"mixed ({len(tasks)} tasks)", "resolution": args.resolution,
                   "batch": b, "frame_stride": args.frame_stride, "episodes_per_s": eps,
                   f"est_s_for_{args.target_episodes}": args.target_episodes / eps,
                   "device": jax.devices()[0].device_kind})
  return rows


def mixed_rate(rates):
  """Episodes/s of a dataset whose episodes the tasks share evenly, from each task's rate:
  n / sum(1 / rate)."""
  rates = [float(r) for r in rates]
  if not rates or min(rates) <= 0:
    raise ValueError(f"rates {rates}; expected positive episodes/s, one per task")
  return len(rates) / sum(1.0 / r for r in rates)
