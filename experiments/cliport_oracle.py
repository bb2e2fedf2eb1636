"""Oracle success of CLIPort-suite tasks on fresh episodes (no rendering).

    python -m experiments.cliport_oracle --task put-block-in-bowl-unseen-colors --episodes 1000 --batch 200

Episode i runs from fold_in(PRNGKey(seed), i) with goal `env.demo_goals(seed, [i])`, so batches
of any size give the same episodes. Prints one JSON line per task.
"""
import argparse
import json
import time

import jax
import numpy as np

from unipi_jax.envs import registry


def oracle_success(env, episodes, batch, seed=0, log=False, start=0):
  """dict: episodes start..episodes-1, successes, rate, seconds (the first batch includes the compile)."""
  length = env.config.episode_length
  env.check_demo_length(length)

  def one(key, goal):
    s = env.reset(key, goal)
    s, _ = jax.lax.scan(lambda s, _: (env.step(s, env.oracle_action(s)), None), s, None, length=length)
    return env.success(s)
  fn = jax.jit(jax.vmap(one))
  base = jax.random.PRNGKey(seed)
  ok, t0 = [], time.time()
  first = start
  for start in range(first, episodes, batch):
    idx = np.arange(start, start + batch)
    keys = jax.vmap(lambda i: jax.random.fold_in(base, i))(idx)
    ok.append(np.asarray(fn(keys, env.demo_goals(seed, idx)))[:episodes - start])
    if log:
      print(f"  {env.config.split} episodes {start + len(ok[-1])}/{episodes}: "
            f"{int(sum(o.sum() for o in ok))} solved, {time.time() - t0:.0f} s", flush=True)
  ok = np.concatenate(ok)
  return {"episodes": int(ok.size), "successes": int(ok.sum()), "rate": float(ok.mean()),
          "seconds": round(time.time() - t0, 1), "failed": np.flatnonzero(~ok).tolist()[:20]}


def main():
  p = argparse.ArgumentParser(description=__doc__)
  p.add_argument("--task", action="append", required=True)
  p.add_argument("--episodes", type=int, default=1000)
  p.add_argument("--batch", type=int, default=200)
  p.add_argument("--seed", type=int, default=0)
  p.add_argument("--split", default=None)
  p.add_argument("--start", type=int, default=0, help="first episode index (to continue a run)")
  a = p.parse_args()
  for name in a.task:
    env = registry.make(name, **({"split": a.split} if a.split else {}))
    row = oracle_success(env, a.episodes, a.batch, a.seed, log=True, start=a.start)
    print(json.dumps({"task": name, "split": env.config.split, **row}), flush=True)


if __name__ == "__main__":
  main()
