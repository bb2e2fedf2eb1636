"""The main job: a small end-to-end UniPi run, from demonstrations to the results table.

  python -m experiments.reproduce --workdir runs/quickstart            # CPU, "quick"
  python -m experiments.reproduce --workdir runs/gpu --config gpu      # one GPU
  python -m experiments.reproduce --workdir DIR --config.planner.train.num_steps=500
  python -m experiments.reproduce --workdir runs/cliport --config cliport_gpu   # Table 2's UniPi

The config is experiments/configs/main_job.py (`--config NAME` names one of its
configs, or `--config=path.py[:arg]` another file); `--config.KEY=VALUE`
overrides any of its keys, parsed by ml_collections as experiments.train does.

Stages (each resumable; rerunning the command continues where it stopped):
  1. data      oracle demonstrations of the seen instructions   -> DIR/data
               (`env` a suite or "a,b": one mixed-task dataset, unipi_jax.data.mixed)
     (train_compile, with parallel_train and train_precompile: from the data stage on, the
      planner's, IDM's and TSR's training programs compiled one at a time into the
      persistent cache on the demos' predicted shapes and instructions, then the
      evaluation's; each training process waits for its own and loads them)
  2. planner   coarse first-frame + text video diffusion         -> DIR/planner
     tsr       temporal super-resolution                         -> DIR/tsr
     idm       inverse dynamics on frame pairs 4 steps apart     -> DIR/idm
     (eval_compile, with parallel_train: the evaluation program compiled from
      parameter shapes into the persistent cache while the models train)
     redraw    (redraw.episodes > 0) fresh demos redrawn by the     -> DIR/redraw, DIR/idm_redrawn
               trained planner, the IDM fine-tuned on them (the evaluation then reads it)
  3. eval      open-loop UniPi on fresh scenes, seen and novel   -> DIR/eval_unipi
               (multi-task configs, `eval.tasks`: one cell per test task, DIR/eval_unipi/<task>)
  4. report    DIR/report.md (+ report.json), plan/rollout GIFs
"""
import argparse
import copy
import ctypes
import dataclasses
import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time

# This process only orchestrates until the evaluation: it must not take the
# accelerator's memory from the stage processes it starts (JAX preallocates 75%
# on its first device use by default).
os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")

import jax  # noqa: E402
import numpy as np  # noqa: E402
from jax import monitoring  # noqa: E402

from experiments import cli
from experiments.configs import main_job
from unipi_jax import atomic
from unipi_jax.data import denoised, generate, mixed
from unipi_jax.envs import registry, suites
from unipi_jax.eval import export, ladder, policies
from unipi_jax.eval import report as report_lib
from unipi_jax.eval import pretrained, workdir as workdir_lib
from unipi_jax.training import checkpoint, inputs as inputs_lib
from unipi_jax.training.loop import check_sizes, precompile, train_and_evaluate

REPORT_MD, REPORT_JSON = "report.md", "report.json"


# Paper Table 1, UniPi row (mean +- s.e., %): seen / novel x place / relation.
PAPER_UNIPI = {"seen": {"place": (59.1, 2.5), "relation": (53.2, 2.0)},
               "novel": {"place": (60.1, 3.9), "relation": (46.1, 3.0)}}


def comparison_markdown(tables):
  """Markdown: the paper's UniPi row beside each of our tables ({label: results["table"]})."""
  cols = [(s, k) for s in ("seen", "novel") for k in ("place", "relation")]
  head = "| | " + " | ".join(f"{k.capitalize()} {s}" for s, k in cols) + " |"
  lines = [head, "|---" * (len(cols) + 1) + "|",
           "| paper (UniPi, Table 1) | " + " | ".join(
               f"{PAPER_UNIPI[s][k][0]:.1f} +- {PAPER_UNIPI[s][k][1]:.1f}" for s, k in cols) + " |"]
  for label, table in tables.items():
    cells = []
    for s, k in cols:
      cell = table.get(s, {}).get(k) or {}
      cells.append(f"{cell['mean']:.1f} +- {cell['stderr']:.1f} (n={cell['episodes']})"
                   if cell.get("mean") is not None else "-")
    lines.append(f"| {label} | " + " | ".join(cells) + " |")
  return "\n".join(lines)


MAIN_JOB = os.path.join(os.path.dirname(os.path.abspath(__file__)), "configs", "main_job.py")


def config_spec(name):
  """"quick" -> "<repo>/experiments/configs/main_job.py:quick"; a "path.py[:arg]" stays."""
  if ".py" in name:
    return name
  if name not in main_job.CONFIGS:
    raise ValueError(f"--config {name!r}; expected one of {sorted(main_job.CONFIGS)} "
                     "or path/to/config.py[:arg]")
  return f"{MAIN_JOB}:{name}"


def load_config(name="quick", overrides=()):
  """The main-job config `name` with `--config.KEY=VALUE` overrides (ml_collections flags)."""
  return cli.parse_config([f"--config={config_spec(name)}", *overrides])


def training_config(c, kind, data_dir):
  """The training config of `kind` (a whole section of `c`) reading the dataset `data_dir`."""
  config = copy.deepcopy(c[kind])
  config.data.dir = data_dir
  return config


def _record(workdir, kind, result):
  os.makedirs(os.path.join(workdir, workdir_lib.STAGES), exist_ok=True)
  atomic.write_json(workdir_lib.stage_record(workdir, kind), result, allow_nan=False)
  return result


def env_config(c):
  """The environment fields of `c.env_config` as keyword arguments (tuples kept)."""
  return {k: tuple(v) if isinstance(v, list) else v for k, v in c.env_config.items()}


def multitask(c):
  """True for a multi-task main job: `env` names several tasks or a suite (a mixed dataset),
  or the evaluation runs on a task list (`eval.tasks`, e.g. the cliport configs)."""
  return "," in c.env or c.env in suites.SUITES or bool(eval_tasks(c))


def eval_tasks(c):
  """The evaluation's task list (`eval.tasks`: a suite or comma-separated names; "" for the
  single-task evaluation on seen and novel instructions)."""
  return c.eval.get("tasks", "") or ""


def stage_data(c, workdir, overwrite=False):
  out = os.path.join(workdir, workdir_lib.DATA)
  if multitask(c):
    manifest = mixed.generate_mixed(
        c.env, c.data.episodes, out, c.resolution, c.data.seed, split=c.data.split or None,
        vocab_tasks=eval_tasks(c), batch_size=c.data.batch, progress=False,
        compress=c.data.compress, overwrite=overwrite,
        compile_processes=int(c.data.get("compile_processes", 0)))
    tasks = {t: {"episodes": m["episodes"], "oracle_success_rate": m["success_rate"]}
             for t, m in manifest["tasks"].items()}
    return _record(workdir, "data", {"dir": out, "episodes": manifest["episodes"],
                                     "oracle_success_rate": manifest.get("success_rate"),
                                     "tasks": tasks})
  env = generate.make_env(c.env, c.data.split, c.resolution, **env_config(c))
  manifest = generate.write_episodes(env, c.env, c.data.split, c.data.episodes, out, c.data.seed,
                                     batch_size=c.data.batch, progress=False,
                                     compress=c.data.compress, overwrite=overwrite)
  return _record(workdir, "data", {"dir": out, "episodes": manifest["episodes"],
                                   "oracle_success_rate": manifest.get("success_rate")})


TRAIN_STAGES = ("planner", "tsr", "idm")


def train_stages(c):
  """The models the main job trains: no TSR when the evaluation plans without the temporal
  hierarchy (`eval.use_tsr` off, the Table 3 ablation: the planner makes the dense plan)."""
  return tuple(k for k in TRAIN_STAGES if k != "tsr" or c.eval.use_tsr)


class _CacheSavings:
  """Seconds of compilation the persistent cache saved while the `with` block ran."""

  def __enter__(self):
    self.seconds = 0.0
    monitoring.register_event_duration_secs_listener(self._listen)
    return self

  def _listen(self, event, seconds, **kwargs):
    if event == "/jax/compilation_cache/compile_time_saved_sec":
      self.seconds += seconds

  def __exit__(self, *exc):
    monitoring.unregister_event_duration_listener(self._listen)


def stage_train(c, workdir, kind, deadline=None, overwrite=False, train_until=None):
  """Trains `kind`; with `deadline` (time.time()) it may stop early at a checkpoint (with
  `train_until`, later, short of its last update: `train_and_evaluate`)."""
  config = training_config(c, kind, os.path.join(workdir, workdir_lib.DATA))
  waited = time.perf_counter()
  if kind in compile_order(c) and wait_for_compiled(workdir, kind):
    print(f"[reproduce] {kind}: its training programs were compiled beside the data stage "
          f"(waited {time.perf_counter() - waited:.0f} s for them)", flush=True)
  with _CacheSavings() as saved:
    state = train_and_evaluate(config, os.path.join(workdir, kind), overwrite=overwrite,
                               deadline=deadline, train_until=train_until)
  steps = int(state.step)
  return _record(workdir, kind, {"dir": os.path.join(workdir, kind), "steps": steps,
                                 "num_steps": int(config.train.num_steps),
                                 "complete": steps >= int(config.train.num_steps),
                                 "compile_s_saved_by_cache": round(saved.seconds, 1)})


TRAIN_COMPILE, COMPILE_SUFFIX = "train_compile", "_compile"
# the order in which the compile process compiles: the planner, the weakest link, first
COMPILE_ORDER = ("planner", "idm", "tsr")
# the compile process's share of the accelerator's memory (the autotuner's scratch; the
# evaluation program's autotuner ran out of memory at 0.106 of an H100, not at 0.225)
COMPILE_MEMORY_FRACTION = 0.25
# how long the evaluation waits for the train_compile process to finish its programs
COMPILE_WAIT_S = 600.0
# what a command whose models train on past the deadline (`run`) leaves at the end of its
# budget: the checkpoint saves, the processes' exit
TRAIN_ON_MARGIN_S = 30.0


def persistent_cache():
  """Whether compilations persist (JAX's `jax_compilation_cache_dir`): without a cache, a
  program compiled ahead in another process is compiled again where it runs."""
  return bool(jax.config.jax_compilation_cache_dir)


def compile_order(c):
  """The models whose training programs the `train_compile` process compiles, in order (none
  unless `parallel_train` and `train_precompile`, and a persistent cache to hand them over
  in)."""
  if not (c.parallel_train and c.train_precompile) or not persistent_cache():
    return []
  return [k for k in COMPILE_ORDER if k in train_stages(c)]


def predicted_data(c):
  """The main job's demos as `generate.predicted_episodes` predicts them (a multi-task job's
  mixed dataset: `mixed.predicted_episodes`)."""
  if multitask(c):
    split = c.data.split or None
    envs = mixed.make_envs(c.env, c.resolution, split)
    return mixed.predicted_episodes(
        envs, c.data.episodes, c.data.seed, split=split,
        extra_vocabulary=mixed.vocab_tasks_vocabulary(eval_tasks(c), c.resolution))
  env = generate.make_env(c.env, c.data.split, c.resolution, **env_config(c))
  return generate.predicted_episodes(env, c.data.split or None, c.data.episodes, c.data.seed)


def _compile_pid_file(workdir):
  return os.path.join(os.path.dirname(workdir_lib.stage_record(workdir, TRAIN_COMPILE)),
                      TRAIN_COMPILE + ".pid")


def stage_train_compile(c, workdir):
  """One process, started beside the data stage, that compiles into the persistent cache:
  each model's training programs (`compile_order`: the planner first) on the demos'
  predicted shapes and instructions, then (eval.precompile) the evaluation programs once the
  training runs have started. Each model's training process waits for its program's record
  (`KIND_compile`) and then loads it instead of compiling. One program at a time: several
  U-Nets autotuning on one card at once took 245-430 s each (H200 and H100, BUILD.md section
  5), one alone 50-130 s."""
  for kind in COMPILE_ORDER:     # records of an earlier command would release a trainer early
    path = workdir_lib.stage_record(workdir, kind + COMPILE_SUFFIX)
    if os.path.exists(path):
      os.remove(path)
  pid_file = _compile_pid_file(workdir)
  os.makedirs(os.path.dirname(pid_file), exist_ok=True)
  atomic.write_bytes(pid_file, str(os.getpid()).encode())
  t_all, seconds = time.perf_counter(), {}
  try:
    episodes = predicted_data(c)
    data_dir = os.path.join(workdir, workdir_lib.DATA)
    for kind in compile_order(c):
      t0 = time.perf_counter()
      precompile(training_config(c, kind, data_dir), episodes)
      seconds[kind] = round(time.perf_counter() - t0, 1)
      _record(workdir, kind + COMPILE_SUFFIX, {"compiled": True, "seconds": seconds[kind]})
    if c.eval.precompile:
      stage_eval_compile(c, workdir)
  finally:
    if os.path.exists(pid_file):
      os.remove(pid_file)
  return _record(workdir, TRAIN_COMPILE, {"order": list(seconds), "seconds": seconds,
                                          "total_s": round(time.perf_counter() - t_all, 1)})


def _alive(pid):
  try:
    os.kill(pid, 0)
  except (ProcessLookupError, PermissionError):
    return False
  return True


def wait_for_compiled(workdir, kind, timeout_s=900.0, poll_s=1.0):
  """Waits until the `train_compile` process has compiled `kind`'s training programs (its
  record exists); returns False at once when no such process runs (or it died), or after
  `timeout_s`: the trainer then compiles them itself."""
  record, pid_file = workdir_lib.stage_record(workdir, kind + COMPILE_SUFFIX), _compile_pid_file(workdir)
  t0 = time.perf_counter()
  while not os.path.exists(record):
    try:
      with open(pid_file) as f:
        pid = int(f.read().strip() or 0)
    except (OSError, ValueError):   # no compile process (or it finished without this kind)
      return False
    if not pid or not _alive(pid) or time.perf_counter() - t0 > timeout_s:
      return False
    time.sleep(poll_s)
  return True


REDRAW, IDM_REDRAWN = "redraw", "idm_redrawn"


def redraw_on(c):
  """True when the config fine-tunes the IDM on redrawn demos (`redraw.episodes` > 0)."""
  return int(c.redraw.episodes) > 0


def redraw_config(c, data_dir, init_from, base_step):
  """The IDM fine-tune's training config: the main job's IDM section on the redrawn dataset,
  from the exported IDM `init_from` at `base_step`, `redraw.steps` updates more."""
  config = training_config(c, "idm", data_dir)
  r = c.redraw
  config.train.init_from = init_from
  config.train.num_steps = int(base_step) + int(r.steps)
  config.train.batch_size = int(r.batch_size)
  config.train.checkpoint_every = max(1, min(int(config.train.checkpoint_every), int(r.steps)))
  config.train.sample_every = 0
  config.optim.lr = float(r.lr)
  config.optim.warmup_steps = int(r.warmup_steps)
  config.optim.ema_decay = float(r.ema_decay)
  config.data.holdout = int(r.holdout)
  config.idm.num_episodes = 0
  return config


def _trained_steps(c, workdir):
  """{model: its recorded updates} of the training stages (stages/<model>.json)."""
  out = {}
  for kind in train_stages(c):
    with open(workdir_lib.stage_record(workdir, kind)) as f:
      out[kind] = int(json.load(f)["steps"])
  return out


def stage_redraw(c, workdir, deadline=None, overwrite=False):
  """Redraws fresh demos with the trained planner and fine-tunes the trained IDM on them.

  DIR/redraw/demos (oracle demos at seed `redraw.seed`, every plan-stride frame), DIR/redraw/
  data (them redrawn, `data.denoised`), DIR/redraw/idm_init (the trained IDM exported in
  float32) and DIR/idm_redrawn (the fine-tune). Resumable; redone from scratch when the
  planner, TSR or IDM has trained further since (DIR/redraw/source.json). With `deadline`,
  the fine-tune stops at a checkpoint past it, and the stage does not start the demos or the
  redraw once less than `redraw.reserve_s` / 2 seconds are left (the result is then
  incomplete, with 0 steps).
  """
  r, root = c.redraw, os.path.join(workdir, REDRAW)
  demos, data, init = (os.path.join(root, k) for k in ("demos", "data", "idm_init"))
  out = os.path.join(workdir, IDM_REDRAWN)
  source = {"models": _trained_steps(c, workdir), "config": json.loads(r.to_json())}
  source_path = os.path.join(root, "source.json")
  stale = overwrite
  if os.path.exists(source_path):
    with open(source_path) as f:
      stale = stale or json.load(f) != source
  if stale:   # nothing made for other models or settings is kept
    print(f"[reproduce] redraw: starting afresh in {root} and {out}", flush=True)
    for folder in (root, out):
      if os.path.isdir(folder):
        shutil.rmtree(folder)
  os.makedirs(root, exist_ok=True)
  atomic.write_json(source_path, source, sort_keys=True)
  base = source["models"]["idm"]
  record = {"dir": IDM_REDRAWN, "episodes": int(r.episodes),
            "suction_threshold": float(c.eval.suction_threshold),
            "t_starts": list(denoised.check_t_starts(r.t_start.split(","))),
            "from_step": base, "num_steps": base + int(r.steps)}
  ready = not stale and os.path.exists(os.path.join(data, "manifest.json"))
  if not ready and deadline is not None and deadline - time.time() < float(r.reserve_s) / 2:
    print(f"[reproduce] redraw: {deadline - time.time():.0f} s left before the deadline, less "
          f"than redraw.reserve_s / 2 = {float(r.reserve_s) / 2:.0f}; not started", flush=True)
    return _record(workdir, REDRAW, dict(record, steps=0, complete=False))
  env = generate.make_env(c.env, c.data.split, c.resolution, **env_config(c))
  check_redraw_vocabulary(c, workdir, env)
  generate.write_episodes(env, c.env, c.data.split, int(r.episodes), demos, int(r.seed),
                          batch_size=int(c.data.batch), episodes_per_shard=int(r.episodes_per_shard),
                          progress=False, compress=False, frame_stride=main_job.FRAME_STRIDE)
  from experiments import denoise_demos   # its planner loading; imported here, not at start-up
  options, _ = eval_setup(c)
  denoise_demos.redraw_demos(workdir, demos, data, coarse_sampling=options.coarse_sampling,
                             tsr_sampling=options.tsr_sampling, t_starts=record["t_starts"],
                             batch=int(r.batch), seed=int(r.seed),
                             episodes_per_shard=int(r.episodes_per_shard), progress=False)
  if not pretrained.is_exported(init):
    export.export_model(os.path.join(workdir, workdir_lib.IDM), init, dtype="float32")
  config = redraw_config(c, data, init, record["from_step"])
  state = train_and_evaluate(config, out, deadline=deadline)
  steps = int(state.step)
  return _record(workdir, REDRAW, dict(record, steps=steps,
                                       complete=steps >= record["num_steps"]))


def check_redraw_vocabulary(c, workdir, env):
  """ValueError naming an instruction of the redraw stage's demos that the trained planner or
  TSR cannot read (a word its tokenizer never saw in the training demos), before any compile."""
  from unipi_jax.eval.trained import load_trained
  goals = generate.demo_goal_fn(env, int(c.redraw.seed), c.data.split)(
      np.arange(int(c.redraw.episodes)))
  texts = sorted({env.instruction(g) for g in np.asarray(goals)})
  shape = (env.config.height, env.config.width, 3)
  models = {kind: load_trained(os.path.join(workdir, kind), frame_shape=shape, abstract=True)
            for kind in ("planner", "tsr") if os.path.isdir(os.path.join(workdir, kind))}
  try:
    policies.check_vocabulary(env, models, texts)
  except ValueError as e:
    raise ValueError(
        f"redraw.seed={c.redraw.seed}, redraw.episodes={c.redraw.episodes}: {e}; the "
        f"vocabulary is that of the data.episodes={c.data.episodes} training demos: "
        "expected more training demos, or fewer redrawn ones") from None


def eval_dirs(c, workdir):
  """The model folders the evaluation reads in place of DIR/<model>: the IDM fine-tuned on
  redrawn demos once the redraw stage has trained it, else none ({})."""
  done = workdir_lib.redrawn_idm(workdir) if redraw_on(c) else None
  return {workdir_lib.IDM: done["dir"]} if done else {}


def die_with_parent():
  """preexec_fn of a stage process: Linux sends it SIGKILL when its parent dies (even by kill -9)."""
  if sys.platform.startswith("linux"):
    pr_set_pdeathsig = 1
    ctypes.CDLL(None, use_errno=True).prctl(pr_set_pdeathsig, int(signal.SIGKILL), 0, 0, 0)


def stop_processes(procs, grace_s=10.0):
  """SIGTERM to the processes still running, SIGKILL to those left after `grace_s`."""
  alive = [p for p in procs if p.poll() is None]
  for p in alive:
    p.terminate()
  t0 = time.perf_counter()
  for p in alive:
    try:
      p.wait(timeout=max(0.1, grace_s - (time.perf_counter() - t0)))
    except subprocess.TimeoutExpired:
      p.kill()
      p.wait()


def terminate_on_sigterm():
  """SIGTERM raises SystemExit in the main thread, so that `finally` blocks stop the children."""
  if threading.current_thread() is threading.main_thread():
    return signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))
  return None


def _wait_stages(workdir, running, failed, optional):
  while running:
    for kind, (proc, log) in list(running.items()):
      code = proc.poll()
      if code is None:
        continue
      log.close()
      del running[kind]
      print(f"[reproduce] {kind} process exited with {code}"
            + (f" (optional; see {os.path.join(workdir, kind + '.log')})"
               if code and kind in optional else ""), flush=True)
      if code:
        failed.append(kind)
        if kind not in optional:   # e.g. eval_compile would wait for a run that never starts
          for other in running:
            if other in optional:
              running[other][0].terminate()
    time.sleep(0.5)


# Relative accelerator-memory needs of the stage processes that run at once (the
# planner's U-Net at batch 64 needs the most; the evaluation compile's autotuner ran
# out of memory at 0.106 of an H100 beside the three training processes).
MEMORY_SHARES = {"data": 1.0, "planner": 4.0, "tsr": 2.5, "idm": 1.0, "eval_compile": 2.5}


def memory_fractions(kinds, total=0.9, shares=None):
  """{kind: share of the accelerator's memory} for processes running at once.

  `total` is split in proportion to `shares` (default MEMORY_SHARES, the stage
  processes'; an unlisted kind counts 1); one process alone gets no cap ({}).
  """
  if len(kinds) < 2:
    return {}
  table = MEMORY_SHARES if shares is None else shares
  shares = {k: table.get(k, 1.0) for k in kinds}
  return {k: total * v / sum(shares.values()) for k, v in shares.items()}


def child_env(fraction=None):
  """(environment, cache dir or None) of a child process sharing this one's accelerator: memory
  allocated on demand, capped at `fraction` of it when given (XLA_PYTHON_CLIENT_MEM_FRACTION),
  and this process's persistent compilation cache (none when this process has none)."""
  env = dict(os.environ, XLA_PYTHON_CLIENT_PREALLOCATE="false")
  cache = jax.config.jax_compilation_cache_dir
  if cache:
    env["JAX_COMPILATION_CACHE_DIR"] = os.path.abspath(cache)
  if fraction is not None:
    env["XLA_PYTHON_CLIENT_MEM_FRACTION"] = f"{fraction:.3f}"
  return env, cache


def start_stage_process(c, workdir, name, overrides, kind, fraction=None, deadline=None,
                        overwrite=False, train_until=None):
  """Starts `--stage KIND` in a child process logging to DIR/KIND.log; returns (Popen, log).

  The child allocates accelerator memory on demand, capped at `fraction` of it when given
  (XLA_PYTHON_CLIENT_MEM_FRACTION), uses this process's persistent compilation cache (none
  when this process has none), and (the data stage) gets `data.xla_flags` appended to XLA_FLAGS.
  """
  env, cache = child_env(fraction)
  if kind == "data" and c.data.xla_flags:
    env["XLA_FLAGS"] = " ".join(f for f in (env.get("XLA_FLAGS", ""), c.data.xla_flags) if f)
  cmd = [sys.executable, "-m", "experiments.reproduce", "--workdir", workdir, "--config", name,
         *(["--deadline", repr(deadline)] if deadline else []),
         *(["--train_until", repr(train_until)] if train_until else []),
         *(["--overwrite"] if overwrite else []), *([] if cache else ["--no_compile_cache"]),
         "--stage", kind, *overrides]
  log = open(os.path.join(workdir, f"{kind}.log"), "w")
  return subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env,
                          preexec_fn=die_with_parent), log


def run_stage_processes(workdir, name, overrides, kinds, optional=(), deadline=None,
                        overwrite=False, memory_total=0.9, train_until=None):
  """Runs `--stage KIND` for every kind in its own process, all at once; waits for all.

  Each child logs to DIR/KIND.log, allocates accelerator memory on demand
  (XLA_PYTHON_CLIENT_PREALLOCATE=false), capped at its `memory_fractions` share
  of `memory_total` when several run at once (XLA_PYTHON_CLIENT_MEM_FRACTION, unless set:
  uncapped, the concurrent autotuners of four processes ran one H100 out of
  memory), and uses
  this process's persistent compilation cache (JAX_COMPILATION_CACHE_DIR); the
  data child also gets `data.xla_flags` appended to XLA_FLAGS. Raises
  RuntimeError naming the failed stages and their logs, except for those in
  `optional`, whose failure is only reported (they are then left out of the
  result); when a required stage fails, the optional ones still running are
  terminated. The children read the same config (`--config name` and the same
  `overrides`). Returns {kind: stage result}.
  """
  c = load_config(name, overrides)
  previous = terminate_on_sigterm()
  fractions = ({} if "XLA_PYTHON_CLIENT_MEM_FRACTION" in os.environ
               else memory_fractions(kinds, total=memory_total))
  procs = {kind: start_stage_process(c, workdir, name, overrides, kind, fractions.get(kind),
                                     deadline, overwrite, train_until) for kind in kinds}
  failed, running = [], dict(procs)
  try:
    _wait_stages(workdir, running, failed, optional)
  finally:
    stop_processes([p for p, _ in procs.values()])   # on an exception or a signal: no orphans
    if previous is not None:
      signal.signal(signal.SIGTERM, previous)
  fatal = [k for k in failed if k not in optional]
  if fatal:
    logs = ", ".join(os.path.join(workdir, f"{k}.log") for k in fatal)
    raise RuntimeError(f"stage(s) {fatal} failed; see {logs}")
  out = {}
  for kind in kinds:
    if kind not in failed:
      with open(workdir_lib.stage_record(workdir, kind)) as f:
        out[kind] = json.load(f)
  return out


def eval_setup(c):
  """(policy options, harness arguments) of the config's `eval` section."""
  e = c.eval
  return (policies.options_from_config(e),
          dict(policy="unipi", episodes=e.episodes, batch_size=e.batch, seed=e.seed))


def closed_loop_setup(c):
  """(policy options, harness arguments) of the closed-loop evaluation (replanning every
  `eval.closed_replan_every` plan actions, on the first `eval.closed_episodes` scenes when
  > 0), or None when the config has none."""
  if not c.eval.closed_replan_every > 0:
    return None
  options, args = eval_setup(c)
  options = dataclasses.replace(options, execution=dataclasses.replace(
      options.execution, replan_every=int(c.eval.closed_replan_every)))
  if c.eval.closed_episodes > 0:
    args["episodes"] = int(c.eval.closed_episodes)
  return options, args


def stage_eval(c, workdir):
  """Evaluates; returns the results, with how much compile time the persistent cache saved."""
  options, args = eval_setup(c)
  dirs = eval_dirs(c, workdir)
  if dirs:
    print(f"[reproduce] eval: the IDM of {dirs[workdir_lib.IDM]} (fine-tuned on redrawn demos)",
          flush=True)
  with _CacheSavings() as saved:
    if eval_tasks(c):
      results = policies.evaluate_tasks(workdir, options, tasks=eval_tasks(c),
                                        max_videos=c.eval.videos, **args)
    else:
      results = policies.evaluate_workdir(workdir, options, max_videos=c.eval.videos, dirs=dirs,
                                          **args)
  results["compile_s_saved_by_cache"] = float(saved.seconds)
  if eval_tasks(c):
    return results
  closed_setup = closed_loop_setup(c)
  if closed_setup is not None:
    closed_options, closed_args = closed_setup
    closed = policies.evaluate_workdir(workdir, closed_options, max_videos=c.eval.videos,
                                       out_dir=os.path.join(workdir, "eval_unipi_closed"),
                                       dirs=dirs, **closed_args)
    results["closed_loop"] = {k: closed[k] for k in ("table", "settings", "markdown_table")}
  if c.eval.ladder:
    ladder.run_ladder(workdir, c.eval.ladder, episodes=c.eval.ladder_episodes,
                      batch_size=c.eval.ladder_batch, seed=c.eval.seed,
                      planner_episodes=c.eval.ladder_planner_episodes, dirs=dirs or None,
                      coarse_sampling=options.coarse_sampling, tsr_sampling=options.tsr_sampling,
                      execution=options.execution)
  return results


def _wait_for(paths, timeout_s, poll_s=2.0):
  t0 = time.perf_counter()
  while not all(os.path.exists(p) for p in paths):
    if time.perf_counter() - t0 > timeout_s:
      missing = [p for p in paths if not os.path.exists(p)]
      raise TimeoutError(f"waited {timeout_s:.0f} s for {missing}")
    time.sleep(poll_s)


def stage_eval_compile(c, workdir, timeout_s=3600.0):
  """Compiles the evaluation programs into the persistent cache while the models train.

  Waits until each training run has written its config and tokenizer (at its
  start), then lowers the evaluation with parameter shapes only and compiles it:
  the open-loop program, then the closed-loop one when the config has one.
  """
  need = [os.path.join(workdir, k, checkpoint.CONFIG_FILE) for k in train_stages(c)]
  need += [os.path.join(workdir, k, inputs_lib.TOKENIZER_FILE) for k in train_stages(c)
           if k != "idm"]
  _wait_for(need, timeout_s)
  t0 = time.perf_counter()
  if eval_tasks(c):   # a multi-task job: one program per test task, in the evaluation's order
    options, args = eval_setup(c)
    lowered = list(policies.lower_tasks(workdir, options, tasks=eval_tasks(c), **args).values())
  else:
    programs = [p for p in (eval_setup(c), closed_loop_setup(c)) if p is not None]
    # open loop first: the evaluation runs it first
    lowered = [policies.lower_workdir(workdir, options, **args) for options, args in programs]
  for program in lowered:
    program.compile()
  return _record(workdir, "eval_compile", {"compiled": True, "programs": len(lowered),
                                           "seconds": time.perf_counter() - t0})


def write_report(workdir, c, name, stages, seconds, results):
  rel = os.path.relpath(results["out_dir"], workdir)
  videos = {s: [dict(v, file=f"{rel}/{v['file']}") for v in vs]
            for s, vs in results["videos"].items()}
  demos = ({f"demo episodes ({t})": f"{v['episodes']} (oracle success {v['oracle_success_rate']})"
            for t, v in stages["data"]["tasks"].items()} if "tasks" in stages["data"] else
           {"demo episodes (seen)": stages["data"]["episodes"]})
  settings = {"config": name, "resolution": c.resolution, **demos,
              "oracle success on the demos": stages["data"]["oracle_success_rate"],
              **{f"{k} updates": (f"{stages[k]['steps']} of {stages[k]['num_steps']} (time budget)"
                                  if not stages[k].get("complete", True) else stages[k]["steps"])
                 for k in train_stages(c)},
              **({"idm fine-tuned on redrawn demos": _redraw_line(stages[REDRAW])}
                 if REDRAW in stages else {}),
              **results["settings"]}
  timing = "Stage wall times (s): " + ", ".join(f"{k} {v:.0f}" for k, v in seconds.items())
  timing += (f"; the evaluation loaded {results['compile_s_saved_by_cache']:.0f} s of compilation "
             "from the persistent cache")
  if "tasks" in results:   # multi-task: the per-task table (experiments.tables --table 2
    table_md = results["markdown_table"]   # sets it beside the paper's)
  else:
    tables = {"ours, open loop": results["table"]}
    if "closed_loop" in results:
      t_start = float(c.eval.get("replan_t_start", 1.0))
      warm = f", warm-started from t = {t_start:g}" if t_start < 1.0 else ""
      tables[f"ours, closed loop (replan every {c.eval.closed_replan_every}{warm})"] = (
          results["closed_loop"]["table"])
    table_md = results["markdown_table"] + "\n\n" + comparison_markdown(tables) + "\n"
  if results.get("breakdown_markdown"):
    table_md += "\n" + results["breakdown_markdown"]
  rungs = ladder.report_section(workdir)   # DIR/ladder/<rung>.json, when run
  md = report_lib.report_markdown("UniPi main job", table_md + ("\n" + rungs + "\n" if rungs else ""),
                                  settings, videos, timing)
  atomic.write_bytes(os.path.join(workdir, REPORT_MD), md.encode())
  atomic.write_json(os.path.join(workdir, REPORT_JSON), {
      "config_name": name, "config": json.loads(c.to_json()), "stages": stages,
      "device": jax.devices()[0].device_kind,   # the accelerator that evaluated it
      "seconds": seconds, "eval_compile_s_saved_by_cache": results["compile_s_saved_by_cache"],
      "results": {k: results[k] for k in ("table", "tasks", "settings", "episodes", "progress",
                                          "closed_loop") if k in results},
      "ladder": ladder.report_lines(workdir)}, allow_nan=False)
  return os.path.join(workdir, REPORT_MD)


def _redraw_line(r):
  used = r["steps"] > r["from_step"]
  line = (f"{r['episodes']} fresh demos redrawn from levels {r['t_starts']}, updates "
          f"{r['from_step']} to {r['steps']}")
  if not r.get("complete", True):
    line += f" of {r['num_steps']} (time budget)"
  return line + ("" if used else "; not trained, the evaluation read the IDM of idm/")


def check_redraw(c):
  """ValueError naming a bad `redraw` setting, before any stage."""
  r = c.redraw
  if not redraw_on(c):
    return
  if multitask(c):
    raise ValueError(f"redraw.episodes={r.episodes} with a multi-task main job (env={c.env!r}); "
                     "the redraw stage is single-task: expected redraw.episodes=0")
  if not c.eval.use_tsr:
    raise ValueError(f"redraw.episodes={r.episodes} with eval.use_tsr=False: the redrawn demos "
                     "are the temporal SR's frames; expected redraw.episodes=0")
  denoised.check_t_starts(r.t_start.split(","))
  for key in ("episodes", "batch", "episodes_per_shard", "steps", "batch_size"):
    if not isinstance(r[key], int) or isinstance(r[key], bool) or r[key] < 1:
      raise ValueError(f"redraw.{key}={r[key]!r}; expected an int >= 1")
  if not 0 <= r.holdout < r.episodes:
    raise ValueError(f"redraw.holdout={r.holdout!r}; expected 0 <= holdout < redraw.episodes="
                     f"{r.episodes}")
  if int(r.seed) == int(c.data.seed):
    raise ValueError(f"redraw.seed={r.seed} is data.seed: the redrawn demos would be scenes the "
                     "planner trained on; expected another seed")
  if float(r.lr) <= 0 or not isinstance(r.warmup_steps, int) or r.warmup_steps < 0:
    raise ValueError(f"redraw.lr={r.lr!r}, redraw.warmup_steps={r.warmup_steps!r}; expected "
                     "lr > 0 and an int warmup_steps >= 0")
  if not 0.0 <= float(r.ema_decay) < 1.0 or float(r.reserve_s) < 0:
    raise ValueError(f"redraw.ema_decay={r.ema_decay!r}, redraw.reserve_s={r.reserve_s!r}; "
                     "expected 0 <= ema_decay < 1 and reserve_s >= 0")


def check_config(c):
  """ValueError naming a bad setting of the main job, its environment or its training configs,
  before any stage."""
  if c.data.xla_flags and not c.parallel_train:
    raise ValueError(f"data.xla_flags={c.data.xla_flags!r} needs parallel_train=true (only then "
                     "does the data stage run in a process of its own)")
  if multitask(c):
    check_multitask(c)
  else:
    registry.make_config(c.env, **env_config(c))
  if c.eval.ladder:
    ladder.check_rungs(c.eval.ladder)   # an unknown rung fails before any stage runs
  check_redraw(c)
  for kind in train_stages(c):
    try:
      check_sizes(training_config(c, kind, ""))
    except ValueError as e:
      raise ValueError(f"{e}" if str(e).startswith(f"{kind}.") else f"{kind}.{e}") from None


def check_multitask(c):
  """ValueError naming what a multi-task main job cannot do or an unregistered task (suites
  name their tasks), before any stage."""
  train = suites.resolve(c.env)
  if eval_tasks(c):
    suites.resolve(eval_tasks(c))
  if len(c.env_config):
    raise ValueError(f"env_config={dict(c.env_config)} with env={c.env!r}: a mixed dataset builds "
                     "each task from its own defaults (at `resolution`); expected env_config={}")
  for key in ("ladder", "closed_replan_every"):
    if c.eval[key]:
      raise ValueError(f"eval.{key}={c.eval[key]!r}: the multi-task evaluation (eval.tasks="
                       f"{eval_tasks(c)!r}) has no {key}; expected it off")
  if c.data.episodes < len(train):
    raise ValueError(f"data.episodes={c.data.episodes} for {len(train)} training tasks; expected "
                     "at least one per task")


def completed_report(workdir, name, c):
  """The report path when `workdir` already holds the finished run of config `name` = `c`.

  A report of models that the time budget paused (`--evaluate_paused`) is not
  finished: the same command then continues their training and reports again.
  """
  path = os.path.join(workdir, REPORT_JSON)
  if not os.path.exists(path):
    return None
  with open(path) as f:
    old = json.load(f)
  same = old.get("config_name") == name and old.get("config") == json.loads(c.to_json())
  paused = [k for k, v in old.get("stages", {}).items()
            if isinstance(v, dict) and not v.get("complete", True)]
  return os.path.join(workdir, REPORT_MD) if same and not paused else None


def run(workdir, name="quick", overrides=(), time_budget=None, evaluate_paused=None,
        overwrite=False):
  """Runs every stage of config `name` + `overrides` into `workdir`; returns the report path
  (None when paused).

  `overrides` are `--config.KEY=VALUE` strings (`load_config`). `overwrite`
  starts afresh: the data and training stages replace what `workdir` holds (as
  `generate` and `train_and_evaluate` do with it), a finished report included.

  With `time_budget` (seconds, > 0), training stops at a checkpoint once the
  command has run for `time_budget - c.eval_reserve_s` seconds; the command
  then skips the evaluation and returns None, and rerunning it continues. A model
  that has not finished by then trains on until `TRAIN_ON_MARGIN_S` before the
  budget's end, short of its last update (this command cannot evaluate it; the
  next makes that update and evaluates), unless the redraw stage follows. With
  `evaluate_paused` it evaluates the paused models instead (the report gives
  each model's updates out of its budget), so training stops at the deadline.
  Either left None takes the config's `time_budget_s` / `evaluate_paused` (the
  `gpu` config: the 10-minute run).
  """
  t_start = time.time()
  c = load_config(name, overrides)
  if time_budget is None:
    time_budget = float(c.get("time_budget_s", 0.0))
  if evaluate_paused is None:
    evaluate_paused = bool(c.get("evaluate_paused", False))
  if time_budget < 0:
    raise ValueError(f"--time_budget={time_budget}; expected seconds >= 0")
  check_config(c)
  done = None if overwrite else completed_report(workdir, name, c)
  if done:
    print(f"[reproduce] {workdir} already holds the finished run of this config: {done} "
          f"(delete {REPORT_JSON} to evaluate and report again)", flush=True)
    return done
  os.makedirs(workdir, exist_ok=True)
  # with the redraw stage and --evaluate_paused, training also leaves the redraw its reserve
  redraw_deadline = t_start + time_budget - c.eval_reserve_s if time_budget > 0 else None
  deadline = (redraw_deadline - (c.redraw.reserve_s if redraw_on(c) and evaluate_paused else 0)
              if time_budget > 0 else None)
  # a command that evaluates finished models only (and redraws none after training) cannot
  # evaluate a model still short of its updates at the deadline: that one trains on to the
  # budget's end, short of its last update, which the next command makes before evaluating
  train_until = (max(deadline, t_start + time_budget - TRAIN_ON_MARGIN_S)
                 if time_budget > 0 and not evaluate_paused and not redraw_on(c) else None)
  stages, seconds, t_all = {}, {}, time.perf_counter()
  trained = train_stages(c)
  plan = (["data"] + (["train"] if c.parallel_train else list(trained))
          + ([REDRAW] if redraw_on(c) else []) + ["eval"])
  compiler = []    # (Popen, log) of the train_compile process, started with the data stage
  try:
    return _run_stages(c, workdir, name, overrides, plan, stages, seconds, t_all, deadline,
                       redraw_deadline, evaluate_paused, overwrite, compiler, train_until)
  finally:
    if compiler:   # its programs are in the cache; a later command recompiles what it left
      stop_processes([compiler[0][0]])
      compiler[0][1].close()


def _compile_records(workdir):
  """The records the train_compile process wrote (its models' and the evaluation's)."""
  out = {}
  for kind in [k + COMPILE_SUFFIX for k in COMPILE_ORDER] + [TRAIN_COMPILE, "eval_compile"]:
    path = workdir_lib.stage_record(workdir, kind)
    if os.path.exists(path):
      with open(path) as f:
        out[kind] = json.load(f)
  return out


def _run_stages(c, workdir, name, overrides, plan, stages, seconds, t_all, deadline,
                redraw_deadline, evaluate_paused, overwrite, compiler, train_until=None):
  trained = train_stages(c)
  for stage in plan:
    t0 = time.perf_counter()
    print(f"[reproduce] {stage} ...", flush=True)
    if stage == "data" and c.parallel_train:
      # in a child too, so that this process holds no accelerator memory while the
      # three training processes run (it first touches the device for evaluation)
      # the training programs compile beside it and on into the training stage
      # (train_precompile: one process, the planner's programs first, on the predicted demos)
      if compile_order(c) and not compiler:
        fraction = (None if "XLA_PYTHON_CLIENT_MEM_FRACTION" in os.environ
                    else COMPILE_MEMORY_FRACTION)
        compiler.append(start_stage_process(c, workdir, name, overrides, TRAIN_COMPILE, fraction,
                                            overwrite=overwrite))
      stages.update(run_stage_processes(workdir, name, overrides, ["data"],
                                        overwrite=overwrite))
    elif stage == "data":
      stages[stage] = stage_data(c, workdir, overwrite)
    elif stage == "eval":
      if compiler:   # it may still be compiling the evaluation programs: wait for them
        try:
          code = compiler[0][0].wait(timeout=COMPILE_WAIT_S)
        except subprocess.TimeoutExpired:
          stop_processes([compiler[0][0]])
          code = f"nothing after {COMPILE_WAIT_S:.0f} s (stopped)"
        print(f"[reproduce] {TRAIN_COMPILE} process exited with {code}", flush=True)
        stages.update(_compile_records(workdir))
      results = stage_eval(c, workdir)
    elif stage == REDRAW and c.parallel_train:   # a child: this process stays off the device
      stages.update(run_stage_processes(workdir, name, overrides, [REDRAW],
                                        deadline=redraw_deadline, overwrite=overwrite))
    elif stage == REDRAW:
      stages[stage] = stage_redraw(c, workdir, redraw_deadline, overwrite)
    elif stage == "train":
      # the evaluation compiles beside the training when eval.precompile is on (in the
      # train_compile process when it runs, after the training programs)
      extra = (("eval_compile",) if c.eval.precompile and persistent_cache() and not compiler
               else ())
      total = 0.9 - (COMPILE_MEMORY_FRACTION if compiler else 0.0)
      stages.update(run_stage_processes(workdir, name, overrides, trained + extra,
                                        optional=extra, deadline=deadline, overwrite=overwrite,
                                        memory_total=total, train_until=train_until))
    else:
      stages[stage] = stage_train(c, workdir, stage, deadline, overwrite, train_until)
    seconds[stage] = time.perf_counter() - t0
    print(f"[reproduce] {stage} done in {seconds[stage]:.0f} s", flush=True)
    paused = [k for k in trained if k in stages and not stages[k].get("complete", True)]
    if paused and (stage == "train" or stage == trained[-1]) and not evaluate_paused:
      steps = ", ".join(f"{k} {stages[k]['steps']}/{stages[k]['num_steps']}" for k in paused)
      print(f"[reproduce] time budget reached: training paused at {steps}; rerun the same "
            "command to continue", flush=True)
      return None
    if stage == REDRAW and not stages[REDRAW]["complete"] and not evaluate_paused:
      print(f"[reproduce] time budget reached: the redraw stage paused at "
            f"{stages[REDRAW]['steps']}/{stages[REDRAW]['num_steps']}; rerun the same command "
            "to continue", flush=True)
      return None
  seconds["total"] = time.perf_counter() - t_all
  path = write_report(workdir, c, name, stages, seconds, results)
  print(results["markdown_table"])
  print(f"[reproduce] report: {os.path.abspath(path)} ({seconds['total']:.0f} s in all)")
  return path


def parse_args(argv):
  """(flags, `--config.KEY=VALUE` overrides) of the command line."""
  p = argparse.ArgumentParser(prog="python -m experiments.reproduce", description=__doc__,
                              formatter_class=argparse.RawDescriptionHelpFormatter,
                              allow_abbrev=False,
                              epilog="--config.KEY=VALUE overrides a key of the config, e.g. "
                                     "--config.eval.episodes=32")
  p.add_argument("--workdir", required=True)
  p.add_argument("--config", default="quick",
                 help=f"one of {sorted(main_job.CONFIGS)} (experiments/configs/main_job.py), "
                      "or path/to/config.py[:arg]")
  p.add_argument("--stage", default=None,
                 choices=("data",) + TRAIN_STAGES + (REDRAW, "eval_compile", TRAIN_COMPILE),
                 help="run only this stage (training stages need DIR/data; eval_compile waits for "
                      "the training runs to start) and exit")
  p.add_argument("--time_budget", type=float, default=None, metavar="SECONDS",
                 help="stop training at a checkpoint in time to finish within SECONDS (minus "
                      "eval_reserve_s for the evaluation); rerun the same command to continue "
                      "(default: the config's time_budget_s, 0 = no budget)")
  p.add_argument("--evaluate_paused", action="store_true", default=None,
                 help="with --time_budget: evaluate and report even when training stopped early "
                      "(default: the config's evaluate_paused)")
  p.add_argument("--overwrite", action="store_true",
                 help="start afresh: the data and training stages replace what DIR holds")
  p.add_argument("--deadline", type=float, default=None, help=argparse.SUPPRESS)
  p.add_argument("--train_until", type=float, default=None, help=argparse.SUPPRESS)
  p.add_argument("--no_compile_cache", action="store_true",
                 help="do not keep XLA compilations in DIR/.jax_cache (reused when resuming)")
  a, rest = p.parse_known_args(argv)
  bad = [r for r in rest if not r.startswith("--config.")]
  if bad:
    p.error(f"unrecognized arguments: {' '.join(bad)}")
  return a, rest


def main(argv=None):
  a, overrides = parse_args(sys.argv[1:] if argv is None else argv)
  if not a.no_compile_cache:
    cli.use_compile_cache(os.path.join(a.workdir, cli.WORKDIR_CACHE))
  if a.stage:
    c = load_config(a.config, overrides)
    check_config(c)
    os.makedirs(a.workdir, exist_ok=True)
    if a.stage == "data":
      return stage_data(c, a.workdir, a.overwrite)
    if a.stage == "eval_compile":
      return stage_eval_compile(c, a.workdir)
    if a.stage == TRAIN_COMPILE:
      return stage_train_compile(c, a.workdir)
    if a.stage == REDRAW:
      return stage_redraw(c, a.workdir, a.deadline, a.overwrite)
    return stage_train(c, a.workdir, a.stage, a.deadline, a.overwrite, a.train_until)
  return run(a.workdir, a.config, overrides, a.time_budget, a.evaluate_paused, a.overwrite)


if __name__ == "__main__":
  cli.run_main(main, prog="experiments.reproduce")
