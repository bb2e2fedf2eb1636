"""Batched demo generation: reset, oracle, step and render in one jitted scan.

Episode ``i`` of a dataset with seed ``s`` always uses the key
``fold_in(key(s), i)``, whatever the batch size or shard it falls in, so a
resumed or re-batched run writes identical episodes.
"""
import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from unipi_jax.data import writer
from unipi_jax.envs import registry
from unipi_jax.envs.tasks.paint_place import language


COLLECT_MODES = ("scan", "carry")


def episode(env, rng, goal, length, collect="scan"):
  """One oracle episode for ``goal`` int32[4] as arrays (pure; vmap for batches).

  ``collect`` picks how per-step outputs are gathered: "scan" stacks them as the
  scan's outputs; "carry" writes them into buffers carried through the loop at a
  carried step counter (same values; a different XLA program, see BUILD.md).

  Returns dict: frames uint8[T+1, H, W, 3], actions float32[T, 7], qpos float32[T+1, 6]
  (arm joints), goal int32[4], success bool[].
  """
  if collect not in COLLECT_MODES:
    raise ValueError(f"collect={collect!r}; expected one of {COLLECT_MODES}")
  state = env.reset(rng, goal)
  if collect == "scan":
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
          "qpos": qpos.astype(jnp.float32), "goal": state.task.goal, "success": env.success(final)}


@functools.lru_cache(maxsize=8)
def make_batch_fn(env, length, collect="scan"):
  """``fn(seed_key, indices int32[B], goals int32[B, 4]) -> dict`` = jit(vmap(episode)).

  Episode ``i`` runs from ``fold_in(seed_key, i)``. Cached per (env, length, collect),
  so that writing several datasets from one env compiles once.
  """
  def batch(key, indices, goals):
    keys = jax.vmap(lambda i: jax.random.fold_in(key, i))(indices)
    return jax.vmap(lambda k, g: episode(env, k, g, length, collect))(keys, goals)
  return jax.jit(batch)


def sample_goals(goals, place_fraction, seed, indices):
  """Goals of episodes ``indices``: Place with prob ``place_fraction``, uniform within a kind.

  Deterministic per (seed, episode index), independent of batching.
  """
  place, rel = language.by_kind(goals)
  out = np.empty((len(indices), language.GOAL_SIZE), np.int32)
  for j, i in enumerate(indices):
    rng = np.random.default_rng([seed, int(i), 1])
    pool = place if len(rel) == 0 or (len(place) and rng.random() < place_fraction) else rel
    out[j] = pool[rng.integers(len(pool))]
  return out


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
  """ValueError unless environment `env_name` has instructions (a seen/novel split) for demos."""
  if not hasattr(registry.make_config(env_name), "split"):
    ok = [n for n in registry.names() if hasattr(registry.make_config(n), "split")]
    raise ValueError(f"--task {env_name!r}: this environment has no instructions (no seen/novel "
                     f"split) and no oracle, so no demonstrations can be generated from it; "
                     f"tasks with demonstrations: {ok}")


def make_env(env_name, split, resolution, **overrides):
  check_demo_env(env_name)
  h, w = parse_resolution(resolution) if isinstance(resolution, str) else resolution
  return registry.make(env_name, split=split, height=h, width=w, **overrides)


def host_batch(batch_fn, key, goal_fn, start, count, batch_size):
  """Episodes ``start .. start+count-1`` as numpy arrays, in batches of ``batch_size``."""
  parts = []
  for s in range(start, start + count, batch_size):
    idx = np.arange(s, s + batch_size, dtype=np.int32)  # the last batch is padded, then cut
    out = jax.device_get(batch_fn(key, jnp.asarray(idx), jnp.asarray(goal_fn(idx))))
    n = min(batch_size, start + count - s)
    parts.append({k: np.asarray(v)[:n] for k, v in out.items()})
  return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


def to_shard(arrays, seed, start, frame_stride=1):
  """Adds instruction text, seed and episode index; keeps every ``frame_stride``-th frame/qpos."""
  n = arrays["goal"].shape[0]
  arrays = dict(arrays, frames=arrays["frames"][:, ::frame_stride],
                qpos=arrays["qpos"][:, ::frame_stride])
  text = [language.instruction_text(g) for g in arrays["goal"]]
  return dict(arrays, instruction=np.array(text, f"<U{language.MAX_LEN}"),
              seed=np.full(n, seed, np.int64), episode=np.arange(start, start + n, dtype=np.int64),
              goal=arrays["goal"].astype(np.int32), success=arrays["success"].astype(bool))


def generate(env_name, split, episodes, out_dir, resolution=(48, 64), seed=0, *, batch_size=64,
             episodes_per_shard=1024, overwrite=False, progress=True, compress=True, frame_stride=1,
             **overrides):
  """Generates ``episodes`` oracle demos of ``split`` into ``out_dir`` (resumable).

  ``frame_stride`` > 1 stores only frames/qpos 0, k, 2k, ... (actions stay per step), e.g. 4
  for the 20-frame temporal super-resolution level, which also contains the stride-8 level.
  Returns the manifest dict (with the oracle success rate under "success_rate").
  """
  env = make_env(env_name, split, resolution, **overrides)
  return write_episodes(env, env_name, split, episodes, out_dir, seed, batch_size=batch_size,
                        episodes_per_shard=episodes_per_shard, overwrite=overwrite,
                        progress=progress, compress=compress, frame_stride=frame_stride)


def write_episodes(env, env_name, split, episodes, out_dir, seed=0, *, batch_size=64,
                   episodes_per_shard=1024, overwrite=False, progress=True, compress=True,
                   frame_stride=1):
  """``generate`` for an already built env (its compiled batch function is reused)."""
  length = getattr(env.config, "episode_length", 0)   # a bare scene has none (nor an oracle)
  env.check_demo_length(length)
  if frame_stride < 1 or length % frame_stride:
    raise ValueError(f"frame_stride={frame_stride} must be >= 1 and divide episode_length={length}")
  if batch_size < 1:
    raise ValueError(f"batch_size must be >= 1, got {batch_size}")
  goals = env.split.goals(split) if split != "all" else language.all_goals()
  batch_size = min(batch_size, episodes)
  batch_fn = make_batch_fn(env, length)
  key = jax.random.key(seed)
  goal_fn = lambda idx: sample_goals(goals, env.config.place_fraction, seed, idx)
  config = {"seed": seed, "env_config": _jsonable(dataclasses.asdict(env.config)),
            "episode_length": length, "compress": compress, "split_seed": env.split.seed,
            "frame_stride": frame_stride}

  def make_shard(index, n):
    start = index * episodes_per_shard
    return to_shard(host_batch(batch_fn, key, goal_fn, start, n, batch_size), seed, start, frame_stride)

  return writer.write_dataset(out_dir, make_shard, env=env_name, split=split, config=config,
                              episodes=episodes, episodes_per_shard=episodes_per_shard,
                              lang_split=env.split, overwrite=overwrite, progress=progress)


def _jsonable(d):
  return {k: (list(v) if isinstance(v, tuple) else v) for k, v in d.items()}
