"""Oracle success of task environments over fresh episodes, without rendering.

GPU:  python -m experiments.benchmark oracle --task cliport_train,cliport_test --episodes 1000 --batch 1000
CPU:  python -m experiments.benchmark oracle --task stack-block-pyramid-seq-seen-colors --episodes 1000 \
        --batch 16 --progress runs/oracle
`--task` takes task names and suites (`unipi_jax.envs.suites`). Episode i of a task
with seed s starts from `fold_in(key(s), i)` with goal `env.demo_goals(s, [i])`, as
demo generation does, so any batch size gives the same episodes. One progress line
per batch; one row per task with the success rate overall and per goal kind
("batch_s": the batches' time, the first one's compile included). `--progress DIR`
keeps each task's finished batches in DIR/<task>.jsonl, so an interrupted run
continues where it stopped. On a 2-core CPU, batches above 16 of tasks with colliding
block stacks (the pyramid) can stall in MJX's solver (BUILD.md, "The CLIPort suite").
"""
import json
import os
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from unipi_jax.data import generate
from unipi_jax.envs import registry, suites


def add_args(p):
  p.add_argument("--task", default="cliport_train,cliport_test",
                 help="comma-separated task names and suites")
  p.add_argument("--episodes", type=int, default=1000, help="episodes per task")
  p.add_argument("--batch", type=int, default=200)
  p.add_argument("--seed", type=int, default=0)
  p.add_argument("--split", default=None, help="instruction split (default: each task's own)")
  p.add_argument("--progress", default=None, metavar="DIR",
                 help="keep finished batches in DIR/<task>.jsonl (resumable)")


def _finished(path):
  """{start index: (ok list, seconds)} of the batches already in a progress file."""
  done = {}
  if path and os.path.exists(path):
    with open(path) as f:
      for line in f:
        if line.strip():
          r = json.loads(line)
          done[r["start"]] = (r["ok"], r["seconds"])
  return done


def task_success(name, episodes, batch, seed=0, split=None, progress=None, log=None):
  """The row of one task: episodes, success overall and per goal kind, seconds, failed goals."""
  env = registry.make(name, **({} if split is None else {"split": split}))
  fn = generate.make_success_fn(env)
  done = _finished(progress)
  oks, goals, seconds, t0 = [], [], 0.0, time.perf_counter()
  for start in range(0, episodes, batch):
    idx = np.arange(start, min(start + batch, episodes), dtype=np.int32)
    g = env.demo_goals(seed, idx)
    if start in done:
      ok, dt = np.asarray(done[start][0], bool), done[start][1]
    else:
      t = time.perf_counter()
      ok = np.asarray(fn(jax.random.key(seed), jnp.asarray(idx), jnp.asarray(g)))
      dt = time.perf_counter() - t
      if progress:
        with open(progress, "a") as f:
          f.write(json.dumps({"start": start, "ok": ok.tolist(), "seconds": round(dt, 2)}) + "\n")
    oks.append(ok)
    goals.append(g)
    seconds += dt
    if log:
      log(f"{name}: {start + len(idx)}/{episodes} episodes, {int(np.concatenate(oks).sum())} solved, "
          f"{time.perf_counter() - t0:.0f} s")
  ok, goals = np.concatenate(oks), np.concatenate(goals)
  kinds = env.goal_kinds(goals)
  per_kind = {k: f"{ok[kinds == i].mean():.4f} (n={int((kinds == i).sum())})"
              for i, k in enumerate(env.GOAL_KINDS) if (kinds == i).any()}
  return {"task": name, "split": env.config.split, "episodes": int(ok.size),
          "solved": int(ok.sum()), "success": float(ok.mean()), "per_kind": json.dumps(per_kind),
          "batch_s": round(seconds, 1), "failed_goals": json.dumps(goals[~ok][:10].tolist()),
          "device": jax.devices()[0].device_kind}


def main(args):
  tasks = suites.resolve(args.task)
  if args.episodes < 1 or args.batch < 1:
    raise ValueError(f"--episodes {args.episodes} --batch {args.batch}: expected >= 1 each")
  if args.progress:
    os.makedirs(args.progress, exist_ok=True)
  log = lambda s: print(s, file=sys.stderr, flush=True)
  return [task_success(t, args.episodes, args.batch, args.seed, args.split,
                       os.path.join(args.progress, f"{t}.jsonl") if args.progress else None, log)
          for t in tasks]
