"""Two policies or settings on the same scenes, episode by episode.

  python -m experiments.compare_results --a runs/rp_s5 runs/rp_s6 --b runs/g3_s5 runs/g3_s6

Each folder is an `experiments.evaluate --out` folder (results.json). The A and B folders
pair by seed and must hold the same scenes (the same seeds, episodes and splits: their
instructions are checked in order). Prints, per split and instruction kind, each side's
successes, the episodes only one side solved and the exact two-sided sign test of those
(the paired test: two evaluations of one scene set share its easy and hard scenes, so their
difference is measured more finely than two independent tables show). With --out, writes
OUT/results.json and OUT/report.md.
"""
import argparse
import os

from experiments.cli import run_main
from unipi_jax import atomic
from unipi_jax.envs import registry
from unipi_jax.eval import harness, pool


def parse_args(argv=None):
  p = argparse.ArgumentParser(prog="python -m experiments.compare_results", description=__doc__,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
  p.add_argument("--a", nargs="+", required=True, help="side A: evaluation folders, one a seed")
  p.add_argument("--b", nargs="+", required=True, help="side B: the same seeds' folders")
  p.add_argument("--task", default="paint_place", help="the env the evaluations ran on "
                 "(registry name): its goal tables give each instruction's kind")
  p.add_argument("--out", default=None, help="where to write results.json and report.md")
  return p.parse_args(argv)


def main(argv=None):
  a = parse_args(argv)
  result = pool.paired(pool.load(a.a), pool.load(a.b), registry.make(a.task),
                       names_a=a.a, names_b=a.b)
  print(result["markdown_table"], flush=True)
  if a.out:
    os.makedirs(a.out, exist_ok=True)
    atomic.write_json(os.path.join(a.out, harness.RESULTS_FILE),
                      {k: v for k, v in result.items() if k != "markdown_table"}, allow_nan=False)
    text = ("# Paired comparison\n\nA: " + ", ".join(a.a) + "\n\nB: " + ", ".join(a.b) + "\n\n"
            + result["markdown_table"] + "\n")
    atomic.write_bytes(os.path.join(a.out, harness.REPORT_FILE), text.encode())
    print(f"wrote {a.out}/results.json, {a.out}/report.md", flush=True)
  return result


if __name__ == "__main__":
  run_main(main, "experiments.compare_results")
