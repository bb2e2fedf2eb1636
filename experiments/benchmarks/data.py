"""Demo generation throughput: episodes/s and frames/s of jit(vmap(reset, oracle, step, render)).

GPU:  python -m experiments.benchmark data --batch 1024,4096,8192 --reps 3
CPU:  python -m experiments.benchmark data --tiny
Each row times whole batches of full episodes (rendering every frame) after a
compile call, and extrapolates the time 200k episodes would take.
"""
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from unipi_jax.data import generate


def add_args(p):
  p.add_argument("--task", default="paint_place")
  p.add_argument("--split", default="seen")
  p.add_argument("--resolution", default="48x64")
  p.add_argument("--batch", default="1024,4096", help="comma-separated batch sizes")
  p.add_argument("--reps", type=int, default=3, help="timed batches per batch size")
  p.add_argument("--target_episodes", type=int, default=200_000)
  p.add_argument("--tiny", action="store_true", help="CPU smoke run: batch 8, one timed batch")
  p.add_argument("--collect", default="scan", choices=generate.COLLECT_MODES,
                 help="how frames are gathered in the episode loop (see data.generate.episode)")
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
  batches = [8] if args.tiny else [int(b) for b in str(args.batch).split(",")]
  reps = 1 if args.tiny else args.reps
  env = generate.make_env(args.task, args.split, generate.parse_resolution(args.resolution))
  length = env.config.episode_length
  batch_fn = generate.make_batch_fn(env, length, args.collect)
  key = jax.random.key(0)
  goal_fn = lambda idx: env.demo_goals(0, idx)
  rows = []
  for b in batches:
    compile_s, _ = _time_batch(batch_fn, key, goal_fn, b, reps)
    times, succ = [], []
    for r in range(reps):
      dt, out = _time_batch(batch_fn, key, goal_fn, b, r)
      times.append(dt)
      succ.append(np.asarray(out["success"]))
    dt = float(np.median(times))
    eps = b / dt
    rows.append({"task": args.task, "resolution": args.resolution, "batch": b,
                 "steps": length, "first_call_s": compile_s, "batch_s": dt, "episodes_per_s": eps,
                 "frames_per_s": eps * (length + 1), "oracle_success": float(np.concatenate(succ).mean()),
                 "collect": args.collect,
                 f"est_s_for_{args.target_episodes}": args.target_episodes / eps,
                 "device": jax.devices()[0].device_kind})
  return rows
