"""Pool several evaluations of one policy into one table over all their scenes.

  python -m experiments.pool_results runs/pretrained_s0 runs/pretrained_s2 ... --out runs/pooled

Each folder is an `experiments.evaluate --out` folder (results.json). The runs must share
every setting but the seed, the batch size and the backend, and have distinct seeds.
Writes OUT/results.json and OUT/report.md: the success table (split x kind, mean +-
binomial and bootstrap s.e.), the failure breakdown per split and per instruction kind
(for runs that record each episode's stages), and each run's counts; prints the tables.
"""
import argparse

from experiments.cli import run_main
from unipi_jax.envs import registry
from unipi_jax.eval import pool


def parse_args(argv=None):
  p = argparse.ArgumentParser(prog="python -m experiments.pool_results", description=__doc__,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
  p.add_argument("dirs", nargs="+", help="evaluation folders (each with results.json)")
  p.add_argument("--out", required=True, help="where to write the pooled results.json, report.md")
  p.add_argument("--task", default="paint_place", help="the env the evaluations ran on "
                 "(registry name): its goal tables give each instruction's kind")
  p.add_argument("--bootstrap", type=int, default=1000, help="bootstrap resamples (0: off)")
  return p.parse_args(argv)


def main(argv=None):
  a = parse_args(argv)
  runs = pool.load(a.dirs)
  env = registry.make(a.task)
  pooled = pool.pool(runs, env, names=a.dirs, bootstrap=a.bootstrap)
  pool.write(pooled, a.out, title=f"Pooled evaluation of {len(runs)} runs")
  print(pooled["markdown_table"])
  if pooled["breakdown_markdown"]:
    print(pooled["breakdown_markdown"])
  print(f"wrote {a.out}/results.json, {a.out}/report.md", flush=True)
  return pooled


if __name__ == "__main__":
  run_main(main, "experiments.pool_results")
