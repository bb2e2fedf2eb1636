"""Side-by-side image: our JAX renderer vs mujoco.Renderer (OpenGL) on one random task state.

  MUJOCO_GL=egl python -m experiments.render_compare --out docs/render_parity.png

Panels (left to right): ours RGB, MuJoCo RGB, ours segmentation, MuJoCo segmentation.
"""
import argparse
import copy
import os

os.environ.setdefault("MUJOCO_GL", "egl")

import jax  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402
from PIL import Image  # noqa: E402

from unipi_jax import envs  # noqa: E402
from unipi_jax.envs import render  # noqa: E402


def _palette(seg, n):
  colours = np.random.default_rng(7).uniform(0.2, 1.0, (n + 1, 3))
  colours[-1] = 0.0  # background (-1)
  return (colours[seg] * 255).astype(np.uint8)


def main(argv=None):
  p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  p.add_argument("--out", default="docs/render_parity.png")
  p.add_argument("--env", default="paint_place")
  p.add_argument("--height", type=int, default=120)
  p.add_argument("--width", type=int, default=160)
  p.add_argument("--seed", type=int, default=0)
  p.add_argument("--scale", type=int, default=3)
  args = p.parse_args(argv)
  env = envs.make(args.env)
  state = jax.jit(env.reset)(jax.random.PRNGKey(args.seed))
  model, data = env.to_mujoco(state)
  model = copy.copy(model)
  model.geom_rgba[:] = np.asarray(state.geom_rgba)
  cam = model.camera(env.scene.camera).name
  renderer = render.make_renderer(model, render.RenderConfig(height=args.height, width=args.width,
                                                             camera=cam))
  ours = jax.tree.map(np.asarray, jax.jit(lambda p, m, c: render.render(renderer, p, m, c))(
      data.geom_xpos, data.geom_xmat, model.geom_rgba))
  with mujoco.Renderer(model, args.height, args.width) as mr:
    mr.update_scene(data, camera=cam)
    ref_rgb = mr.render().copy()
    mr.enable_segmentation_rendering()
    mr.update_scene(data, camera=cam)
    ids = mr.render()
  ref_seg = np.where(ids[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM), ids[..., 0], -1)
  gap = np.full((args.height, 4, 3), 255, np.uint8)
  row = np.concatenate([ours.rgb, gap, ref_rgb, gap, _palette(ours.seg, model.ngeom), gap,
                        _palette(ref_seg, model.ngeom)], axis=1)
  img = Image.fromarray(row).resize((row.shape[1] * args.scale, row.shape[0] * args.scale),
                                    Image.NEAREST)
  os.makedirs(os.path.dirname(args.out) or ".", exist_ok=True)
  tmp = args.out + ".tmp.png"
  img.save(tmp)
  os.replace(tmp, args.out)
  agree = (ours.seg == ref_seg).mean()
  print(f"wrote {args.out}; segmentation agrees on {100 * agree:.2f}% of pixels")


if __name__ == "__main__":
  from experiments.cli import run_main
  run_main(main, prog="experiments.render_compare")
