"""Environment throughput: MJX physics, JAX rendering, both, and CPU MuJoCo (C engine).

Counts control steps per second (one control step = `substeps` physics steps,
and with rendering one 48x64 frame). Actions are random joint targets around
the home pose with random suction, drawn on device.

  python -m experiments.benchmark envs --batches 1024 4096 16384
  python -m experiments.benchmark envs --tiny           # CPU smoke run
  python -m experiments.benchmark envs --set iterations=1 --set block_block_collision=False
"""
import json
import multiprocessing as mp
import time

import jax
import jax.numpy as jnp
import numpy as np

MODES = ("physics", "render", "physics+render", "mujoco_cpu")


def add_args(p):
  p.add_argument("--env", default="blocks")
  p.add_argument("--batches", type=int, nargs="+", default=[1024, 4096, 16384])
  p.add_argument("--steps", type=int, default=20, help="control steps per timed call")
  p.add_argument("--repeats", type=int, default=3, help="timed calls; the best is reported")
  p.add_argument("--substeps", type=int, default=None, help="override physics substeps per control step")
  p.add_argument("--modes", nargs="+", default=list(MODES), choices=MODES)
  p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                 help="extra env config override (python literal), repeatable")
  p.add_argument("--cpu-procs", type=int, default=None, help="processes for mujoco_cpu (default: cores)")
  p.add_argument("--cpu-steps", type=int, default=200, help="control steps per CPU process")
  p.add_argument("--tiny", action="store_true", help="batch 8, 3 steps, 1 repeat (CPU smoke run)")


def _overrides(args):
  import ast
  out = {}
  for item in args.set:
    key, _, value = item.partition("=")
    try:
      out[key] = ast.literal_eval(value)
    except (ValueError, SyntaxError):
      out[key] = value
  if args.substeps is not None:
    out["substeps"] = args.substeps
  return out


def _actions(env, rng, batch):
  from unipi_jax.envs import robot
  q = jnp.asarray(robot.HOME_Q) + 0.3 * jax.random.normal(rng, (batch, 6))
  suction = jax.random.bernoulli(jax.random.fold_in(rng, 1), 0.5, (batch, 1))
  return jnp.concatenate([q, suction.astype(jnp.float32)], axis=1)


def _rollout_fn(env, steps, render):
  """jit: `steps` control steps of a batch (optionally rendering each frame)."""
  step = jax.vmap(env.step)
  draw = jax.vmap(env.render)

  def body(carry, i):
    state, acc = carry
    action = _actions(env, jax.random.fold_in(jax.random.PRNGKey(7), i), state.step.shape[0])
    state = step(state, action)
    if render:
      acc = acc + jnp.sum(draw(state).astype(jnp.int32), axis=(1, 2, 3))
    return (state, acc), None

  def run(state):
    acc = jnp.zeros(state.step.shape[0], jnp.int32)
    (state, acc), _ = jax.lax.scan(body, (state, acc), jnp.arange(steps))
    return state, acc

  return jax.jit(run)


def _render_fn(env, steps):
  """jit: `steps` renders of a batch whose block poses change every frame."""
  draw = jax.vmap(env.render)

  def run(state):
    def body(acc, i):
      return acc + jnp.sum(draw(_shift(state, i)).astype(jnp.int32), axis=(1, 2, 3)), None

    acc, _ = jax.lax.scan(body, jnp.zeros(state.step.shape[0], jnp.int32), jnp.arange(steps))
    return acc

  return jax.jit(run)


def _shift(state, i):
  """Moves every geom a little (so frames differ and nothing is loop-invariant)."""
  d = state.data
  return state.replace(data=d.replace(geom_xpos=d.geom_xpos + 1e-4 * i.astype(jnp.float32)))


def _time(fn, arg, repeats):
  out = fn(arg)
  jax.block_until_ready(out)
  best = np.inf
  for _ in range(repeats):
    t = time.perf_counter()
    jax.block_until_ready(fn(arg))
    best = min(best, time.perf_counter() - t)
  return best


def _jax_rows(env, args, batches, steps, repeats):
  rows = []
  reset = jax.jit(jax.vmap(env.reset))
  for b in batches:
    state = reset(jax.random.split(jax.random.PRNGKey(0), b))
    jax.block_until_ready(state)
    for mode in args.modes:
      if mode == "mujoco_cpu":
        continue
      t0 = time.perf_counter()
      fn = _render_fn(env, steps) if mode == "render" else _rollout_fn(env, steps, mode != "physics")
      jax.block_until_ready(fn(state))
      compile_s = time.perf_counter() - t0
      dt = _time(fn, state, repeats)
      rows.append({"mode": mode, "batch": b, "substeps": env.config.substeps,
                   "control_steps_per_s": b * steps / dt,
                   "substeps_per_s": b * steps * env.config.substeps / dt if mode != "render" else 0.0,
                   "compile_s": compile_s, "device": jax.devices()[0].device_kind})
      print(json.dumps(rows[-1]), flush=True)  # progress, in case a later row times out
  return rows


def _cpu_worker(job):
  """One process: C-engine control steps of the same scene (no rendering)."""
  import mujoco
  from unipi_jax.envs import core, mujoco_reference, registry, robot
  name, overrides, steps, seed = job
  cfg = registry.make_config(name, **overrides)
  env = core.Env.__new__(core.Env)
  env.config = cfg
  m, env.scene = _build(cfg)
  d = mujoco.MjData(m)
  rng = np.random.default_rng(seed)
  _cpu_layout(env, m, d, rng)
  t = time.perf_counter()
  for _ in range(steps):
    a = np.concatenate([np.asarray(robot.HOME_Q) + 0.3 * rng.standard_normal(6), [0.0]])
    mujoco_reference.mujoco_step(env, m, d, a)
  return steps / (time.perf_counter() - t)


def _build(cfg):
  from unipi_jax.envs import scene
  return scene.build_scene(cfg)


def _cpu_layout(env, m, d, rng):
  import mujoco
  from unipi_jax.envs import robot
  s = env.scene
  for i, adr in enumerate(s.block_qpos_adr):
    d.qpos[adr:adr + 3] = [0.32 + 0.09 * (i % 5), -0.25 + 0.1 * (i // 5), env.config.block_half]
  for j, k in enumerate(s.bowl_mocap):
    d.mocap_pos[k] = [0.35 + 0.12 * j, 0.2, env.config.bowl_half_height]
  d.qpos[list(s.arm_qpos_adr)] = robot.HOME_Q
  mujoco.mj_forward(m, d)
  del rng


def _cpu_rows(args, steps):
  procs = args.cpu_procs or mp.cpu_count()
  jobs = [(args.env, _overrides(args), steps, k) for k in range(procs)]
  t = time.perf_counter()
  with mp.get_context("spawn").Pool(procs) as pool:
    rates = pool.map(_cpu_worker, jobs)
  wall = time.perf_counter() - t
  from unipi_jax.envs import registry
  sub = registry.make_config(args.env, **_overrides(args)).substeps
  total = float(np.sum(rates))
  return [{"mode": "mujoco_cpu", "batch": procs, "substeps": sub, "control_steps_per_s": total,
           "substeps_per_s": total * sub, "compile_s": 0.0, "device": f"{procs} CPU processes",
           "wall_s": wall}]


def main(args):
  from unipi_jax.envs import registry
  batches, steps, repeats, cpu_steps = args.batches, args.steps, args.repeats, args.cpu_steps
  if args.tiny:
    batches, steps, repeats, cpu_steps = [8], 3, 1, 20
  env = registry.make(args.env, **_overrides(args))
  rows = _jax_rows(env, args, batches, steps, repeats)
  if "mujoco_cpu" in args.modes:
    rows += _cpu_rows(args, cpu_steps)
  return rows
