"""Mixed-task datasets: one dataset whose episodes come from several task environments.

Layout of a mixed dataset directory::

  manifest.json          the dataset's manifest (format of `store`): every shard of every
                         task, interleaved (task 0's shard 0, task 1's shard 0, ..., task 0's
                         shard 1, ...), "tasks" the per-task summaries, "vocabulary" every
                         instruction of the tasks' goal tables (and of `vocab_tasks`)
  split.json             {"tasks": {task: its split.json}}
  tasks/<task>/          a complete single-task dataset per task (`generate.write_episodes`:
                         its own manifest with episodes, oracle success rate, env config)

Each task's episodes are generated batched with the task env's own jitted batch
function (every task has its own MJX model), resumably and atomically like any
dataset; every episode stores its task name ("task", '<U64') and its goal padded with -1
to the widest goal of the tasks (config "goal_width"; each task's manifest config has
its own "goal_size": a goal is ``goal[:goal_size]``). The top manifest
is written last (its first version, incomplete, marks the run), so a reader sees
a mixed dataset only once every task is complete, and `DemoDataset` reads it
like any other: the shard entries name files under tasks/<task>/.

Episodes are split evenly over the tasks (the first `episodes % len(tasks)`
tasks get one more); task k's episode i uses fold_in(key(seed), i) in its own
env, as in a single-task dataset with the same seed.
"""
import concurrent.futures
import os
import time

import numpy as np

from unipi_jax import atomic, locks
from unipi_jax.data import generate, store, writer
from unipi_jax.envs import suites

TASKS_DIR = "tasks"
MIXED = "mixed"   # the manifest's "env" of a mixed dataset
# tasks written at once: while one task's last shards are compressed and its next task's
# first batch is made, the other keeps the device busy
DEFAULT_TASK_THREADS = 2


def task_episodes(episodes, tasks):
  """{task: episodes}: `episodes` split evenly, the first `episodes % len(tasks)` get one more."""
  n, extra = divmod(int(episodes), len(tasks))
  return {t: n + (i < extra) for i, t in enumerate(tasks)}


def make_envs(tasks, resolution, split=None):
  """{task: env} of a task list (suite or names, `suites.resolve`) at `resolution`; ValueError
  naming a task without demonstrations or whose episode length differs from the first's."""
  tasks = suites.resolve(tasks)
  envs = {t: generate.make_env(t, split, resolution) for t in tasks}
  first = tasks[0]
  for t, env in envs.items():
    env.check_demo_length(env.config.episode_length)
    if env.config.episode_length != envs[first].config.episode_length:
      raise ValueError(f"task {t!r} has episode_length={env.config.episode_length}, task "
                       f"{first!r} {envs[first].config.episode_length}; the tasks of one "
                       "dataset need the same episode length")
  return envs


def vocabulary(envs):
  """Sorted unique instructions of every goal of each env's split (the tokenizer's corpus
  beyond the demos: words of tasks without demos, e.g. the held-out test tasks)."""
  return sorted({env.instruction(g) for env in envs for g in env.goal_table()})


def generate_mixed(tasks, episodes, out_dir, resolution=(48, 64), seed=0, *, split=None,
                   vocab_tasks=(), **kwargs):
  """Builds the envs of `tasks` (`make_envs`) and writes the mixed dataset (`write_mixed`).

  `vocab_tasks` (a suite or names): tasks whose instructions join the manifest's
  "vocabulary" without demos (built for their goal tables only).
  """
  envs = make_envs(tasks, resolution, split)
  return write_mixed(envs, episodes, out_dir, seed, split=split,
                     extra_vocabulary=vocab_tasks_vocabulary(vocab_tasks, resolution), **kwargs)


def vocab_tasks_vocabulary(vocab_tasks, resolution):
  """`vocabulary` of the tasks `vocab_tasks` (a suite or names; empty: []), built for their
  goal tables only."""
  if not vocab_tasks:
    return []
  return vocabulary([generate.make_env(t, None, resolution) for t in suites.resolve(vocab_tasks)])


def _task_counts(caller, envs, episodes):
  """(tasks, `task_episodes`), or ValueError when there is no task or a task gets none."""
  tasks = list(envs)
  if not tasks:
    raise ValueError(f"{caller}: no tasks; expected at least one")
  counts = task_episodes(episodes, tasks)
  empty = [t for t, n in counts.items() if n < 1]
  if empty:
    raise ValueError(f"episodes={episodes} leaves none for task(s) {empty}; expected at least "
                     f"{len(tasks)} (one per task)")
  return tasks, counts


def predicted_episodes(envs, episodes, seed=0, *, split=None, episodes_per_shard=1024,
                       frame_stride=1, extra_vocabulary=()):
  """What `write_mixed(envs, episodes, _, seed, split=split, episodes_per_shard=...,
  frame_stride=..., extra_vocabulary=...)` will store, as training reads it (frames, actions,
  instruction, and the manifest's "vocabulary", which the tokenizer's corpus includes), without
  simulating anything: `generate.predicted_episodes` of the whole dataset, in the order the
  top manifest lists the shards (task 0's shard 0, task 1's shard 0, ..., task 0's shard 1).

  The frames and actions are zero views of the exact shapes and dtypes: those of the first
  task's traced batch function (a mixed dataset's tasks store the same arrays, or
  `write_mixed` raises); the instructions are each task's exact ones (host functions of seed
  and index, nothing traced).
  """
  tasks, counts = _task_counts("predicted_episodes", envs, episodes)
  if episodes_per_shard < 1:
    raise ValueError(f"episodes_per_shard={episodes_per_shard}; expected >= 1")
  first = generate.predicted_episodes(envs[tasks[0]], split, 1, seed, frame_stride=frame_stride)
  texts = {t: generate.predicted_instructions(env, split, counts[t], seed)
           for t, env in envs.items()}
  order = []
  for r in range(max(-(-n // episodes_per_shard) for n in counts.values())):
    for t in tasks:
      order.extend(texts[t][r * episodes_per_shard:(r + 1) * episodes_per_shard])
  n = len(order)
  return {"frames": generate.broadcast_zeros((n,) + first["frames"].shape[1:],
                                             first["frames"].dtype),
          "actions": generate.broadcast_zeros((n,) + first["actions"].shape[1:],
                                              first["actions"].dtype),
          "instruction": np.array(order),
          "vocabulary": manifest_vocabulary(envs, extra_vocabulary)}


def manifest_vocabulary(envs, extra_vocabulary=()):
  """The top manifest's "vocabulary": `vocabulary` of the tasks' envs and `extra_vocabulary`."""
  return sorted(set(vocabulary(envs.values())) | set(extra_vocabulary))


def _task_summary(name, m):
  return {"dir": f"{TASKS_DIR}/{name}", "episodes": m["episodes"], "split": m["split"],
          "success_rate": m.get("success_rate"), "env_config": m["config"]["env_config"],
          "num_shards": m["num_shards"], "goal_size": m["config"].get("goal_size")}


def compile_jobs(envs, counts, out_dir, seed, split, batch_size, overwrite=False,
                 frame_stride=1):
  """{task: (env, length, batch size, goals, frame_stride)}: the batch programs of the tasks
  still to generate (a task whose dataset under `out_dir` is complete needs none), each
  rendering every `frame_stride`-th frame only, checked (demo length, goals) before any
  compile."""
  jobs = {}
  for t, env in envs.items():
    part = os.path.join(out_dir, TASKS_DIR, t)
    if not overwrite and os.path.exists(os.path.join(part, store.MANIFEST)):
      if store.read_json(os.path.join(part, store.MANIFEST)).get("complete"):
        continue
    length = generate.check_demo_length(env, frame_stride)   # before any compile
    bs = generate.balanced_batch(counts[t], batch_size)   # the size write_episodes makes
    goals = generate.demo_goal_fn(env, seed, split)(np.arange(bs, dtype=np.int32))
    env.check_goals(goals)               # a task's bad goals fail before any compile
    jobs[t] = (env, length, bs, goals, frame_stride)
  return jobs


def start_compiles(envs, counts, out_dir, seed, split, batch_size, overwrite=False,
                   processes=0, frame_stride=1):
  """`generate.Programs` of `compile_jobs`: every task's program starts compiling now (in
  threads, or first in up to `processes` processes of their own), and each is handed out as
  soon as it is ready."""
  jobs = compile_jobs(envs, counts, out_dir, seed, split, batch_size, overwrite, frame_stride)
  return generate.Programs(jobs, processes=processes)


def compile_tasks(envs, counts, out_dir, seed, split, batch_size, overwrite=False,
                  processes=0, frame_stride=1):
  """The programs of `compile_jobs`, every one waited for (`generate.compile_batch_fns`):
  ({task: compiled fn}, seconds)."""
  jobs = compile_jobs(envs, counts, out_dir, seed, split, batch_size, overwrite, frame_stride)
  return generate.compile_batch_fns(jobs, processes=processes)


def write_mixed(envs, episodes, out_dir, seed=0, *, split=None, batch_size=64,
                episodes_per_shard=1024, overwrite=False, progress=True, compress=True,
                frame_stride=1, extra_vocabulary=(), writers=writer.DEFAULT_WRITERS,
                compile_processes=0, task_threads=DEFAULT_TASK_THREADS, timings=None):
  """Writes `episodes` demos of the tasks `envs` ({task name: env}) into one dataset.

  Resumable (a rerun continues each task where it stopped) and atomic; `overwrite` starts
  afresh. `split` None draws each task's goals from its config's split. The tasks' batch
  programs start compiling at once, in threads (`start_compiles`; with `compile_processes` >
  0 and a persistent compilation cache, first in that many processes of their own, which a
  GPU machine needs to compile several tasks at once), and each task is written as soon as
  its own program is ready, while the others still compile; `writers` threads write each
  task's shards while its next shard is generated, and `task_threads` tasks are written at
  once (each task's files are the same either way). A dict `timings` gets each task's
  "program_ready_s" and "written_s" (seconds from the compiles' start). Returns the manifest
  (its "tasks" hold each task's episodes, oracle success rate and env config).
  """
  tasks, counts = _task_counts("write_mixed", envs, episodes)
  writer.check_writers(writers)          # before the tasks' programs compile
  if isinstance(task_threads, bool) or not isinstance(task_threads, int) or task_threads < 1:
    raise ValueError(f"task_threads={task_threads!r}; expected an int >= 1 (tasks written at "
                     "once)")
  if not isinstance(compile_processes, int) or compile_processes < 0:
    raise ValueError(f"compile_processes={compile_processes!r}; expected an int >= 0")
  width = generate.instruction_width(envs.values())
  goal_width = max(int(env.goal_size) for env in envs.values())
  vocab = manifest_vocabulary(envs, extra_vocabulary)
  config = {"seed": seed, "tasks": tasks, "episodes_per_task": counts, "compress": compress,
            "frame_stride": frame_stride, "instruction_width": width, "goal_width": goal_width,
            "split": split, "episode_length": envs[tasks[0]].config.episode_length}
  os.makedirs(out_dir, exist_ok=True)
  with locks.DirLock(out_dir, "mixed dataset being written"):
    path = os.path.join(out_dir, store.MANIFEST)
    if os.path.exists(path) and not overwrite:
      old = store.load_manifest(out_dir)
      diff = writer.run_differences(old, MIXED, split or "default", config, episodes,
                              episodes_per_shard)
      if diff:
        raise ValueError(f"{out_dir} holds a different run ({diff}, as (found, requested)); "
                         "use another directory or overwrite it (generate_data --overwrite)")
      if old.get("complete"):
        return old
    start = store.new_manifest(env=MIXED, split=split or "default", config=config,
                               episodes=episodes, episodes_per_shard=episodes_per_shard, specs=None)
    atomic.write_json(path, start, sort_keys=True)
    t0 = time.perf_counter()
    programs = start_compiles(envs, counts, out_dir, seed, split, batch_size, overwrite,
                              processes=compile_processes, frame_stride=frame_stride)
    if len(programs) and progress:
      print(f"[mixed] the batch programs of {len(programs)} task(s) compiling at once; each "
            "task starts as its program is ready", flush=True)
    written_s = {}

    def write_task(t):
      fn = None
      if t in programs:
        fn = programs.get(t)
        if progress:
          print(f"[mixed] {t}: program ready at {programs.ready_s[t]:.1f} s", flush=True)
      m = generate.write_episodes(
          envs[t], t, split, counts[t], os.path.join(out_dir, TASKS_DIR, t), seed,
          batch_size=batch_size, episodes_per_shard=episodes_per_shard, overwrite=overwrite,
          progress=progress, compress=compress, frame_stride=frame_stride, task=t, width=width,
          goal_width=goal_width, batch_fn=fn, writers=writers)
      written_s[t] = time.perf_counter() - t0
      return m

    with programs:
      parts = _in_threads(write_task, tasks, task_threads)
    if timings is not None:
      timings.update(program_ready_s={t: round(programs.ready_s[t], 2) for t in tasks
                                      if t in programs.ready_s},
                     written_s={t: round(written_s[t], 2) for t in tasks if t in programs})
    if programs.ready_s and progress:
      print(f"[mixed] {episodes} episodes of {len(tasks)} task(s) written "
            f"{time.perf_counter() - t0:.1f} s after the compiles started (programs ready at "
            f"{min(programs.ready_s.values()):.1f}-{max(programs.ready_s.values()):.1f} s)",
            flush=True)
    manifest = _combine(start, parts, vocab)
    atomic.write_json(os.path.join(out_dir, store.SPLIT),
                      {"tasks": {t: store.read_json(os.path.join(out_dir, TASKS_DIR, t, store.SPLIT))
                                 for t in tasks}})
    atomic.write_json(path, manifest, sort_keys=True)
  return manifest


def _in_threads(fn, tasks, threads):
  """{task: fn(task)} in task order, up to `threads` tasks at once; the first failure (in task
  order) is raised once the running tasks have stopped, and tasks not started are not started."""
  if threads == 1 or len(tasks) == 1:
    return {t: fn(t) for t in tasks}
  pool = concurrent.futures.ThreadPoolExecutor(max_workers=min(threads, len(tasks)))
  try:
    futures = {t: pool.submit(fn, t) for t in tasks}
    return {t: futures[t].result() for t in tasks}
  finally:
    pool.shutdown(wait=True, cancel_futures=True)


def _combine(start, parts, vocab):
  """The complete top manifest from the tasks' manifests (shards interleaved by round)."""
  specs = None
  for t, m in parts.items():
    if specs is None:
      specs, first = m["arrays"], t
    elif m["arrays"] != specs:
      diff = sorted(k for k in set(specs) | set(m["arrays"]) if specs.get(k) != m["arrays"].get(k))
      raise store.CorruptDatasetError(f"task {t!r} stores arrays {diff} unlike task {first!r} "
                                      f"({[m['arrays'].get(k) for k in diff]} vs "
                                      f"{[specs.get(k) for k in diff]}); the tasks of one dataset "
                                      "need the same resolution, episode length and frame stride")
  shards = []
  for r in range(max(m["num_shards"] for m in parts.values())):
    for t, m in parts.items():
      if r < m["num_shards"]:
        shards.append(dict(m["shards"][r], file=f"{TASKS_DIR}/{t}/{m['shards'][r]['file']}"))
  total = sum(m["episodes"] for m in parts.values())
  successes = [e.get("successes") for e in shards]
  manifest = dict(start, arrays=specs, shards=shards, num_shards=len(shards), complete=True,
                  tasks={t: _task_summary(t, m) for t, m in parts.items()}, vocabulary=vocab)
  if all(s is not None for s in successes):
    manifest["success_rate"] = float(np.sum(successes)) / total
  return manifest
