"""Generates oracle demonstrations into a sharded dataset directory.

  python -m experiments.generate_data --task paint_place --split seen --episodes 200000 \\
      --out /data/paint_place_seen --resolution 48x64 --batch 4096 --seed 0 --preview 8

  # one mixed-task dataset: episodes split evenly over the tasks, generated batched per task
  python -m experiments.generate_data --suite cliport_train --vocab_tasks cliport_test \\
      --episodes 200000 --out /data/cliport_train --batch 4096 --frame_stride 4 \\
      --compile_processes 11
  python -m experiments.generate_data --task paint_place,OTHER --episodes 64 --out /tmp/mixed

  # the same programs compiled into the persistent cache only (no data); a later run of the
  # command without --compile_only loads them instead of compiling
  python -m experiments.generate_data --suite cliport_train --episodes 200000 --out /data/x \\
      --batch 4096 --frame_stride 4 --compile_processes 11 --compile_only

Resumable: rerunning the same command after a kill skips the shards already
written and verified. ``--preview K`` also writes ``DIR/preview.gif`` (a grid of
the first K episodes captioned with their instructions).
"""
import argparse
import json
import os
import sys
import time

import numpy as np

from experiments.cli import run_main, use_compile_cache, user_cache_dir
from unipi_jax.data import dataset, generate, mixed, preview, writer


def parse_args(argv):
  p = argparse.ArgumentParser(prog="python -m experiments.generate_data", description=__doc__,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
  p.add_argument("--task", default=None,
                 help="registered environment name (default paint_place), or comma-separated "
                      "names (or suites) for one mixed-task dataset")
  p.add_argument("--suite", default=None, help="a suite of unipi_jax.envs.suites (e.g. "
                 "cliport_train): one mixed-task dataset of its tasks")
  p.add_argument("--vocab_tasks", default="", help="mixed datasets: tasks (or a suite) whose "
                 "instructions join the tokenizer's corpus without demos (e.g. cliport_test)")
  p.add_argument("--split", default=None,
                 help="instruction split (paint_place: seen, novel, all; default: each task's own)")
  p.add_argument("--episodes", type=int, required=True)
  p.add_argument("--out", required=True, help="dataset directory")
  p.add_argument("--resolution", default="48x64", help="HEIGHTxWIDTH of the frames")
  p.add_argument("--batch", type=int, default=256, help="episodes per jitted batch")
  p.add_argument("--episodes_per_shard", type=int, default=1024)
  p.add_argument("--seed", type=int, default=0)
  p.add_argument("--preview", type=int, default=0, metavar="K", help="write a GIF of K episodes")
  p.add_argument("--preview_path", default=None, help="GIF path (default DIR/preview.gif)")
  p.add_argument("--overwrite", action="store_true", help="discard a different run in --out")
  p.add_argument("--no_compress", action="store_true", help="store shards uncompressed (np.savez)")
  p.add_argument("--frame_stride", type=int, default=1,
                 help="store every k-th frame (4 keeps the 20- and 10-frame levels; actions stay per step)")
  p.add_argument("--writers", type=int, default=writer.DEFAULT_WRITERS,
                 help="threads compressing and writing shards while the next is generated "
                      "(0: one after another)")
  p.add_argument("--compile_processes", type=int, default=0, metavar="N",
                 help="mixed datasets: compile the tasks' programs in up to N processes of "
                      "their own first (through the persistent compilation cache, default "
                      "~/.cache/unipi_jax/jax_cache), while this one traces them (on a GPU "
                      "machine's 16 cores, processes compiled the 11 CLIPort tasks where threads "
                      "did not). 0: threads")
  p.add_argument("--task_threads", type=int, default=mixed.DEFAULT_TASK_THREADS, metavar="N",
                 help="mixed datasets: tasks written at once (the device makes one task's "
                      "batches while another's last shards are written)")
  p.add_argument("--compile_only", action="store_true",
                 help="mixed datasets with --compile_processes: compile the tasks' programs into "
                      "the persistent compilation cache and stop, writing no data (a later run "
                      "of the same command loads them instead of compiling)")
  p.add_argument("--no_progress", action="store_true")
  return p.parse_args(argv)


def write_preview(out_dir, k, path):
  """A GIF of `k` episodes: the first shard's first `k`; for a mixed dataset, the first
  episode of each of the first `k` tasks (its first shards are one per task), captioned
  with the task name and instruction."""
  ds = dataset.DemoDataset.open(out_dir)
  keys = ["frames", "instruction", "success"]
  tasks = list(ds.manifest["config"].get("tasks") or ()) if ds.manifest.get("tasks") else []
  scale = 3 if tasks else 2   # room for the task name in the caption
  if tasks:
    shards = [ds.shard(i, keys) for i in range(min(k, len(tasks)))]
    frames = np.stack([s["frames"][0] for s in shards])
    captions = [f"{t}: {s['instruction'][0]}" for t, s in zip(tasks, shards)]
    success = np.array([s["success"][0] for s in shards])
  else:
    shard = ds.shard(0, keys)
    k = min(k, shard["frames"].shape[0])
    frames, captions, success = shard["frames"][:k], list(shard["instruction"][:k]), shard["success"][:k]
  k = len(captions)
  stored_every_step = ds.manifest["config"].get("frame_stride", 1) == 1
  return preview.write_gif(path, frames, captions, columns=min(k, 4), scale=scale,
                           fps=12 if stored_every_step else 5,
                           frame_stride=2 if stored_every_step else 1, success=success)


def compile_only(args, spec, resolution, t0):
  """`--compile_only`: the programs the same command without it would compile, compiled into
  the persistent cache; nothing is written under --out. Returns the summary it prints."""
  if not (args.suite or "," in spec) or args.compile_processes < 1:
    raise ValueError(f"--compile_only with --task {spec!r} and --compile_processes "
                     f"{args.compile_processes}; expected a mixed dataset (--suite, or --task "
                     "a,b) and --compile_processes >= 1 (only they read the programs back from "
                     "the cache)")
  cache = use_compile_cache(user_cache_dir("jax_cache"))
  envs = mixed.make_envs(spec, resolution, args.split)
  counts = mixed.task_episodes(args.episodes, list(envs))
  # overwrite: every task's program, whatever --out holds (nothing is written there)
  fns, compile_s = mixed.compile_tasks(envs, counts, args.out, args.seed, args.split, args.batch,
                                       overwrite=True, processes=args.compile_processes,
                                       frame_stride=args.frame_stride)
  summary = {"compile_only": True, "cache": cache, "tasks": sorted(fns),
             "compile_seconds": round(compile_s, 2),
             "seconds": round(time.perf_counter() - t0, 2)}
  print(json.dumps(summary))
  return summary


def main(argv=None):
  args = parse_args(sys.argv[1:] if argv is None else argv)
  if args.episodes < 1:
    raise ValueError(f"--episodes must be >= 1, got {args.episodes}")
  if args.task and args.suite:
    raise ValueError(f"--task {args.task!r} and --suite {args.suite!r}: give one")
  spec = args.suite or args.task or "paint_place"
  common = dict(batch_size=args.batch, episodes_per_shard=args.episodes_per_shard,
                overwrite=args.overwrite, progress=not args.no_progress,
                compress=not args.no_compress, frame_stride=args.frame_stride,
                writers=args.writers)
  resolution = generate.parse_resolution(args.resolution)
  t0 = time.perf_counter()
  if args.compile_processes < 0:
    raise ValueError(f"--compile_processes {args.compile_processes}; expected >= 0")
  if args.task_threads < 1:
    raise ValueError(f"--task_threads {args.task_threads}; expected >= 1 (tasks written at once)")
  if args.compile_only:
    return compile_only(args, spec, resolution, t0)
  if args.suite or "," in spec:
    if args.compile_processes:   # the processes hand their programs over in the cache
      use_compile_cache(user_cache_dir("jax_cache"))
    timings = {}
    manifest = mixed.generate_mixed(spec, args.episodes, args.out, resolution, args.seed,
                                    split=args.split, vocab_tasks=args.vocab_tasks,
                                    compile_processes=args.compile_processes,
                                    task_threads=args.task_threads, timings=timings, **common)
  else:
    if args.vocab_tasks:
      raise ValueError(f"--vocab_tasks {args.vocab_tasks!r} applies to mixed-task datasets "
                       "(--task a,b or --suite); expected none for one task")
    manifest = generate.generate(spec, args.split or "seen", args.episodes, args.out, resolution,
                                 args.seed, **common)
  seconds = time.perf_counter() - t0
  summary = {"out": args.out, "episodes": manifest["episodes"], "shards": manifest["num_shards"],
             "success_rate": manifest.get("success_rate"),
             # this command's wall time (building the envs, compiling, generating, writing; a
             # resumed or finished run counts only what it did)
             "seconds": round(seconds, 2), "episodes_per_s": round(manifest["episodes"] / seconds, 1)}
  if manifest.get("tasks"):
    summary["tasks"] = {t: {"episodes": m["episodes"], "success_rate": m["success_rate"]}
                        for t, m in manifest["tasks"].items()}
    # seconds from the compiles' start (after the envs were built) to each task's program
    # being ready and to its last shard written (a task found complete has neither)
    for key in ("program_ready_s", "written_s"):
      for t, v in timings.get(key, {}).items():
        summary["tasks"][t][key] = v
  if args.preview:
    summary["preview"] = write_preview(args.out, args.preview,
                                       args.preview_path or os.path.join(args.out, "preview.gif"))
  print(json.dumps(summary))
  return summary


if __name__ == "__main__":
  run_main(main, prog="experiments.generate_data")
