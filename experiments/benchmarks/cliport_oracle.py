"""Oracle success of CLIPort-suite environments, without rendering.

CPU:  python -m experiments.benchmarks.cliport_oracle --env stack-block-pyramid-seq-seen-colors \
        --episodes 1000 --batch 32
Episode i of a run with seed s starts from `fold_in(key(s), i)` with goal
`env.demo_goals(s, [i])`, as demo generation does, so any batch size gives the
same episodes. Prints one progress line per batch and a final JSON row with the
success rate overall and per goal kind ("batch_seconds": the time of the
batches, compiles included). `--progress FILE` makes a run resumable.
"""
import argparse
import json
import os
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from unipi_jax.envs import registry


def make_success_fn(env, length=None):
  """`fn(seed_key, indices int32[B], goals int32[B, G]) -> bool[B]`, jitted: the oracle's
  episodes of `length` steps (default: the config's) from `fold_in(seed_key, i)`."""
  length = env.config.episode_length if length is None else length
  env.check_demo_length(length)

  def episode(key, goal):
    def body(s, _):
      return env.step(s, env.oracle_action(s)), None
    final, _ = jax.lax.scan(body, env.reset(key, goal), None, length=length)
    return env.success(final)

  def batch(key, indices, goals):
    keys = jax.vmap(lambda i: jax.random.fold_in(key, i))(indices)
    return jax.vmap(episode)(keys, goals)
  return jax.jit(batch)


def _load(path):
  """{start index: (ok list, seconds)} of the batches already in a progress file."""
  done = {}
  if path and os.path.exists(path):
    with open(path) as f:
      for line in f:
        r = json.loads(line)
        done[r["start"]] = (r["ok"], r["seconds"])
  return done


def oracle_success(env_name, episodes, batch, seed=0, split=None, log=print, progress=None):
  """Dict row: episodes, success rate overall and per goal kind, seconds, failed goals.

  With `progress` (a path), each finished batch is appended to it as a JSON line and batches
  already there are not run again, so an interrupted run continues where it stopped."""
  env = registry.make(env_name, **({} if split is None else {"split": split}))
  fn = make_success_fn(env)
  t0 = time.time()
  done = _load(progress)
  oks, goals, seconds = [], [], 0.0
  for start in range(0, episodes, batch):
    idx = np.arange(start, min(start + batch, episodes), dtype=np.int32)
    g = env.demo_goals(seed, idx)
    if start in done:
      ok, dt = np.asarray(done[start][0], bool), done[start][1]
    else:
      t = time.time()
      ok = np.asarray(fn(jax.random.key(seed), jnp.asarray(idx), jnp.asarray(g)))
      dt = time.time() - t
      if progress:
        with open(progress, "a") as f:
          f.write(json.dumps({"start": start, "ok": ok.tolist(), "seconds": round(dt, 2)}) + "\n")
    oks.append(ok)
    goals.append(g)
    seconds += dt
    log(f"{env_name}: {start + len(idx)} episodes, {time.time() - t0:.0f} s, "
        f"success {np.concatenate(oks).mean():.4f}")
  ok, goals = np.concatenate(oks), np.concatenate(goals)
  kinds = env.goal_kinds(goals)
  return {"env": env_name, "split": env.config.split, "episodes": int(len(ok)),
          "success": float(ok.mean()), "batch_seconds": round(seconds, 1),
          "per_kind": {k: [float(ok[kinds == i].mean()) if (kinds == i).any() else None,
                           int((kinds == i).sum())] for i, k in enumerate(env.GOAL_KINDS)},
          "failed_goals": goals[~ok][:20].tolist()}


def main(argv=None):
  p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  p.add_argument("--env", required=True)
  p.add_argument("--episodes", type=int, default=1000)
  p.add_argument("--batch", type=int, default=32)
  p.add_argument("--seed", type=int, default=0)
  p.add_argument("--split", default=None)
  p.add_argument("--progress", default=None, help="JSON-lines file of finished batches (resumable)")
  args = p.parse_args(argv)
  row = oracle_success(args.env, args.episodes, args.batch, args.seed, args.split,
                       log=lambda s: print(s, flush=True), progress=args.progress)
  print(json.dumps(row), flush=True)


if __name__ == "__main__":
  sys.exit(main())
