"""Planner train-step throughput on 1 and N devices, scaling efficiency, loss parity.

  python -m experiments.benchmark train [--per_device_batch 8] [--steps 20] [--parity_steps 50]
  python -m experiments.benchmark train --tiny        # CPU smoke (uses XLA_FLAGS fake devices)

Throughput: videos/s of the jitted planner step (planner.py:gpu, or :tiny) on 1
device at `per_device_batch` and on all N devices at N * per_device_batch, on
synthetic 48x64 episodes held on device; efficiency = thr_N / (N * thr_1).
Parity: the first `parity_steps` losses at the same global batch on 1 device
and on N devices; "agree" when within `parity_rtol` (bf16 tolerance, 1e-2).
The gpu model computes in bfloat16, so exact equality is not expected.
"""
import tempfile
import time

import jax
import numpy as np

from experiments.configs import planner
from unipi_jax.training import loop


def add_args(parser):
  parser.add_argument("--tiny", action="store_true", help="tiny model, 8x8 frames (CPU smoke)")
  parser.add_argument("--per_device_batch", type=int, default=8)
  parser.add_argument("--steps", type=int, default=20, help="timed steps per setting")
  parser.add_argument("--warmup", type=int, default=3, help="untimed steps after compile")
  parser.add_argument("--parity_steps", type=int, default=50,
                      help="losses compared, 1 device vs all, at the same global batch")
  parser.add_argument("--parity_batch", type=int, default=0,
                      help="global batch of the parity runs (default N * per_device_batch)")
  parser.add_argument("--parity_rtol", type=float, default=1e-2, help="bf16-level tolerance")
  parser.add_argument("--param_sharding", default="replicated", choices=("replicated", "fsdp"))


def synthetic_episodes(num, length, height, width, seed=0):
  r = np.random.default_rng(seed)
  words = ["put a red block in the box", "put a blue block left of a red block"]
  return {"frames": r.integers(0, 256, (num, length + 1, height, width, 3), dtype=np.uint8),
          "actions": r.normal(size=(num, length, 7)).astype(np.float32),
          "instruction": np.array([words[i % 2] for i in range(num)])}


def _config(args, devices, batch):
  c = planner.get_config("tiny" if args.tiny else "gpu")
  c.mesh.num_devices, c.train.batch_size = devices, batch
  c.mesh.param_sharding = args.param_sharding
  c.data.holdout = 0
  return c


def _run(args, episodes, devices, batch, steps):
  """(seconds per step over `steps` timed steps, losses of the first steps)."""
  with tempfile.TemporaryDirectory() as work:
    run = loop.setup(_config(args, devices, batch), work, episodes=episodes)
    state = jax.jit(run.init_fn, out_shardings=run.state_shardings)(jax.random.PRNGKey(0))
    step, data_args = loop.compiled_step(run)
    losses = []
    for s in range(args.warmup):
      state, m = step(state, *data_args(s))
      losses.append(m["loss"])
    jax.block_until_ready(state)
    t0 = time.perf_counter()
    for s in range(args.warmup, args.warmup + steps):
      state, m = step(state, *data_args(s))
      losses.append(m["loss"])
    jax.block_until_ready(state)
    return (time.perf_counter() - t0) / max(steps, 1), [float(x) for x in jax.device_get(losses)]


def main(args):
  n = len(jax.devices())
  h, w = (8, 8) if args.tiny else (48, 64)
  episodes = synthetic_episodes(max(16, 2 * n * args.per_device_batch), 80, h, w)
  rows, thr = [], {}
  for d in sorted({1, n}):
    batch = d * args.per_device_batch
    dt, _ = _run(args, episodes, d, batch, args.steps)
    thr[d] = batch / dt
    rows.append({"mode": "throughput", "devices": d, "global_batch": batch,
                 "step_ms": 1e3 * dt, "videos_per_s": thr[d],
                 "efficiency": thr[d] / (d * thr[1]), "device": jax.devices()[0].device_kind})
  if n > 1 and args.parity_steps > 0:
    batch = args.parity_batch or n * args.per_device_batch
    extra = max(args.parity_steps - args.warmup, 0)
    _, one = _run(args, episodes, 1, batch, extra)
    _, many = _run(args, episodes, n, batch, extra)
    for k, (a, b) in enumerate(zip(one[:args.parity_steps], many[:args.parity_steps])):
      rows.append({"mode": "loss_parity", "step": k, "global_batch": batch, "loss_1dev": a,
                   f"loss_{n}dev": b, "rel_diff": abs(a - b) / max(abs(a), 1e-12),
                   "agree": abs(a - b) <= args.parity_rtol * max(abs(a), 1e-12)})
  return rows
