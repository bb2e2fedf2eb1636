"""Batched demo generation: reset, oracle, step and render in one jitted scan.

Episode ``i`` of a dataset with seed ``s`` always uses the key
``fold_in(key(s), i)``, whatever the batch size or shard it falls in, so a
resumed or re-batched run writes identical episodes.
"""
import concurrent.futures
import dataclasses
import functools
import os
import threading
import time

import jax
import jax.numpy as jnp
import numpy as np

from unipi_jax.data import writer
from unipi_jax.envs import registry


COLLECT_MODES = ("scan", "carry")
MAX_INSTRUCTION = 96   # characters: the task interface's bound on `env.instruction`
TASK_WIDTH = 64        # characters of the "task" array of a mixed dataset's episodes


def episode(env, rng, goal, length, collect="scan", frame_stride=1):
  """One oracle episode for ``goal`` int32[G] as arrays (pure; vmap for batches).

  ``collect`` picks how per-step outputs are gathered: "scan" stacks them as the
  scan's outputs; "carry" writes them into buffers carried through the loop at a
  carried step counter (same values; a different XLA program, see BUILD.md).
  ``frame_stride`` k > 1 (with "scan"; k divides T) renders and keeps only the frames and
  qpos of steps 0, k, 2k, ..., T, at 1/k of the rendering (an outer scan over the kept steps,
  an inner one of k control steps): on the CPU byte for byte the every-step episode strided
  (tests/data/test_generate.py); a GPU may fuse the two programs differently.

  Returns dict: frames uint8[T/k+1, H, W, 3], actions float32[T, 7], qpos float32[T/k+1, 6]
  (arm joints), goal int32[G], success bool[].
  """
  if collect not in COLLECT_MODES:
    raise ValueError(f"collect={collect!r}; expected one of {COLLECT_MODES}")
  if frame_stride < 1 or length % frame_stride or (frame_stride > 1 and collect != "scan"):
    raise ValueError(f"frame_stride={frame_stride} with collect={collect!r}, length={length}: "
                     "expected >= 1 and a divisor of the length (> 1 only with 'scan')")
  state = env.reset(rng, goal)
  if frame_stride > 1:
    def control(s, _):
      a = env.oracle_action(s)
      return env.step(s, a), a

    def kept(s, _):
      out = (env.render(s), env.arm_qpos(s))
      s, acts = jax.lax.scan(control, s, None, length=frame_stride)
      return s, out + (acts,)

    final, (frames, qpos, actions) = jax.lax.scan(kept, state, None, length=length // frame_stride)
    actions = actions.reshape((length,) + actions.shape[2:])
    frames = jnp.concatenate([frames, env.render(final)[None]])
    qpos = jnp.concatenate([qpos, env.arm_qpos(final)[None]])
  elif collect == "scan":
    def body(s, _):
      a = env.oracle_action(s)
      return env.step(s, a), (env.render(s), env.arm_qpos(s), a)

    final, (frames, qpos, actions) = jax.lax.scan(body, state, None, length=length)
    frames = jnp.concatenate([frames, env.render(final)[None]])
    qpos = jnp.concatenate([qpos, env.arm_qpos(final)[None]])
  else:
    frame0, q0 = env.render(state), env.arm_qpos(state)
    bufs = (jnp.zeros((length + 1,) + frame0.shape, frame0.dtype),
            jnp.zeros((length + 1,) + q0.shape, q0.dtype), jnp.zeros((length, 7), jnp.float32))

    def body(carry, _):
      s, t, (f, q, acts) = carry
      a = env.oracle_action(s)
      put = lambda buf, x: jax.lax.dynamic_update_index_in_dim(buf, x.astype(buf.dtype), t, 0)
      return (env.step(s, a), t + 1, (put(f, env.render(s)), put(q, env.arm_qpos(s)),
                                      put(acts, a))), None

    (final, t, (frames, qpos, actions)), _ = jax.lax.scan(
        body, (state, jnp.int32(0), bufs), None, length=length)
    frames = jax.lax.dynamic_update_index_in_dim(frames, env.render(final), t, 0)
    qpos = jax.lax.dynamic_update_index_in_dim(qpos, env.arm_qpos(final), t, 0)
  return {"frames": frames, "actions": actions.astype(jnp.float32),
          "qpos": qpos.astype(jnp.float32), "goal": jnp.asarray(goal, jnp.int32),
          "success": env.success(final)}


@functools.lru_cache(maxsize=8)
def make_batch_fn(env, length, collect="scan", frame_stride=1):
  """``fn(seed_key, indices int32[B], goals int32[B, G]) -> dict`` = jit(vmap(episode)).

  Episode ``i`` runs from ``fold_in(seed_key, i)``. Cached per (env, length, collect,
  frame_stride), so that writing several datasets from one env compiles once; with
  ``frame_stride`` k > 1 it renders and returns every k-th frame only (`episode`).
  """
  def batch(key, indices, goals):
    keys = jax.vmap(lambda i: jax.random.fold_in(key, i))(indices)
    return jax.vmap(lambda k, g: episode(env, k, g, length, collect, frame_stride))(keys, goals)
  return jax.jit(batch)


def demo_goal_fn(env, seed, split=None):
  """Host ``indices -> int32[B, G]``: the env's demo goals (`env.demo_goals`); a ``split``
  other than ``env.config.split`` is passed on (paint_place draws from any of its splits)."""
  if split is None or split == env.config.split:
    return lambda idx: env.demo_goals(seed, idx)
  return lambda idx: env.demo_goals(seed, idx, split=split)


def instruction_width(envs):
  """The '<U' width of instruction strings for datasets of ``envs``: 64 while every instruction
  of their goal tables fits (paint_place's datasets keep their '<U64'), else 96. ValueError
  naming an instruction of ``MAX_INSTRUCTION`` characters or more."""
  longest = 0
  for env in envs:
    for g in env.goal_table():
      text = env.instruction(g)
      if len(text) >= MAX_INSTRUCTION:
        raise ValueError(f"{type(env).__name__}: instruction {text!r} has {len(text)} characters; "
                         f"expected fewer than {MAX_INSTRUCTION}")
      longest = max(longest, len(text))
  return 64 if longest <= 64 else MAX_INSTRUCTION


def make_success_fn(env, length=None):
  """``fn(seed_key, indices int32[B], goals int32[B, G]) -> bool[B]``, jitted: whether the
  oracle's episode of ``length`` steps (default: the config's) reaches its goal, without
  rendering. Episode ``i`` runs from ``fold_in(seed_key, i)``, as in ``make_batch_fn``, so
  its success is that of the same demo."""
  length = env.config.episode_length if length is None else length
  env.check_demo_length(length)

  def episode_success(key, goal):
    body = lambda s, _: (env.step(s, env.oracle_action(s)), None)
    final, _ = jax.lax.scan(body, env.reset(key, goal), None, length=length)
    return env.success(final)

  def batch(key, indices, goals):
    keys = jax.vmap(lambda i: jax.random.fold_in(key, i))(indices)
    return jax.vmap(episode_success)(keys, goals)
  return jax.jit(batch)


def parse_resolution(text):
  """'48x64' -> (48, 64) (height x width)."""
  try:
    h, w = (int(v) for v in str(text).lower().split("x"))
  except ValueError:
    raise ValueError(f"resolution {text!r}: expected HEIGHTxWIDTH, e.g. 48x64") from None
  if h < 1 or w < 1:
    raise ValueError(f"resolution {text!r}: height and width must be positive")
  return h, w


def check_demo_env(env_name):
  """ValueError unless environment `env_name` has demonstrations (an oracle and demo goals)."""
  if not registry.env_class(env_name).has_demos():
    ok = [n for n in registry.names() if registry.env_class(n).has_demos()]
    raise ValueError(f"--task {env_name!r}: this environment has no instructions (no seen/novel "
                     f"split) and no oracle, so no demonstrations can be generated from it; "
                     f"tasks with demonstrations: {ok}")


def make_env(env_name, split, resolution, **overrides):
  """Environment `env_name` at `resolution` ('48x64' or (h, w)); `split` None keeps its
  config's default split."""
  check_demo_env(env_name)
  h, w = parse_resolution(resolution) if isinstance(resolution, str) else resolution
  if split is not None:
    overrides["split"] = split
  return registry.make(env_name, height=h, width=w, **overrides)


def lower_batch_fn(env, length, batch_size, goals, frame_stride=1):
  """``make_batch_fn(env, length, frame_stride=frame_stride)`` lowered for batches of
  ``batch_size`` with goals like ``goals`` int[batch_size, G] (the shapes `dispatch_batch` calls
  it with; only the goals' shape enters the program)."""
  goals = np.asarray(goals, np.int32)
  if goals.ndim != 2 or goals.shape[0] != batch_size:
    raise ValueError(f"goals of shape {goals.shape}; expected [{batch_size}, goal_size]")
  return make_batch_fn(env, length, "scan", frame_stride).lower(
      jax.random.key(0), jnp.zeros((batch_size,), jnp.int32), jnp.asarray(goals))


def compile_batch_fn(env, length, batch_size, goals, frame_stride=1):
  """`lower_batch_fn` compiled ahead of time. XLA's compilation releases Python's lock, so
  several tasks' programs compile at once in threads (`compile_batch_fns`)."""
  return lower_batch_fn(env, length, batch_size, goals, frame_stride).compile()


def compile_batch_fns(jobs, threads=None, processes=0):
  """{name: compiled batch fn} of ``jobs`` {name: (env, length, batch_size, goals[,
  frame_stride])} (`compile_batch_fn`), compiled in up to ``threads`` threads at once
  (default: one per job, at most the CPU count); returns (fns, seconds): `Programs`, every
  program waited for.

  With ``processes`` > 0 (and JAX's persistent compilation cache on), the jobs of built-in
  environments (`registry.BUILTIN`, which a fresh interpreter has) compile first in up to
  that many spawned processes into the cache, while this process lowers them; this process
  then loads them from the cache. On a GPU machine 11 CLIPort programs in threads of one
  process had none finished after 9 minutes, where processes finished ten in 7.5 minutes (both
  with the renderer then unrolled over the packing scenes' 288 geoms; BUILD.md section 5). A job
  a process could not compile compiles here."""
  t0 = time.perf_counter()
  if not jobs:
    return {}, 0.0
  threads = threads or min(len(jobs), os.cpu_count() or 1)
  with Programs(jobs, threads, processes) as programs:
    with concurrent.futures.ThreadPoolExecutor(max_workers=threads) as pool:
      fns = dict(zip(jobs, pool.map(programs.get, jobs)))
  return fns, time.perf_counter() - t0


class Programs:
  """The batch programs of ``jobs`` (as `compile_batch_fns` takes them), all started compiling
  at once, each handed out by `get` as soon as it is ready: a task can run while the others
  still compile.

  ``processes`` > 0 (with the persistent cache on): the built-in environments' programs compile
  in spawned processes (`compile_batch_fns`) while one thread of this process lowers every job
  in order; `get(name)` waits for its lowering and its process only, then loads the program
  from the cache (or compiles it
  there, for a job no process took or one whose process failed). Otherwise every program
  compiles at once in up to ``threads`` threads (default one per job, at most the CPU count),
  and `get` waits for its own. ``ready_s[name]``: seconds from the start to the program being
  ready. Use as a context manager (or `close`): leaving stops the compiles not yet started."""

  def __init__(self, jobs, threads=None, processes=0):
    if processes < 0:
      raise ValueError(f"processes={processes}; expected >= 0")
    self._jobs, self._fns, self.ready_s = dict(jobs), {}, {}
    self._locks = {name: threading.Lock() for name in self._jobs}
    self._t0 = time.perf_counter()
    self._procs, self._pool, self._futures, self._lowered = None, None, {}, {}
    if processes and self._jobs:
      self._procs = _spawn_compiles(self._jobs, processes)
    if self._procs is not None:   # one thread lowers every job, in order, while they compile
      self._pool = concurrent.futures.ThreadPoolExecutor(max_workers=1)
      self._lowered = {name: self._pool.submit(lower_batch_fn, *job)
                       for name, job in self._jobs.items()}
    elif self._jobs:
      self._pool = concurrent.futures.ThreadPoolExecutor(
          max_workers=threads or min(len(self._jobs), os.cpu_count() or 1))
      self._futures = {name: self._pool.submit(compile_batch_fn, *job)
                       for name, job in self._jobs.items()}

  @classmethod
  def ready(cls, fns):
    """Programs already compiled ({name: fn}), handed out as they are."""
    programs = cls({})
    programs._fns = dict(fns)
    programs._locks = {name: threading.Lock() for name in fns}
    programs.ready_s = {name: 0.0 for name in fns}
    return programs

  def __contains__(self, name):
    return name in self._locks

  def __len__(self):
    return len(self._locks)

  def get(self, name):
    """The compiled program of job `name`, once it is ready (thread-safe; compiled once)."""
    with self._locks[name]:
      if name not in self._fns:
        if self._procs is not None:
          lowered = self._lowered[name].result()         # lowered while its process compiles
          _, futures = self._procs
          if name in futures:
            _join_compiles({name: futures[name]})
          self._fns[name] = lowered.compile()            # from the cache the process filled
        else:
          self._fns[name] = self._futures[name].result()
        self.ready_s[name] = time.perf_counter() - self._t0
      return self._fns[name]

  def close(self):
    """Stops the compiles not yet started and waits for those running (idempotent)."""
    for pool in (self._pool, self._procs[0] if self._procs else None):
      if pool is not None:
        pool.shutdown(wait=True, cancel_futures=True)

  def __enter__(self):
    return self

  def __exit__(self, *exc):
    self.close()


def _builtin_name(name, env):
  return name in registry.BUILTIN and type(env) is registry.BUILTIN[name]


def _spawn_compiles(jobs, processes):
  """(pool, {name: future}) of the jobs that compile in processes of their own, or None when
  no job can (no persistent cache, or no job of a built-in environment)."""
  cache = jax.config.jax_compilation_cache_dir
  todo = {n: j for n, j in jobs.items() if _builtin_name(n, j[0])}
  if not cache or not todo:
    return None
  import multiprocessing
  from unipi_jax import cpu_linalg
  pool = concurrent.futures.ProcessPoolExecutor(
      max_workers=min(processes, len(todo)), mp_context=multiprocessing.get_context("spawn"),
      initializer=_compile_process_init)
  settings = (cache, float(jax.config.jax_persistent_cache_min_compile_time_secs),
              cpu_linalg.applied())
  futures = {}
  for name, (env, length, batch_size, goals, *stride) in todo.items():
    goal_size = int(np.asarray(goals).shape[1])
    futures[name] = pool.submit(_compile_in_process, name, _config_overrides(env.config),
                                int(length), int(batch_size), goal_size, *settings,
                                int(stride[0]) if stride else 1)
  return pool, futures


def _config_overrides(config):
  """{field: value} where `config` differs from its class's defaults (e.g. height, width,
  split): what `registry.make` needs to build the same env. Not `dataclasses.asdict`, which
  turns nested dataclasses (a scene's object shapes) into dicts, nor the config object, whose
  class a task variant may define at run time (not importable, so not sent to a process)."""
  default = type(config)()
  return {f.name: getattr(config, f.name) for f in dataclasses.fields(config)
          if getattr(config, f.name) != getattr(default, f.name)}


def _join_compiles(futures):
  for name, f in futures.items():
    try:
      f.result()
    except Exception as e:   # noqa: BLE001 - compiled here instead (compile_batch_fns)
      print(f"[generate] the process compiling {name!r} failed ({type(e).__name__}: {e}); "
            "compiling it here", flush=True)


def _compile_process_init():
  # memory on demand: a compile needs little, and a preallocating process would take most of
  # the accelerator from the one that runs the programs
  os.environ["XLA_PYTHON_CLIENT_PREALLOCATE"] = "false"


def _compile_in_process(name, config, length, batch_size, goal_size, cache, min_compile_s,
                        xla_linalg, frame_stride=1):
  """A spawned process's job: the batch program of built-in env `name` with config overrides
  `config`, compiled into the persistent cache `cache` (lowered as the parent lowers it)."""
  jax.config.update("jax_compilation_cache_dir", cache)
  jax.config.update("jax_persistent_cache_min_compile_time_secs", min_compile_s)
  if xla_linalg:
    from unipi_jax import cpu_linalg
    cpu_linalg.use_xla_linalg_on_cpu()
  env = registry.make(name, **config)
  t0 = time.perf_counter()
  compile_batch_fn(env, length, batch_size, np.zeros((batch_size, goal_size), np.int32),
                   frame_stride)
  return time.perf_counter() - t0


class BatchedEpisodes:
  """Episodes by index range, generated in whole batches of ``batch_size`` (`dispatch_batch`):
  a batch larger than a shard serves the next shards from its surplus instead of being
  made again (episode i depends on i alone, so any batching gives the same episodes).
  Holds one batch on the host.

  With ``end`` (the episodes stop there), the batch after the one just made is dispatched
  before that one is copied to the host: the device makes it while the host copies, packs
  and writes the current one (two batches' outputs are on the device at once). A prefetched
  batch that is not the next one asked for is dropped and made again where asked."""

  def __init__(self, batch_fn, key, goal_fn, batch_size, end=None):
    self._args = (batch_fn, key, goal_fn)
    self.batch_size = int(batch_size)
    self._end = end
    self._lo, self._arrays = 0, None       # the held batch: episodes _lo .. _lo+batch_size-1
    self._ahead = None                     # (start, device outputs) dispatched ahead
    self.batches = 0                       # batches dispatched so far
    self.prefetched = 0                    # of which were dispatched ahead and used

  def _dispatch(self, start):
    self.batches += 1
    return dispatch_batch(*self._args, start, self.batch_size)

  def _make(self, pos):
    if self._ahead is not None and self._ahead[0] == pos:
      out, self.prefetched = self._ahead[1], self.prefetched + 1
    else:
      out = self._dispatch(pos)
    self._ahead = None
    nxt = pos + self.batch_size
    if self._end is not None and nxt < self._end:
      self._ahead = (nxt, self._dispatch(nxt))   # runs while `out` is copied out
    return to_host(out)

  def take(self, start, count):
    """Episodes ``start .. start+count-1`` as numpy arrays."""
    parts, pos, end = [], start, start + count
    while pos < end:
      if self._arrays is None or not self._lo <= pos < self._lo + self.batch_size:
        self._arrays = None                # the held batch goes before the next one lands
        self._lo, self._arrays = pos, self._make(pos)
      stop = min(end, self._lo + self.batch_size)
      parts.append({k: v[pos - self._lo:stop - self._lo] for k, v in self._arrays.items()})
      pos = stop
    if len(parts) == 1:
      return parts[0]
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


def balanced_batch(episodes, batch_size):
  """The batch size that makes ``episodes`` in as few batches of at most ``batch_size`` as
  possible, with the least surplus: 18182 episodes at most 4096 a batch are 5 batches of 3637
  (18185 made), not 5 of 4096 (20480 made, the last batch more than half surplus)."""
  episodes, batch_size = int(episodes), int(batch_size)
  if episodes < 1 or batch_size < 1:
    raise ValueError(f"episodes={episodes}, batch_size={batch_size}; expected both >= 1")
  return -(-episodes // -(-episodes // batch_size))


def dispatch_batch(batch_fn, key, goal_fn, start, batch_size):
  """One batch, episodes ``start .. start+batch_size-1``, dispatched: its device outputs,
  not waited for."""
  idx = np.arange(start, start + batch_size, dtype=np.int32)
  return batch_fn(key, jnp.asarray(idx), jnp.asarray(goal_fn(idx)))


def to_host(out):
  """A batch's device outputs as numpy arrays (waits for them)."""
  return {k: np.asarray(v) for k, v in jax.device_get(out).items()}


def to_shard(arrays, seed, start, frame_stride=1, *, instruction, width=64, task=None,
             goal_width=None):
  """Adds instruction text (``instruction(goal) -> str``, stored as '<U{width}'), seed and
  episode index, and with ``task`` the task name of every episode; keeps every
  ``frame_stride``-th frame/qpos. ``goal_width`` pads the stored goals with -1 to that
  many columns (the tasks of a mixed dataset have goals of different sizes)."""
  n = arrays["goal"].shape[0]
  arrays = dict(arrays, frames=arrays["frames"][:, ::frame_stride],
                qpos=arrays["qpos"][:, ::frame_stride])
  text = [instruction(g) for g in arrays["goal"]]
  goal = arrays["goal"].astype(np.int32)
  if goal_width is not None:
    if goal_width < goal.shape[1]:
      raise ValueError(f"goal_width={goal_width} is narrower than the goals ({goal.shape[1]})")
    goal = np.pad(goal, ((0, 0), (0, goal_width - goal.shape[1])), constant_values=-1)
  out = dict(arrays, instruction=np.array(text, f"<U{width}"),
             seed=np.full(n, seed, np.int64), episode=np.arange(start, start + n, dtype=np.int64),
             goal=goal, success=arrays["success"].astype(bool))
  if task is not None:
    out["task"] = np.full(n, task, f"<U{TASK_WIDTH}")
  return out


def generate(env_name, split, episodes, out_dir, resolution=(48, 64), seed=0, *, batch_size=64,
             episodes_per_shard=1024, overwrite=False, progress=True, compress=True, frame_stride=1,
             writers=writer.DEFAULT_WRITERS, **overrides):
  """Generates ``episodes`` oracle demos of ``split`` into ``out_dir`` (resumable).

  ``frame_stride`` > 1 stores only frames/qpos 0, k, 2k, ... (actions stay per step), e.g. 4
  for the 20-frame temporal super-resolution level, which also contains the stride-8 level.
  Returns the manifest dict (with the oracle success rate under "success_rate").
  """
  env = make_env(env_name, split, resolution, **overrides)
  return write_episodes(env, env_name, split, episodes, out_dir, seed, batch_size=batch_size,
                        episodes_per_shard=episodes_per_shard, overwrite=overwrite,
                        progress=progress, compress=compress, frame_stride=frame_stride,
                        writers=writers)


def check_demo_length(env, frame_stride=1):
  """The demo episode length of `env`, checked: the env can make demos of its length, and
  `frame_stride` divides it."""
  length = getattr(env.config, "episode_length", 0)   # a bare scene has none (nor an oracle)
  env.check_demo_length(length)
  if frame_stride < 1 or length % frame_stride:
    raise ValueError(f"frame_stride={frame_stride} must be >= 1 and divide episode_length={length}")
  return length


def _demo_length_and_split(env, split, frame_stride):
  """(episode length, split) of the demos of `env`, checked (`check_demo_length`); None is
  the env's own split."""
  return check_demo_length(env, frame_stride), (env.config.split if split is None else split)


def predicted_episodes(env, split, episodes, seed=0, *, frame_stride=1):
  """What `write_episodes(env, _, split, episodes, _, seed, frame_stride=...)` will store, as
  training reads it (frames, actions, instruction), without simulating anything.

  The frames and actions are zeros of the exact shapes and dtypes (read-only broadcast
  views: no memory), from the traced shapes of the demo batch function; the instructions
  are exact (the demo goals are a host function of seed and index). A training program
  compiled on these is the one compiled on the real demos, so it can be compiled while the
  demos are still being generated (the main job's `train_compile` stage).
  """
  length, split = _demo_length_and_split(env, split, frame_stride)
  goals = _predicted_goals(env, split, episodes, seed)
  one = jax.eval_shape(make_batch_fn(env, length), jax.random.key(seed),
                       jnp.zeros((1,), jnp.int32), jnp.asarray(goals[:1]))
  frames, actions = one["frames"], one["actions"]
  steps = (frames.shape[1] - 1) // frame_stride + 1          # frames[:, ::frame_stride]
  return {"frames": broadcast_zeros((episodes, steps) + frames.shape[2:], frames.dtype),
          "actions": broadcast_zeros((episodes,) + actions.shape[1:], actions.dtype),
          "instruction": np.array([env.instruction(g) for g in goals])}


def broadcast_zeros(shape, dtype):
  """A read-only zeros array of `shape` that holds no memory (a broadcast view)."""
  return np.broadcast_to(np.zeros((), dtype), shape)


def _predicted_goals(env, split, episodes, seed):
  if episodes < 1:
    raise ValueError(f"episodes={episodes}; expected >= 1")
  return np.asarray(demo_goal_fn(env, seed, split)(np.arange(episodes, dtype=np.int32)))


def predicted_instructions(env, split, episodes, seed=0):
  """The instructions of `predicted_episodes` alone (nothing traced: a host function of the
  seed and the episode index); `split` None is the env's own."""
  _, split = _demo_length_and_split(env, split, 1)
  return np.array([env.instruction(g) for g in _predicted_goals(env, split, episodes, seed)])


def write_episodes(env, env_name, split, episodes, out_dir, seed=0, *, batch_size=64,
                   episodes_per_shard=1024, overwrite=False, progress=True, compress=True,
                   frame_stride=1, task=None, width=None, goal_width=None, batch_fn=None,
                   writers=writer.DEFAULT_WRITERS):
  """``generate`` for an already built env (its compiled batch function is reused).

  ``split`` None draws from ``env.config.split``. ``task`` (a mixed dataset's part) stores the
  task name in every episode; ``width`` fixes the instruction strings' '<U' width (default
  `instruction_width([env])`); ``goal_width`` pads the stored goals with -1 to that many
  columns (recorded with the env's own ``goal_size`` in the manifest's config). ``batch_fn``:
  the env's batch function already compiled (`compile_batch_fn` at ``balanced_batch(episodes,
  batch_size)``, the size the episodes are made in, and this ``frame_stride``: it renders the
  kept frames only). ``writers``
  threads compress and write shards while the next batch is made (`writer.write_dataset`,
  `BatchedEpisodes` with ``end``).
  """
  length, split = _demo_length_and_split(env, split, frame_stride)
  writer.check_writers(writers)
  if batch_size < 1:
    raise ValueError(f"batch_size must be >= 1, got {batch_size}")
  batch_size = balanced_batch(episodes, batch_size)
  goal_fn = demo_goal_fn(env, seed, split)
  env.check_goals(goal_fn(np.arange(batch_size)))   # a task's bad goals fail before the compile
  width = instruction_width([env]) if width is None else width
  batch_fn = make_batch_fn(env, length, "scan", frame_stride) if batch_fn is None else batch_fn
  key = jax.random.key(seed)
  config = {"seed": seed, "env_config": _jsonable(dataclasses.asdict(env.config)),
            "episode_length": length, "compress": compress, "frame_stride": frame_stride}
  if hasattr(env.config, "split_seed"):
    config["split_seed"] = env.config.split_seed
  if task is not None:
    config["task"] = task
  if goal_width is not None:
    config.update(goal_width=int(goal_width), goal_size=int(env.goal_size))

  # renders the kept frames only; the next batch is made while this one is written
  batches = BatchedEpisodes(batch_fn, key, goal_fn, batch_size, end=episodes)
  kept = length // frame_stride + 1

  def make_shard(index, n):
    start = index * episodes_per_shard
    arrays = batches.take(start, n)
    if arrays["frames"].shape[1] != kept:
      raise ValueError(f"the batch function returned {arrays['frames'].shape[1]} frames per "
                       f"episode; expected {kept} (frame_stride={frame_stride} of {length} steps: "
                       "compile it with this frame_stride)")
    return to_shard(arrays, seed, start, 1, instruction=env.instruction, width=width, task=task,
                    goal_width=goal_width)

  return writer.write_dataset(out_dir, make_shard, env=env_name, split=split, config=config,
                              episodes=episodes, episodes_per_shard=episodes_per_shard,
                              split_info=env.split_info(), overwrite=overwrite, progress=progress,
                              writers=writers)


def _jsonable(d):
  return {k: (list(v) if isinstance(v, tuple) else v) for k, v in d.items()}
