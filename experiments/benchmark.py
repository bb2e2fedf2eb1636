"""Benchmarks, run on the GPU machine: `python -m experiments.benchmark <suite> [flags]`.

Suites live in `experiments/benchmarks/<suite>.py`, each with `add_args(parser)`
and `main(args) -> list[dict]` (rows of the printed table). Every suite prints a
table last and, with `--json PATH`, writes its rows as JSON lines.
"""
import argparse
import importlib
import json
import sys

from experiments.cli import run_main

SUITES = ("sampler", "envs", "models", "data", "oracle", "train", "faults")


def _print_table(rows):
  if not rows:
    return
  keys = list(dict.fromkeys(k for r in rows for k in r))
  width = {k: max(len(k), *(len(_fmt(r.get(k, ""))) for r in rows)) for k in keys}
  print(" | ".join(k.ljust(width[k]) for k in keys))
  print("-|-".join("-" * width[k] for k in keys))
  for r in rows:
    print(" | ".join(_fmt(r.get(k, "")).ljust(width[k]) for k in keys))


def _fmt(v):
  if isinstance(v, float):
    return f"{v:.4g}"
  return str(v)


def main(argv=None):
  argv = sys.argv[1:] if argv is None else argv
  parser = argparse.ArgumentParser(prog="python -m experiments.benchmark")
  sub = parser.add_subparsers(dest="suite", required=True)
  modules = {}
  for name in SUITES:
    try:
      mod = importlib.import_module(f"experiments.benchmarks.{name}")
    except ModuleNotFoundError as e:
      if e.name != f"experiments.benchmarks.{name}":
        raise
      continue
    modules[name] = mod
    p = sub.add_parser(name, help=(mod.__doc__ or "").strip().splitlines()[0] if mod.__doc__ else None)
    p.add_argument("--json", default=None, help="write rows as JSON lines here")
    mod.add_args(p)
  args = parser.parse_args(argv)
  rows = modules[args.suite].main(args)
  if args.json:
    with open(args.json, "w") as f:
      for r in rows:
        f.write(json.dumps(r) + "\n")
  _print_table(rows)


if __name__ == "__main__":
  run_main(main, prog="experiments.benchmark")
