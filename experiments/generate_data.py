"""Generates oracle demonstrations into a sharded dataset directory.

  python -m experiments.generate_data --task paint_place --split seen --episodes 200000 \\
      --out /data/paint_place_seen --resolution 48x64 --batch 4096 --seed 0 --preview 8

Resumable: rerunning the same command after a kill skips the shards already
written and verified. ``--preview K`` also writes ``DIR/preview.gif`` (a grid of
the first K episodes captioned with their instructions).
"""
import argparse
import json
import os
import sys

from experiments.cli import run_main
from unipi_jax.data import dataset, generate, preview


def parse_args(argv):
  p = argparse.ArgumentParser(prog="python -m experiments.generate_data", description=__doc__,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
  p.add_argument("--task", default="paint_place", help="registered environment name")
  p.add_argument("--split", default="seen", choices=("seen", "novel", "all"))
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
  p.add_argument("--no_progress", action="store_true")
  return p.parse_args(argv)


def write_preview(out_dir, k, path):
  ds = dataset.DemoDataset.open(out_dir)
  shard = ds.shard(0, ["frames", "instruction", "success"])
  k = min(k, shard["frames"].shape[0])
  stored_every_step = ds.manifest["config"].get("frame_stride", 1) == 1
  return preview.write_gif(path, shard["frames"][:k], list(shard["instruction"][:k]),
                           columns=min(k, 4), scale=2, fps=12 if stored_every_step else 5,
                           frame_stride=2 if stored_every_step else 1,
                           success=shard["success"][:k])


def main(argv=None):
  args = parse_args(sys.argv[1:] if argv is None else argv)
  if args.episodes < 1:
    raise ValueError(f"--episodes must be >= 1, got {args.episodes}")
  manifest = generate.generate(
      args.task, args.split, args.episodes, args.out, generate.parse_resolution(args.resolution),
      args.seed, batch_size=args.batch, episodes_per_shard=args.episodes_per_shard,
      overwrite=args.overwrite, progress=not args.no_progress, compress=not args.no_compress,
      frame_stride=args.frame_stride)
  summary = {"out": args.out, "episodes": manifest["episodes"], "shards": manifest["num_shards"],
             "success_rate": manifest.get("success_rate")}
  if args.preview:
    summary["preview"] = write_preview(args.out, args.preview,
                                       args.preview_path or os.path.join(args.out, "preview.gif"))
  print(json.dumps(summary))
  return summary


if __name__ == "__main__":
  run_main(main, prog="experiments.generate_data")
