"""Synthetic primitive scenes and the render speed benchmark.

GPU: `python -m unipi_jax.envs.render_bench --batch 16384 --height 48 --width 64`
Task scenes with anti-aliasing: `... --env paint_place --supersample 1 2 3 --method auto`
"""
import argparse
import json
import time

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from unipi_jax.envs import registry
from unipi_jax.envs import render as rd


def primitive_scene_xml(per_type=4, seed=0):
  """MJCF of a table-top scene: floor, table, `per_type` free bodies of each primitive, a camera.

  With the default 4 per type it has 27 geoms (the size of the manipulation scenes);
  used by `benchmark_render` and the renderer tests.
  """
  rng = np.random.default_rng(seed)
  shapes = [("sphere", "0.03"), ("capsule", "0.02 0.04"), ("ellipsoid", "0.05 0.03 0.02"),
            ("cylinder", "0.03 0.03"), ("box", "0.03 0.02 0.025"), ("box", "0.05 0.015 0.01")]
  bodies = []
  for i, (kind, size) in enumerate(shapes * per_type):
    rgba = " ".join(f"{v:.2f}" for v in rng.uniform(0.15, 1.0, 3)) + " 1"
    bodies.append(f'<body name="obj{i}" pos="{0.1 * (i % 6) - 0.25:.2f} {0.1 * (i // 6) - 0.15:.2f} 0.5">'
                  f'<freejoint/><geom type="{kind}" size="{size}" rgba="{rgba}"/></body>')
  return f"""<mujoco>
  <visual><headlight ambient="0.3 0.3 0.3" diffuse="0.4 0.4 0.4"/></visual>
  <worldbody>
    <light pos="0.3 -0.3 2.0" dir="-0.15 0.15 -1" castshadow="true"/>
    <geom name="floor" type="plane" size="0 0 1" rgba="0.3 0.3 0.35 1"/>
    <geom name="table" type="box" pos="0 0 0.2" size="0.45 0.35 0.2" rgba="0.55 0.45 0.35 1"/>
    <camera name="front" pos="0 -0.95 1.15" xyaxes="1 0 0 0 0.72 0.69" fovy="45"/>
    {"".join(bodies)}
  </worldbody>
</mujoco>"""


def random_object_qpos(mj_model, rng, z=0.45):
  """float64[nq] with every free body at a random table-top pose (numpy rng)."""
  qpos = mj_model.qpos0.copy()
  for j in range(mj_model.njnt):
    if mj_model.jnt_type[j] != mujoco.mjtJoint.mjJNT_FREE:
      continue
    a = mj_model.jnt_qposadr[j]
    qpos[a:a + 3] = [rng.uniform(-0.35, 0.35), rng.uniform(-0.28, 0.28), z + rng.uniform(0.0, 0.08)]
    q = rng.normal(size=4)
    qpos[a + 3:a + 7] = q / np.linalg.norm(q)
  return qpos


def _states(mj_model, n, seed):
  """(geom_xpos [n,G,3], geom_xmat [n,G,9]) of n random object placements (MuJoCo C)."""
  rng = np.random.default_rng(seed)
  data = mujoco.MjData(mj_model)
  pos, mat = [], []
  for _ in range(n):
    data.qpos[:] = random_object_qpos(mj_model, rng)
    mujoco.mj_kinematics(mj_model, data)
    pos.append(data.geom_xpos.copy())
    mat.append(data.geom_xmat.copy())
  return np.asarray(pos, np.float32), np.asarray(mat, np.float32)


def benchmark_render(batch, height, width, *, mj_model=None, states=None, iters=10,
                     distinct=64, seed=0, **cfg_kwargs):
  """Frames/s of jit(vmap(render)) on `batch` scenes of `height` x `width`.

  Args:
    batch, height, width: batch size and image size.
    mj_model: scene to render (default `primitive_scene_xml(5)`, 32 geoms).
    states: optional (geom_xpos [N,G,3], geom_xmat [N,G,9 or 3,3], geom_rgba [N,G,4]) arrays,
      tiled to `batch`; default `distinct` random object placements.
    iters: timed calls after one warm-up call.
    **cfg_kwargs: RenderConfig fields (camera, shadows, method, static_geoms, supersample).

  Returns:
    dict with frames_per_s, ms_per_batch, compile_s and the settings.
  """
  if mj_model is None:
    mj_model = mujoco.MjModel.from_xml_string(primitive_scene_xml(5))
  cfg = rd.RenderConfig(height=height, width=width, **cfg_kwargs)
  renderer = rd.make_renderer(mj_model, cfg)
  if states is None:
    pos, mat = _states(mj_model, min(batch, distinct), seed)
    rgba = np.broadcast_to(mj_model.geom_rgba.astype(np.float32), pos.shape[:2] + (4,))
    states = (pos, mat, rgba)
  reps = -(-batch // len(states[0]))
  pos, mat, rgba = (jnp.asarray(np.concatenate([s] * reps)[:batch], jnp.float32) for s in states)
  fn = jax.jit(jax.vmap(lambda p, m, c: rd.render(renderer, p, m, c)))
  t0 = time.perf_counter()
  jax.block_until_ready(fn(pos, mat, rgba))
  compile_s = time.perf_counter() - t0
  t0 = time.perf_counter()
  for _ in range(iters):
    out = fn(pos, mat, rgba)
  jax.block_until_ready(out)
  dt = (time.perf_counter() - t0) / iters
  return {"batch": batch, "height": height, "width": width, "ngeom": int(mj_model.ngeom),
          "supersample": cfg.supersample,
          "method": cfg.method, "unroll": cfg.unroll, "shadows": cfg.shadows, "static_geoms": cfg.static_geoms,
          "frames_per_s": batch / dt, "ms_per_batch": 1e3 * dt, "compile_s": compile_s,
          "device": str(jax.devices()[0].device_kind)}


def env_states(env_name, n, seed=0):
  """(mj_model, (geom_xpos [n,G,3], geom_xmat [n,G,9], geom_rgba [n,G,4])) of n reset scenes of an env."""
  env = registry.make(env_name, min_block_px=0)  # the renderer's own size is set by the benchmark
  st = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(seed), n))
  d = st.data
  return env.mj_model, tuple(np.asarray(a, np.float32) for a in (
      d.geom_xpos, d.geom_xmat.reshape(n, -1, 9), st.geom_rgba))


def main(argv=None):
  p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  p.add_argument("--batch", type=int, nargs="+", default=[16384])
  p.add_argument("--height", type=int, default=48)
  p.add_argument("--width", type=int, default=64)
  p.add_argument("--method", nargs="+", default=["unrolled"], choices=rd.METHODS)
  p.add_argument("--shadows", type=int, nargs="+", default=[1, 0])
  p.add_argument("--static_geoms", type=int, nargs="+", default=[1])
  p.add_argument("--unroll", type=int, nargs="+", default=[1])
  p.add_argument("--supersample", type=int, nargs="+", default=[1])
  p.add_argument("--env", default=None, help="render reset scenes of this environment (camera 'front') "
                 "instead of the synthetic primitive scene")
  p.add_argument("--iters", type=int, default=10)
  args = p.parse_args(argv)
  extra = {}
  if args.env:
    mj_model, states = env_states(args.env, 64)
    extra = {"mj_model": mj_model, "states": states, "camera": "front"}
  for b in args.batch:
    for m in args.method:
      for s in args.shadows:
        for st in args.static_geoms:
          for u in args.unroll:
            for k in args.supersample:
              row = benchmark_render(b, args.height, args.width, iters=args.iters, method=m,
                                     shadows=bool(s), static_geoms=bool(st), unroll=u,
                                     supersample=k, **extra)
              if args.env:
                row["env"] = args.env
              print(json.dumps(row), flush=True)


if __name__ == "__main__":
  main()
