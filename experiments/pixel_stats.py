"""Pixel statistics of the task camera from the segmentation of many random reset scenes.

  python -m experiments.pixel_stats --task paint_place --scenes 256 --resolution 48x64 --json out.json

Prints the fraction of pixels on the table or on something standing on it, the pixel area of
blocks, bowls, box and arm, block extents, the largest table distance one pixel covers in the
workspace, and the closest class colours (see `unipi_jax.envs.pixel_stats`). `--set k=v`
overrides any config field (e.g. `--set camera_fovy=58.0`). `--save_frames F.npy` keeps the
first `--picture_scenes` RGB frames; `--picture P.png --before_frames F.npy` writes a grid of
those scenes, before (left) vs now (right), upscaled with nearest neighbour.
"""
import argparse
import ast
import io

import numpy as np

from unipi_jax import atomic
from unipi_jax.data import generate
from unipi_jax.envs import pixel_stats as ps
from unipi_jax.envs import registry


def parse_overrides(items):
  """['k=v', ...] -> {k: literal v} (strings that are not Python literals stay strings)."""
  out = {}
  for item in items or ():
    if "=" not in item:
      raise ValueError(f"--set {item!r}: expected KEY=VALUE")
    k, v = item.split("=", 1)
    try:
      out[k] = ast.literal_eval(v)
    except (ValueError, SyntaxError):
      out[k] = v
  return out


def picture(before, after, scale=5, gap=4):
  """uint8 grid: one row per scene, before | after, each upscaled `scale` x by nearest neighbour."""
  if before.shape != after.shape:
    raise ValueError(f"before frames {before.shape} and after frames {after.shape} differ in shape")
  up = lambda im: np.repeat(np.repeat(im, scale, 0), scale, 1)
  rows = []
  for b, a in zip(before, after):
    rows.append(np.concatenate([up(b), np.full((b.shape[0] * scale, gap, 3), 255, np.uint8), up(a)], 1))
    rows.append(np.full((gap, rows[-1].shape[1], 3), 255, np.uint8))
  return np.concatenate(rows[:-1], 0)


def main(argv=None):
  p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  p.add_argument("--task", default="paint_place")
  p.add_argument("--split", default="all")
  p.add_argument("--scenes", type=int, default=256)
  p.add_argument("--resolution", default="48x64")
  p.add_argument("--seed", type=int, default=0)
  p.add_argument("--batch", type=int, default=64)
  p.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE")
  p.add_argument("--json", default=None)
  p.add_argument("--save_frames", default=None)
  p.add_argument("--picture", default=None)
  p.add_argument("--before_frames", default=None)
  p.add_argument("--picture_scenes", type=int, default=4)
  args = p.parse_args(argv)
  h, w = generate.parse_resolution(args.resolution)
  if args.scenes < 1:
    raise ValueError(f"--scenes={args.scenes}: expected >= 1")
  if args.picture and not args.before_frames:
    raise ValueError("--picture needs --before_frames (frames saved with --save_frames)")
  overrides = parse_overrides(args.set)
  if hasattr(registry.make_config(args.task), "split"):
    overrides.setdefault("split", args.split)
  env = registry.make(args.task, height=h, width=w, **overrides)
  stats, out = ps.pixel_stats(env, args.scenes, args.seed, args.batch)
  stats["task"], stats["overrides"] = args.task, {k: repr(v) for k, v in overrides.items()}
  for line in ps.format_table(stats):
    print(line)
  if args.json:
    atomic.write_json(args.json, stats)
  frames = out.rgb[:args.picture_scenes]
  if args.save_frames:
    buf = io.BytesIO()
    np.save(buf, frames, allow_pickle=False)
    atomic.write_bytes(args.save_frames, buf.getvalue())
  if args.picture:
    import imageio.v2 as imageio  # noqa: PLC0415
    before = np.load(args.before_frames, allow_pickle=False)[:len(frames)]
    buf = io.BytesIO()
    imageio.imwrite(buf, picture(before, frames), format="png")
    atomic.write_bytes(args.picture, buf.getvalue())
  return stats


if __name__ == "__main__":
  from experiments.cli import run_main
  run_main(main, prog="experiments.pixel_stats")
