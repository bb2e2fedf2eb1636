"""The main job: a small end-to-end UniPi run, from demonstrations to the results table.

  python -m experiments.reproduce --workdir runs/quickstart            # CPU, "quick"
  python -m experiments.reproduce --workdir runs/gpu --config gpu      # one GPU
  python -m experiments.reproduce --workdir DIR --set planner.train.num_steps=500

Stages (each resumable; rerunning the command continues where it stopped):
  1. data      oracle demonstrations of the seen instructions   -> DIR/data
  2. planner   coarse first-frame + text video diffusion         -> DIR/planner
     tsr       temporal super-resolution                         -> DIR/tsr
     idm       inverse dynamics on frame pairs 4 steps apart     -> DIR/idm
     (eval_compile, with parallel_train: the evaluation program compiled from
      parameter shapes into the persistent cache while the models train)
  3. eval      open-loop UniPi on fresh scenes, seen and novel   -> DIR/eval_unipi
  4. report    DIR/report.md (+ report.json), plan/rollout GIFs

Timing convention (paper A.1): plan frames are 4 control steps apart (the TSR
output, 20 frames); the coarse plan takes every 8th step (10 frames); the
inverse dynamics is trained on (x_t, x_{t+4}) -> a_{t+3}, the joint target the
arm reaches at x_{t+4}, and its action is executed over the 4 control steps by
linear interpolation of the joint target (planning.policy).

"quick" is sized for a 2-core CPU (<= 10 minutes, 24x32 frames, tiny models,
a few hundred updates): it exercises every stage, its success rates are not
meaningful. "gpu" is a first real run on one accelerator (48x64, "small"
U-Nets, the three models trained at once in separate processes).
"""
import argparse
import dataclasses
import json
import os
import sys
import time

import ml_collections

from unipi_jax.eval import report as report_lib
from unipi_jax.eval import runner

REPORT_MD, REPORT_JSON = "report.md", "report.json"


def _common(c):
  c.env = "paint_place"
  c.env_overrides = ml_collections.ConfigDict()
  c.frame_stride = 4          # control steps between plan frames (A.1)
  c.data = ml_collections.ConfigDict(dict(episodes=64, batch=64, seed=0, split="seen",
                                          compress=True, xla_flags=""))
  # train planner, TSR and IDM in three processes at once (they share one accelerator:
  # one compiles while another trains; the data stage also runs in a child process);
  # off, every stage runs one after another in this process
  c.parallel_train = False
  # with --time_budget: seconds kept for the evaluation and report after training stops
  c.eval_reserve_s = 120.0
  c.eval = ml_collections.ConfigDict(dict(
      # guidance weight per stage (coarse planner, temporal SR); the null condition
      # drops the text only
      episodes=8, batch=8, seed=100, guidance_weight=1.0, tsr_guidance_weight=1.0,
      sampler="ddim", num_steps=8,
      tsr_num_steps=4, replan_every=0, action_mode="interpolate", videos=3,
      # with parallel_train: compile the evaluation in a fourth process while the models
      # train (from parameter shapes), so that the eval stage loads it from the cache
      precompile=True,
      # diagnostic ladder rungs run after the evaluation (comma-separated subset of
      # unipi_jax.eval.ladder.RUNGS, "" for none), on ladder_episodes scenes per split
      ladder="", ladder_episodes=256, ladder_batch=64, ladder_planner_episodes=64,
      # > 0: also evaluate closed-loop (replan every this many plan actions) on the same
      # scenes (the first closed_episodes of them when > 0), reported beside the
      # open-loop table (DIR/eval_unipi_closed)
      closed_replan_every=0, closed_episodes=0))
  return c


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


def quick_config():
  """2-core CPU: every stage in about 10 minutes on a quiet machine."""
  c = _common(ml_collections.ConfigDict())
  c.variant = "tiny"
  c.resolution = "24x32"
  c.data.episodes, c.data.batch = 16, 16
  c.planner = {"train": {"num_steps": 20, "batch_size": 8}}
  c.tsr = {"train": {"num_steps": 20, "batch_size": 8}}
  c.idm = {"train": {"num_steps": 100, "batch_size": 32}}
  c.eval.episodes, c.eval.batch = 4, 4
  return c


def gpu_config():
  """One H100: the 10-minute run (48x64, "compact" planner and temporal SR).

  Data ~110 s (mostly the compile), the three models trained at once in three
  processes with the evaluation compiled beside them, then 200 fresh scenes per
  cell, open loop. BUILD.md has the measured stage times behind these sizes.
  The planner sees a quarter of its clips start mid-episode (so replanning is in
  distribution) and weights the pixels that change 5x (the arm and the moved
  block are a few percent of a frame). Both video models are "compact" (3.9M
  U-Net parameters): in ten minutes they take about three times the updates of
  "small", and their weights (25 MB in bf16) evaluate on a 2-core CPU in
  minutes. Sampling: 16 DDIM steps with guidance 1 (coarse), 8 without guidance
  (temporal SR, conditioned on the coarse plan). `gpu_long` resumes this run's
  workdir with more updates.
  """
  c = _common(ml_collections.ConfigDict())
  c.variant = "gpu"
  c.resolution = "48x64"
  c.parallel_train = True
  c.data.episodes, c.data.batch, c.data.compress = 4096, 4096, False
  # the data stage's programs (physics, IK, rendering) have no convolutions or large
  # matmuls worth autotuning; its process compiles with autotuning off
  c.data.xla_flags = "--xla_gpu_autotune_level=0"
  train = {"log_every": 100, "checkpoint_every": 500, "sample_every": 0, "progress_bar": False}
  video = {"random_start": 0.25, "start_stride": 4}
  c.planner = {"train": dict(train, num_steps=2500, batch_size=64), "model": {"name": "compact"},
               "optim": {"warmup_steps": 100}, "video": video,
               "diffusion": {"change_weight": 4.0}}
  # the TSR only interpolates between given frames; it stops early so that the planner
  # (the weakest link, BUILD.md run 4) has the GPU to itself for the rest of the run
  c.tsr = {"train": dict(train, num_steps=600, batch_size=32), "model": {"name": "compact"},
           "optim": {"warmup_steps": 100}, "video": video, "diffusion": {"change_weight": 4.0}}
  c.idm = {"train": dict(train, num_steps=6000, checkpoint_every=2000), "idm": {"num_episodes": 0},
           "optim": {"warmup_steps": 200, "lr": 3e-4}}
  c.eval.update(dict(episodes=400, batch=100, num_steps=16, tsr_num_steps=8,
                     tsr_guidance_weight=0.0, videos=4))
  return c


def gpu_long_config():
  """The gpu run continued: same workdir, models and data, more updates, in one more
  command of 10 minutes: `--time_budget 540 --evaluate_paused` stops training in time
  to evaluate open and closed loop and to run the diagnostic ladder (the report gives
  the updates each model reached). Without --evaluate_paused, commands resume until the
  budgets below are reached."""
  c = gpu_config()
  c.planner["train"]["num_steps"] = 10000
  c.tsr["train"]["num_steps"] = 3000
  c.idm["train"]["num_steps"] = 20000
  c.eval_reserve_s = 230.0
  c.eval.closed_replan_every = 5
  c.eval.closed_episodes = 200
  c.eval.ladder = "replay,idm"
  return c


CONFIGS = {"quick": quick_config, "gpu": gpu_config, "gpu_long": gpu_long_config}


def get_config(name="quick"):
  if name not in CONFIGS:
    raise ValueError(f"--config {name!r}; expected one of {sorted(CONFIGS)}")
  return CONFIGS[name]()


def apply_sets(config, sets):
  """`KEY=VALUE` strings -> config (VALUE parsed as JSON when it parses).

  Keys under planner/tsr/idm may name any key of that training config, keys
  under env_overrides any environment config field (both are checked when the
  training config / environment is built); other keys must exist.
  """
  for item in sets:
    if "=" not in item:
      raise ValueError(f"--set {item!r}: expected KEY=VALUE")
    key, raw = item.split("=", 1)
    try:
      value = json.loads(raw)
    except json.JSONDecodeError:
      value = raw
    parts = key.split(".")
    if parts[0] == "env_overrides" and len(parts) == 2:
      config.env_overrides[parts[1]] = value
      continue
    if parts[0] in ("planner", "tsr", "idm") and len(parts) > 1:
      node = config[parts[0]]
      for p in parts[1:-1]:
        if p not in node:
          node[p] = {}
        node = node[p]
      node[parts[-1]] = value
      continue
    node = config
    for p in parts[:-1]:
      if p not in node:
        raise ValueError(f"--set {item!r}: unknown key {key!r}")
      node = node[p]
    if parts[-1] not in node:
      raise ValueError(f"--set {item!r}: unknown key {key!r} (known: {sorted(node.keys())})")
    node[parts[-1]] = value
  return config


def training_config(kind, variant, overrides, data_dir, frame_stride):
  """The train config of `kind` (TRAIN's `<kind>.py:<variant>`) with the main job's settings."""
  from experiments.configs import idm, planner, tsr
  c = {"planner": planner, "tsr": tsr, "idm": idm}[kind].get_config(variant)
  c.data.dir = data_dir
  if kind == "idm":
    c.idm.frame_gap = frame_stride
    c.idm.action_offset = frame_stride - 1
  _override(c, overrides, kind)
  return c


def _override(node, overrides, where):
  for key, value in dict(overrides).items():
    if key not in node:
      raise ValueError(f"{where}.{key}: the training config has no such key "
                       f"(known: {sorted(node.keys())})")
    if hasattr(value, "items"):
      _override(node[key], value, f"{where}.{key}")
    else:
      node[key] = value


def _stage_json(workdir, kind):
  return os.path.join(workdir, "stages", f"{kind}.json")


def _record(workdir, kind, result):
  os.makedirs(os.path.join(workdir, "stages"), exist_ok=True)
  report_lib.write_json(_stage_json(workdir, kind), result)
  return result


def stage_data(c, workdir):
  from unipi_jax.data import generate
  out = os.path.join(workdir, runner.DATA)
  env = generate.make_env(c.env, c.data.split, c.resolution, **c.env_overrides)
  manifest = generate.write_episodes(env, c.env, c.data.split, c.data.episodes, out, c.data.seed,
                                     batch_size=c.data.batch, progress=False,
                                     compress=c.data.compress)
  return _record(workdir, "data", {"dir": out, "episodes": manifest["episodes"],
                                   "oracle_success_rate": manifest.get("success_rate")})


TRAIN_STAGES = ("planner", "tsr", "idm")


def stage_train(c, workdir, kind, deadline=None):
  """Trains `kind`; with `deadline` (time.time()) it may stop early at a checkpoint."""
  from unipi_jax.training.loop import train_and_evaluate
  config = training_config(kind, c.variant, c[kind], os.path.join(workdir, runner.DATA),
                           c.frame_stride)
  state = train_and_evaluate(config, os.path.join(workdir, kind), deadline=deadline)
  steps = int(state.step)
  return _record(workdir, kind, {"dir": os.path.join(workdir, kind), "steps": steps,
                                 "num_steps": int(config.train.num_steps),
                                 "complete": steps >= int(config.train.num_steps)})


def die_with_parent():
  """preexec_fn of a stage process: Linux sends it SIGKILL when its parent dies (even by kill -9)."""
  if sys.platform.startswith("linux"):
    import ctypes
    import signal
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
    except Exception:  # subprocess.TimeoutExpired
      p.kill()
      p.wait()


def _terminate_on_sigterm():
  """SIGTERM raises SystemExit in the main thread, so that `finally` blocks stop the children."""
  import signal
  import threading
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


def run_stage_processes(workdir, name, sets, kinds, optional=(), deadline=None):
  """Runs `--stage KIND` for every kind in its own process, all at once; waits for all.

  Each child logs to DIR/KIND.log, allocates accelerator memory on demand
  (XLA_PYTHON_CLIENT_PREALLOCATE=false), capped at 0.9 / len(kinds) of it when
  several run at once (XLA_PYTHON_CLIENT_MEM_FRACTION, unless set: uncapped, the
  concurrent autotuners of four processes ran one H100 out of memory), and uses
  this process's persistent compilation cache (JAX_COMPILATION_CACHE_DIR); the
  data child also gets `data.xla_flags` appended to XLA_FLAGS. Raises
  RuntimeError naming the failed stages and their logs, except for those in
  `optional`, whose failure is only reported (they are then left out of the
  result); when a required stage fails, the optional ones still running are
  terminated. Returns {kind: stage result}.
  """
  import subprocess

  import jax
  import signal
  c = apply_sets(get_config(name), sets)
  previous = _terminate_on_sigterm()
  base = dict(os.environ, XLA_PYTHON_CLIENT_PREALLOCATE="false")
  if len(kinds) > 1 and "XLA_PYTHON_CLIENT_MEM_FRACTION" not in base:
    base["XLA_PYTHON_CLIENT_MEM_FRACTION"] = f"{0.9 / len(kinds):.3f}"
  cache = jax.config.jax_compilation_cache_dir
  if cache:
    base["JAX_COMPILATION_CACHE_DIR"] = os.path.abspath(cache)
  procs = {}
  for kind in kinds:
    env = dict(base)
    if kind == "data" and c.data.xla_flags:
      env["XLA_FLAGS"] = " ".join(f for f in (base.get("XLA_FLAGS", ""), c.data.xla_flags) if f)
    cmd = [sys.executable, "-m", "experiments.reproduce", "--workdir", workdir, "--config", name,
           *(["--deadline", repr(deadline)] if deadline else []),
           "--stage", kind] + [f"--set={item}" for item in sets]
    log = open(os.path.join(workdir, f"{kind}.log"), "w")
    procs[kind] = (subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env,
                                    preexec_fn=die_with_parent), log)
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
      with open(_stage_json(workdir, kind)) as f:
        out[kind] = json.load(f)
  return out


def _eval_args(c):
  from unipi_jax.planning import ExecutionConfig, SampleConfig
  e = c.eval
  return dict(
      policy="unipi", episodes=e.episodes, batch_size=e.batch, seed=e.seed,
      coarse_sampling=SampleConfig(e.guidance_weight, e.sampler, e.num_steps),
      tsr_sampling=SampleConfig(e.tsr_guidance_weight, e.sampler, e.tsr_num_steps),
      execution=ExecutionConfig(frame_stride=c.frame_stride, action_mode=e.action_mode,
                                replan_every=e.replan_every if e.replan_every > 0 else 10**9))


def stage_eval(c, workdir):
  """Evaluates; returns the results, with how much compile time the persistent cache saved."""
  from jax import monitoring
  saved = []

  def listen(event, seconds, **kwargs):
    if event == "/jax/compilation_cache/compile_time_saved_sec":
      saved.append(seconds)
  monitoring.register_event_duration_secs_listener(listen)
  try:
    results = runner.evaluate_workdir(workdir, max_videos=c.eval.videos, **_eval_args(c))
  finally:
    monitoring.unregister_event_duration_listener(listen)
  results["compile_s_saved_by_cache"] = float(sum(saved))
  if c.eval.closed_replan_every > 0:
    args = _eval_args(c)
    args["execution"] = dataclasses.replace(args["execution"],
                                            replan_every=int(c.eval.closed_replan_every))
    if c.eval.closed_episodes > 0:
      args["episodes"] = int(c.eval.closed_episodes)
    closed = runner.evaluate_workdir(workdir, max_videos=c.eval.videos,
                                     out_dir=os.path.join(workdir, "eval_unipi_closed"), **args)
    results["closed_loop"] = {k: closed[k] for k in ("table", "settings", "markdown_table")}
  if c.eval.ladder:
    from unipi_jax.eval import ladder
    args = _eval_args(c)
    ladder.run_ladder(workdir, c.eval.ladder, episodes=c.eval.ladder_episodes,
                      batch_size=c.eval.ladder_batch, seed=c.eval.seed,
                      planner_episodes=c.eval.ladder_planner_episodes,
                      coarse_sampling=args["coarse_sampling"], tsr_sampling=args["tsr_sampling"])
  return results


def _wait_for(paths, timeout_s, poll_s=2.0):
  t0 = time.perf_counter()
  while not all(os.path.exists(p) for p in paths):
    if time.perf_counter() - t0 > timeout_s:
      missing = [p for p in paths if not os.path.exists(p)]
      raise TimeoutError(f"waited {timeout_s:.0f} s for {missing}")
    time.sleep(poll_s)


def stage_eval_compile(c, workdir, timeout_s=3600.0):
  """Compiles the evaluation program into the persistent cache while the models train.

  Waits until each training run has written its config and tokenizer (at its
  start), then lowers the evaluation with parameter shapes only and compiles it.
  """
  from unipi_jax.training import checkpoint, inputs as inputs_lib
  need = [os.path.join(workdir, k, checkpoint.CONFIG_FILE) for k in TRAIN_STAGES]
  need += [os.path.join(workdir, k, inputs_lib.TOKENIZER_FILE) for k in ("planner", "tsr")]
  _wait_for(need, timeout_s)
  t0 = time.perf_counter()
  runner.lower_workdir(workdir, **_eval_args(c)).compile()
  return _record(workdir, "eval_compile", {"compiled": True,
                                           "seconds": time.perf_counter() - t0})


def write_report(workdir, c, name, stages, seconds, results):
  rel = os.path.relpath(results["out_dir"], workdir)
  videos = {s: [dict(v, file=f"{rel}/{v['file']}") for v in vs]
            for s, vs in results["videos"].items()}
  settings = {"config": name, "resolution": c.resolution,
              "demo episodes (seen)": stages["data"]["episodes"],
              "oracle success on the demos": stages["data"]["oracle_success_rate"],
              **{f"{k} updates": (f"{stages[k]['steps']} of {stages[k]['num_steps']} (time budget)"
                                  if not stages[k].get("complete", True) else stages[k]["steps"])
                 for k in ("planner", "tsr", "idm")},
              **results["settings"]}
  timing = "Stage wall times (s): " + ", ".join(f"{k} {v:.0f}" for k, v in seconds.items())
  timing += (f"; the evaluation loaded {results['compile_s_saved_by_cache']:.0f} s of compilation "
             "from the persistent cache")
  from unipi_jax.eval import ladder
  tables = {"ours, open loop": results["table"]}
  if "closed_loop" in results:
    tables[f"ours, closed loop (replan every {c.eval.closed_replan_every})"] = (
        results["closed_loop"]["table"])
  table_md = results["markdown_table"] + "\n\n" + comparison_markdown(tables) + "\n"
  if results.get("breakdown_markdown"):
    table_md += "\n" + results["breakdown_markdown"]
  rungs = ladder.report_section(workdir)   # DIR/ladder/<rung>.json, when run
  md = report_lib.report_markdown("UniPi main job", table_md + ("\n" + rungs + "\n" if rungs else ""),
                                  settings, videos, timing)
  report_lib.atomic_write_bytes(os.path.join(workdir, REPORT_MD), md.encode())
  report_lib.write_json(os.path.join(workdir, REPORT_JSON), {
      "config_name": name, "config": json.loads(c.to_json()), "stages": stages,
      "seconds": seconds, "eval_compile_s_saved_by_cache": results["compile_s_saved_by_cache"],
      "results": {k: results[k] for k in ("table", "settings", "episodes", "progress",
                                          "closed_loop") if k in results},
      "ladder": ladder.report_lines(workdir)})
  return os.path.join(workdir, REPORT_MD)


def check_config(c):
  """ValueError naming a bad setting of the training or environment configs, before any stage."""
  from unipi_jax.envs import registry
  from unipi_jax.training.loop import check_sizes
  registry.make_config(c.env, **c.env_overrides)
  for kind in TRAIN_STAGES:
    try:
      check_sizes(training_config(kind, c.variant, c[kind], "", c.frame_stride))
    except ValueError as e:
      raise ValueError(f"{e}" if str(e).startswith(f"{kind}.") else f"{kind}.{e}") from None


def completed_report(workdir, name, c):
  """The report path when `workdir` already holds the finished run of config `name` = `c`."""
  path = os.path.join(workdir, REPORT_JSON)
  if not os.path.exists(path):
    return None
  with open(path) as f:
    old = json.load(f)
  same = old.get("config_name") == name and old.get("config") == json.loads(c.to_json())
  return os.path.join(workdir, REPORT_MD) if same else None


def run(workdir, name="quick", sets=(), time_budget=0.0, evaluate_paused=False):
  """Runs every stage into `workdir`; returns the report path (None when paused).

  With `time_budget` (seconds, > 0), training stops at a checkpoint once the
  command has run for `time_budget - c.eval_reserve_s` seconds; the command
  then skips the evaluation and returns None, and rerunning it continues. With
  `evaluate_paused` it evaluates the paused models instead (the report gives
  each model's updates out of its budget).
  """
  if time_budget < 0:
    raise ValueError(f"--time_budget={time_budget}; expected seconds >= 0")
  t_start = time.time()
  c = apply_sets(get_config(name), sets)
  if c.data.xla_flags and not c.parallel_train:
    raise ValueError(f"data.xla_flags={c.data.xla_flags!r} needs parallel_train=true (only then "
                     "does the data stage run in a process of its own)")
  check_config(c)
  if c.eval.ladder:
    from unipi_jax.eval import ladder
    ladder.check_rungs(c.eval.ladder)   # an unknown rung fails before any stage runs
  done = completed_report(workdir, name, c)
  if done:
    print(f"[reproduce] {workdir} already holds the finished run of this config: {done} "
          f"(delete {REPORT_JSON} to evaluate and report again)", flush=True)
    return done
  os.makedirs(workdir, exist_ok=True)
  deadline = t_start + time_budget - c.eval_reserve_s if time_budget > 0 else None
  stages, seconds, t_all = {}, {}, time.perf_counter()
  plan = ["data"] + (["train"] if c.parallel_train else list(TRAIN_STAGES)) + ["eval"]
  for stage in plan:
    t0 = time.perf_counter()
    print(f"[reproduce] {stage} ...", flush=True)
    if stage == "data" and c.parallel_train:
      # in a child too, so that this process holds no accelerator memory while the
      # three training processes run (it first touches the device for evaluation)
      stages.update(run_stage_processes(workdir, name, sets, ["data"]))
    elif stage == "data":
      stages[stage] = stage_data(c, workdir)
    elif stage == "eval":
      results = stage_eval(c, workdir)
    elif stage == "train":
      # the evaluation compiles beside the training when eval.precompile is on
      extra = ("eval_compile",) if c.eval.precompile else ()
      stages.update(run_stage_processes(workdir, name, sets, TRAIN_STAGES + extra,
                                        optional=extra, deadline=deadline))
    else:
      stages[stage] = stage_train(c, workdir, stage, deadline)
    seconds[stage] = time.perf_counter() - t0
    print(f"[reproduce] {stage} done in {seconds[stage]:.0f} s", flush=True)
    paused = [k for k in TRAIN_STAGES if k in stages and not stages[k].get("complete", True)]
    if paused and (stage == "train" or stage == TRAIN_STAGES[-1]) and not evaluate_paused:
      steps = ", ".join(f"{k} {stages[k]['steps']}/{stages[k]['num_steps']}" for k in paused)
      print(f"[reproduce] time budget reached: training paused at {steps}; rerun the same "
            "command to continue", flush=True)
      return None
  seconds["total"] = time.perf_counter() - t_all
  path = write_report(workdir, c, name, stages, seconds, results)
  print(results["markdown_table"])
  print(f"[reproduce] report: {os.path.abspath(path)} ({seconds['total']:.0f} s in all)")
  return path


def main(argv=None):
  p = argparse.ArgumentParser(prog="python -m experiments.reproduce", description=__doc__,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
  p.add_argument("--workdir", required=True)
  p.add_argument("--config", default="quick", choices=sorted(CONFIGS))
  p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                 help="override a setting, e.g. eval.episodes=32 or planner.train.num_steps=500")
  p.add_argument("--stage", default=None, choices=("data",) + TRAIN_STAGES + ("eval_compile",),
                 help="run only this stage (training stages need DIR/data; eval_compile waits for "
                      "the training runs to start) and exit")
  p.add_argument("--time_budget", type=float, default=0.0, metavar="SECONDS",
                 help="stop training at a checkpoint in time to finish within SECONDS (minus "
                      "eval_reserve_s for the evaluation); rerun the same command to continue")
  p.add_argument("--evaluate_paused", action="store_true",
                 help="with --time_budget: evaluate and report even when training stopped early")
  p.add_argument("--deadline", type=float, default=None, help=argparse.SUPPRESS)
  p.add_argument("--no_compile_cache", action="store_true",
                 help="do not keep XLA compilations in DIR/.jax_cache (reused when resuming)")
  a = p.parse_args(sys.argv[1:] if argv is None else argv)
  if not a.no_compile_cache and not os.environ.get("JAX_COMPILATION_CACHE_DIR"):
    import jax
    jax.config.update("jax_compilation_cache_dir", os.path.join(os.path.abspath(a.workdir),
                                                                ".jax_cache"))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 2.0)
  if a.stage:
    c = apply_sets(get_config(a.config), a.set)
    check_config(c)
    os.makedirs(a.workdir, exist_ok=True)
    if a.stage == "data":
      return stage_data(c, a.workdir)
    if a.stage == "eval_compile":
      return stage_eval_compile(c, a.workdir)
    return stage_train(c, a.workdir, a.stage, a.deadline)
  return run(a.workdir, a.config, a.set, a.time_budget, a.evaluate_paused)


if __name__ == "__main__":
  from experiments.cli import run_main
  run_main(main, prog="experiments.reproduce")
