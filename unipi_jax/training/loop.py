"""`train_and_evaluate(config, workdir)`: the whole training run of one model.

Set-up: the workdir's lock, size checks, workdir check (resume / --overwrite),
inputs, mesh, model (into a staging directory unless resuming; the old run is
replaced only once these succeeded); the state is created directly in its
shardings (`eval_shape` -> shardings -> `jit(init, out_shardings=...)`) or
restored from the newest checkpoint that restores. Each
step is one jitted call with the state donated. Metrics stay on device and are
fetched every `train.log_every` steps, which is also when the NaN/Inf guard
looks at them; a checkpoint is written only after its window passed the guard,
so the last checkpoint on disk is always a good one.
"""
import dataclasses
import hashlib
import json
import os
import shutil
import sys
import tempfile
import time

import jax
import numpy as np
from tqdm.auto import tqdm

from unipi_jax import locks
from unipi_jax.data import store
from unipi_jax.eval import pretrained
from unipi_jax.training import batches, checkpoint, inputs as inputs_lib, networks, sharding
from unipi_jax.training import steps as steps_lib, videos
from unipi_jax.training.metrics import MetricBuffer, MetricWriter, NonFiniteError
from unipi_jax.training.optim import lr_schedule, make_optimizer


@dataclasses.dataclass
class Run:
  """The static pieces of one run (what `setup` builds).

  Attributes:
    config: the run's config.
    workdir: its directory.
    inputs: host episodes, tokenizer, shapes (inputs.Inputs).
    mesh: the device mesh.
    model: the flax module.
    abstract_state: TrainState of ShapeDtypeStructs.
    state_shardings: TrainState of NamedShardings.
    init_fn: rng -> TrainState.
    train_step: (state, batch) -> (state, metrics), not jitted.
  """
  config: object
  workdir: str
  inputs: object
  mesh: object
  model: object
  abstract_state: object
  state_shardings: object
  init_fn: object
  train_step: object


def setup(config, workdir, *, model=None, episodes=None):
  """Builds a Run (no training, no workdir checks); `model`/`episodes` replace the config's."""
  inputs = inputs_lib.load_inputs(config, workdir, episodes)
  batches.check_config(config, inputs.episode_len)
  mesh = sharding.make_mesh(config)
  vocab = inputs.tokenizer.vocab_size if inputs.tokenizer is not None else 0
  model = networks.build_model(config, vocab) if model is None else model
  tx = make_optimizer(config)
  init_fn = networks.make_init_fn(
      model, tx, networks.model_inputs(config, networks.example_batch(config, inputs)))
  abstract = jax.eval_shape(init_fn, jax.random.PRNGKey(config.seed))
  shardings = sharding.state_shardings(abstract, mesh, config)
  train_step = steps_lib.make_train_step(config, model, lr_schedule(config))
  return Run(config, workdir, inputs, mesh, model, abstract, shardings, init_fn, train_step)


def initial_state(run, manager, dataset_sha256=None):
  """(state, data position, manager): the newest checkpoint that restores, or a fresh state.

  A newer checkpoint that does not restore is named on stderr and moved to
  `damaged_checkpoints/` (kept); the manager is then rebuilt without it. A
  checkpoint of another dataset (its `dataset_sha256` differs) is refused.
  """
  if manager.latest_step() is not None:
    state, position, _, step, skipped = checkpoint.restore_newest_good(
        manager, run.abstract_state, run.state_shardings)
    if skipped:
      manager.close()
      for bad, _ in skipped:
        print(f"[checkpoint] step {bad} moved to {checkpoint.set_aside(run.workdir, bad)}",
              file=sys.stderr, flush=True)
      manager = checkpoint.make_manager(run.workdir, run.config)
    if position.get("seed") != run.config.seed:
      raise ValueError(f"checkpoint data position {position} does not match seed {run.config.seed}")
    old = position.get("dataset_sha256")
    if old and dataset_sha256 and old != dataset_sha256:
      raise ValueError(
          f"data.dir={run.config.data.dir!r} holds a different dataset (manifest fingerprint "
          f"{dataset_sha256[:12]}) than the one checkpoint step {step} of {run.workdir} was "
          f"trained on ({old[:12]}); point data.dir at that dataset, or use another workdir")
    return state, position, manager
  init = jax.jit(run.init_fn, out_shardings=run.state_shardings)
  state = init(jax.random.PRNGKey(run.config.seed))
  folder = run.config.train.get("init_from", "")
  if not folder:
    return state, data_position(run.config, 0, run.inputs), manager
  state, step = warm_start(state, folder, run.abstract_state.params, run.state_shardings)
  print(f"[train] parameters from {folder} (step {step}); fresh optimizer state", file=sys.stderr,
        flush=True)
  return state, data_position(run.config, step, run.inputs, dataset_sha256), manager


def warm_start(state, folder, abstract_params, shardings):
  """`state` with params and EMA params read from an exported folder, at its step.

  The optimizer state stays fresh (an export holds no moments). Raises
  ValueError naming the file when the folder is not an export of this network.
  """
  flat, step = pretrained.read_params(folder, expected=abstract_params)
  host = pretrained.like(flat, abstract_params, put=lambda a, s: np.asarray(a, s.dtype))
  params = jax.device_put(host, shardings.params)
  ema = jax.device_put(host, shardings.ema_params)
  opt_state = jax.jit(state.tx.init, out_shardings=shardings.opt_state)(params)
  return state.replace(step=jax.device_put(np.asarray(step, state.step.dtype), shardings.step),
                       params=params, ema_params=ema, opt_state=opt_state), step


POSITIVE_KEYS = ("train.batch_size", "train.max_to_keep", "video.num_frames", "video.stride",
                 "video.lowres_stride", "text.max_len", "text.vocab_size", "sample.num_videos")
NON_NEGATIVE_KEYS = ("train.num_steps", "train.log_every", "train.checkpoint_every",
                     "train.sample_every", "sample.num_steps", "data.holdout",
                     "optim.warmup_steps")


def check_sizes(config):
  """ValueError naming the first size key that is not a positive (or non-negative) int, or a
  `train.init_from` that is not a folder of exported parameters."""
  for keys, low in ((POSITIVE_KEYS, 1), (NON_NEGATIVE_KEYS, 0)):
    for key in keys:
      node = config
      for part in key.split("."):
        node = node.get(part) if hasattr(node, "get") else None
      if node is None:
        continue
      if isinstance(node, bool) or not isinstance(node, (int, np.integer)) or node < low:
        raise ValueError(f"{key}={node!r}; expected an int >= {low}")
  folder = config.get("train", {}).get("init_from", "")
  if folder and not pretrained.is_exported(folder):
    raise ValueError(f"train.init_from={folder!r} holds no exported parameters (expected a folder "
                     f"with {pretrained.INDEX_FILE}, written by experiments.export_pretrained)")


def dataset_fingerprint(data_dir):
  """sha256 of a dataset's identity: its shards' checksums, array specs and generation config."""
  m = store.load_manifest(data_dir)
  ident = {"shards": [e and e["sha256"] for e in m["shards"]], "arrays": m["arrays"],
           "config": m.get("config"), "episodes": m["episodes"]}
  return hashlib.sha256(json.dumps(ident, sort_keys=True).encode()).hexdigest()


def data_position(config, step, inputs, dataset_sha256=None):
  """Where the data order stands after `step` updates (order is a function of seed, step)."""
  seen = step * config.train.batch_size
  out = {"seed": config.seed, "step": step, "examples_seen": seen,
         "epoch": seen // inputs.num_episodes, "num_episodes": inputs.num_episodes}
  if dataset_sha256:
    out["dataset_sha256"] = dataset_sha256
  return out


def _jitted_step(run):
  """The jitted train step: (state, batch) or, with device-resident data, (state, data, indices)."""
  cfg, mesh = run.config, run.mesh
  repl, bsh = sharding.replicated(mesh), sharding.batch_sharding(mesh)
  out = (run.state_shardings, repl)
  if cfg.data.device_resident:
    fn = steps_lib.make_resident_step(cfg, run.train_step, bsh, run.inputs.frame_step)
    return jax.jit(fn, in_shardings=(run.state_shardings, repl, bsh), out_shardings=out,
                   donate_argnums=(0,))
  return jax.jit(run.train_step, in_shardings=(run.state_shardings, bsh), out_shardings=out,
                 donate_argnums=(0,))


def compiled_step(run, data=None):
  """(jitted step, args_fn(step) -> the step's data arguments); `data` replaces the
  device-resident copy of the episodes (e.g. ShapeDtypeStructs, to lower the step only)."""
  cfg, mesh = run.config, run.mesh
  e, t, g = run.inputs.num_episodes, run.inputs.episode_len, run.inputs.frame_step
  step = _jitted_step(run)
  if cfg.data.device_resident:
    if data is None:
      data = jax.device_put(run.inputs.train, sharding.replicated(mesh))
    return step, lambda s: (data, sharding.shard_batch(batches.step_indices(cfg, s, e, t, g), mesh))
  return step, lambda s: (sharding.shard_batch(
      batches.select(cfg, run.inputs.train, batches.step_indices(cfg, s, e, t, g), g), mesh),)


def lower_programs(config, episodes=None):
  """The training programs of `config`, lowered (not compiled): {"init": ..., "step": ...}.

  On `episodes` (the keys of `inputs.read_episodes`; default: the dataset of
  `config.data.dir`). Only the episodes' shapes, dtypes and instructions enter the
  programs (the tokenizer is trained on the instructions, as `setup` does), so on
  `generate.predicted_episodes` they are those of the run on the real demos.
  """
  with tempfile.TemporaryDirectory() as tmp:
    run = setup(config, tmp, episodes=episodes)
  init = jax.jit(run.init_fn, out_shardings=run.state_shardings).lower(
      jax.random.PRNGKey(config.seed))
  state = jax.tree.map(lambda a, s: jax.ShapeDtypeStruct(a.shape, a.dtype, sharding=s),
                       run.abstract_state, run.state_shardings)
  data = None
  if config.data.device_resident:
    repl = sharding.replicated(run.mesh)
    data = jax.tree.map(lambda v: jax.ShapeDtypeStruct(np.shape(v), np.asarray(v[:0]).dtype,
                                                       sharding=repl), run.inputs.train)
  step, args_fn = compiled_step(run, data)
  return {"init": init, "step": step.lower(state, *args_fn(0))}


def precompile(config, episodes=None):
  """Compiles `lower_programs(config, episodes)` into JAX's persistent compilation cache
  (`jax_compilation_cache_dir`), from which a training run of `config` then loads them;
  returns the seconds it took. Nothing is written but the cache."""
  t0 = time.perf_counter()
  for lowered in lower_programs(config, episodes).values():
    lowered.compile()
  return time.perf_counter() - t0


class Evaluator:
  """Held-out loss with the EMA parameters and (planner / tsr) sample GIFs."""

  def __init__(self, run):
    self.run, cfg = run, run.config
    n = len(run.inputs.holdout["frames"])
    self.batch = None
    if n:
      k = min(n, cfg.sample.num_videos)
      idx = {"episode": np.arange(k, dtype=np.int32), "start": np.zeros(k, np.int32)}
      self.batch = batches.select(cfg, run.inputs.holdout, idx, run.inputs.frame_step)
    self.eval_loss = jax.jit(steps_lib.make_eval_step(cfg, run.model))
    self.sample = (jax.jit(videos.make_sample_fn(cfg, run.model))
                   if cfg.kind in ("planner", "tsr") else None)

  def __call__(self, state, step, writer):
    if self.batch is None:
      return {}
    cfg = self.run.config
    rng = jax.random.fold_in(jax.random.PRNGKey(cfg.seed + 1), step)
    out = {"eval_loss": float(self.eval_loss(state.ema_params, self.batch, rng))}
    if self.sample is not None and cfg.sample.num_steps > 0:
      video = np.asarray(jax.device_get(self.sample(state.ema_params, self.batch, rng)))
      if jax.process_index() == 0:
        grid = videos.video_grid(video, self.batch["video"], self.batch["first_frame"])
        videos.write_gif(os.path.join(self.run.workdir, "samples", f"step_{step:08d}.gif"),
                         grid)
    writer.write(step, out)
    return out


def _every(n, done, last):
  return (n > 0 and done % n == 0) or done == last


def _start(config, workdir, overwrite, model, episodes):
  """Checks everything, then (unless resuming) replaces the old run; returns (Run, dataset id).

  The inputs are loaded and the model built into `workdir`/.staging-<pid>
  first; only when that succeeded is the old run deleted and the new run's
  config.json, meta.json and tokenizer moved in. A failure before leaves the
  workdir as it was.
  """
  check_sizes(config)
  mode = checkpoint.check_workdir(workdir, config, overwrite)
  data_id = None if episodes is not None or not config.data.dir else \
      dataset_fingerprint(config.data.dir)
  if mode == "resume":
    run = setup(config, workdir, model=model, episodes=episodes)
    checkpoint.write_meta(workdir, run.inputs)
    return run, data_id
  if jax.process_index() == 0:
    staging = os.path.join(workdir, f".staging-{os.getpid()}")
    if os.path.exists(staging):
      shutil.rmtree(staging)
    os.makedirs(staging)
  else:                      # other hosts write nothing into the workdir
    staging = tempfile.mkdtemp(prefix="unipi_staging_")
  try:
    run = setup(config, staging, model=model, episodes=episodes)
    checkpoint.write_meta(staging, run.inputs)
    checkpoint.write_config(staging, config)
  except BaseException:
    shutil.rmtree(staging, ignore_errors=True)
    raise
  if mode == "replace":
    print(f"[train] replacing the run in {workdir}", file=sys.stderr, flush=True)
  checkpoint.replace_workdir(workdir, staging)   # process 0 only
  if jax.process_index() != 0:
    shutil.rmtree(staging, ignore_errors=True)
  run.workdir = workdir
  return run, data_id


def train_and_evaluate(config, workdir, *, overwrite=False, model=None, episodes=None,
                       deadline=None, train_until=None):
  """Trains `config.kind` in `workdir` up to `config.train.num_steps`; returns the final state.

  Resumes from the newest checkpoint that restores when the workdir holds the
  same run (and its dataset); raises ValueError for a different run unless
  `overwrite` (the old run is deleted only after the new one's inputs
  loaded). Holds `workdir`/.lock while it runs (locks.LockHeldError for a
  second writer). Raises NonFiniteError (naming the step) if the loss or
  gradient norm becomes NaN/Inf. With `deadline` (a `time.time()` value), stops
  at the first step past it, after saving a checkpoint there (the returned
  state's step is then below `train.num_steps`; rerunning continues). With
  `train_until` too (a later time), a run past `deadline` trains on until then, but
  does not finish: it stops at `num_steps - 1` at the latest. A command that evaluates
  only finished runs then uses its whole budget: it has no time to evaluate after the
  deadline, and the next command makes the last update and evaluates.
  """
  if train_until is not None and (deadline is None or train_until < deadline):
    raise ValueError(f"train_until={train_until!r} with deadline={deadline!r}; expected a "
                     "deadline no later than train_until")
  with locks.DirLock(workdir, "training workdir"):
    return _train(config, workdir, overwrite, model, episodes, deadline, train_until)


def _train(config, workdir, overwrite, model, episodes, deadline=None, train_until=None):
  run, data_id = _start(config, workdir, overwrite, model, episodes)
  manager = checkpoint.make_manager(workdir, config)
  state, _, manager = initial_state(run, manager, data_id)
  step_fn, args_fn = compiled_step(run)
  tc, start = config.train, int(jax.device_get(state.step))
  evaluator, buffer = Evaluator(run), MetricBuffer()
  writer = MetricWriter(workdir, tensorboard=tc.tensorboard, resume_step=start)
  bar = tqdm(total=tc.num_steps, initial=start, disable=not tc.progress_bar, desc=config.kind)
  t0, n0 = time.perf_counter(), start
  try:
    for step in range(start, tc.num_steps):
      if train_until is not None and step == start == tc.num_steps - 1 and time.time() >= deadline:
        print(f"[train] {config.kind}: left at step {start} of {tc.num_steps} (time budget: "
              "the last update and the evaluation are the next command's)", flush=True)
        break
      state, metrics = step_fn(state, *args_fn(step))
      buffer.add(step, metrics)
      bar.update(1)
      done = step + 1
      save = _every(tc.checkpoint_every, done, tc.num_steps)
      if save or _every(tc.log_every, done, tc.num_steps):
        bad, means = buffer.fetch()
        if bad is not None:
          manager.wait_until_finished()
          raise NonFiniteError(bad[0], bad[1], manager.latest_step(), workdir)
        dt, t0, n0, n = time.perf_counter() - t0, time.perf_counter(), done, done - n0
        means.update(steps_per_s=n / dt, examples_per_s=n * tc.batch_size / dt)
        writer.write(done, means)
        bar.set_postfix(loss=f"{means['loss']:.4g}")
      late = deadline is not None and time.time() >= deadline and done < tc.num_steps
      if late and train_until is not None:   # on to train_until, short of the last update
        late = time.time() >= train_until or done >= tc.num_steps - 1
      if save or late:
        checkpoint.save(manager, state, config, data_position(config, done, run.inputs, data_id))
      if late:  # a time budget ran out: stop at a checkpoint; rerunning resumes from it
        print(f"[train] {config.kind}: stopped at step {done} of {tc.num_steps} (time budget)",
              flush=True)
        break
      if tc.sample_every > 0 and done % tc.sample_every == 0:
        t_eval = time.perf_counter()
        evaluator(state, done, writer)
        t0 += time.perf_counter() - t_eval      # keep evaluation out of steps_per_s
    if manager.latest_step() is None:   # warm-started at num_steps: saved as it is, loadable
      checkpoint.save(manager, state, config, data_position(config, start, run.inputs, data_id))
  finally:
    bar.close()
    manager.wait_until_finished()
    writer.close()
  return state
