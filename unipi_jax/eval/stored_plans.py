"""Plans stored by one evaluation, executed again by another inverse dynamics or executor.

On a CPU the planner costs nearly all of an evaluation (about 15 s a plan on two
cores); the inverse dynamics and the executor cost little. An open-loop UniPi
evaluation run with `save_plans` writes every plan it made, as the sampler made
it (float32, what the inverse dynamics read), beside its results:

  OUT/plans-<split>.npz   goal int32[N, G], keys uint32[N, 2] (the episode keys'
                          data), plans float32[N, T, H, W, 3], num_actions

The "plans" policy (`eval.policies`) then runs the same scenes again with any
inverse dynamics run and executor settings, reading each episode's plan instead
of sampling one: `video_episodes` from the same reset, exactly as the open-loop
episode executed it. With the same IDM and executor it reproduces the stored
evaluation (a test checks the controls are identical), so a sweep of IDMs or
suction thresholds over stored scenes costs minutes, not the planner's hours.

The scenes are the stored ones: `check_matches` refuses an evaluation whose
instructions or episode keys (seed, episodes, splits) are not those stored,
naming the file and what differs.
"""
from __future__ import annotations

import io
import os
from typing import Optional, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from unipi_jax import atomic
from unipi_jax.eval import rollout as rollout_lib

FILE = "plans-{split}.npz"
KEYS = ("goal", "keys", "plans", "num_actions")


def path(directory: str, split: Optional[str]) -> str:
  """The plan file of `split` (None: the env's own split, reported as "all")."""
  return os.path.join(directory, FILE.format(split="all" if split is None else split))


def write(directory: str, split: Optional[str], goal, keys, plans, num_actions: int) -> str:
  """Writes the plans of one split atomically; returns the file's path.

  goal int[N, G]; keys: the N episode keys (typed PRNG keys or their uint32 data
  [N, 2]); plans float[N, 1, T, H, W, 3] (one open-loop plan per episode) or
  float[N, T, H, W, 3].
  """
  plans = np.asarray(plans)
  if plans.ndim == 6:
    if plans.shape[1] != 1:
      raise ValueError(f"plans {plans.shape}: {plans.shape[1]} plans an episode; only open-loop "
                       "evaluations (one plan an episode) can be stored")
    plans = plans[:, 0]
  if plans.ndim != 5 or not np.issubdtype(plans.dtype, np.floating):
    raise ValueError(f"plans {plans.shape} {plans.dtype}: expected float[N, T, H, W, 3] "
                     "(evaluate with float_plans)")
  goal = np.asarray(goal, np.int32)
  keys = key_data(keys)
  if not len(goal) == len(keys) == len(plans):
    raise ValueError(f"{len(goal)} goals, {len(keys)} keys and {len(plans)} plans; expected one "
                     "of each per episode")
  buf = io.BytesIO()
  np.savez(buf, goal=goal, keys=keys, plans=plans.astype(np.float32),
           num_actions=np.int32(num_actions))
  out = path(directory, split)
  atomic.write_bytes(out, buf.getvalue())
  return out


def _existing(directory: str, split: Optional[str]) -> str:
  """The plan file of `split`; FileNotFoundError naming it when there is none."""
  p = path(directory, split)
  if not os.path.exists(p):
    raise FileNotFoundError(f"{p} not found: no stored plans of split {split!r} (evaluate "
                            "open loop with --save_plans first)")
  return p


def key_data(keys) -> np.ndarray:
  """uint32[N, 2] of typed PRNG keys (or of their data, passed through)."""
  if isinstance(keys, jax.Array) and jnp.issubdtype(keys.dtype, jax.dtypes.prng_key):
    keys = jax.random.key_data(keys)
  keys = np.asarray(keys)
  if keys.ndim != 2 or keys.dtype != np.uint32:
    raise ValueError(f"episode keys {keys.shape} {keys.dtype}: expected PRNG keys or uint32[N, 2]")
  return keys


def load(directory: str, splits: Optional[Sequence[Optional[str]]] = None) -> dict:
  """{"goal", "keys", "plans", "num_actions", "files"} of `splits`' files (None: every plan
  file in `directory`), concatenated."""
  if splits is None:
    names = sorted(f for f in (os.listdir(directory) if os.path.isdir(directory) else [])
                   if f.startswith("plans-") and f.endswith(".npz"))
    if not names:
      raise FileNotFoundError(f"{directory} holds no stored plans (plans-<split>.npz; evaluate "
                              "open loop with --save_plans first)")
    splits = [n[len("plans-"):-len(".npz")] for n in names]
  parts = []
  for split in splits:
    p = _existing(directory, split)
    try:
      with np.load(p) as z:
        part = {k: z[k] for k in KEYS}
    except (OSError, ValueError, KeyError) as e:
      raise ValueError(f"{p} is not a plan file ({type(e).__name__}: {e}); expected the arrays "
                       f"{KEYS}") from None
    parts.append((p, part))
  counts = {int(part["num_actions"]) for _, part in parts}
  shapes = {part["plans"].shape[1:] for _, part in parts}
  if len(counts) > 1 or len(shapes) > 1:
    raise ValueError(f"{[p for p, _ in parts]}: the files disagree (num_actions {sorted(counts)}, "
                     f"plan shapes {sorted(shapes)})")
  return {"goal": np.concatenate([part["goal"] for _, part in parts]),
          "keys": np.concatenate([part["keys"] for _, part in parts]),
          "plans": np.concatenate([part["plans"] for _, part in parts]),
          "num_actions": counts.pop(), "files": [p for p, _ in parts]}


def check_matches(directory: str, env, splits: Sequence[Optional[str]], episodes: int,
                  seed: int) -> None:
  """ValueError unless the evaluation (`splits`, `episodes`, `seed`, the harness's instruction
  draw and episode keys) runs exactly the stored episodes, naming the file; before any compile."""
  for i, split in enumerate(splits):
    p = _existing(directory, split)
    with np.load(p) as z:
      goal, keys = z["goal"], z["keys"]
    split_seed = rollout_lib.split_seed(seed, split, i)     # harness.evaluate's seeding
    drawn = rollout_lib.draw_goals(env, split, episodes, split_seed)
    want = key_data(rollout_lib.episode_keys(split_seed, np.arange(episodes)))
    if len(goal) != episodes or not np.array_equal(goal, drawn) or not np.array_equal(keys, want):
      raise ValueError(f"{p} holds {len(goal)} other episodes than this evaluation's ({episodes} "
                       f"episodes, seed {seed}, split {split!r} at position {i}); evaluate with "
                       "the stored run's --seed, --episodes and --splits")


def lookup(table_keys: jax.Array, table_plans: jax.Array, keys: jax.Array) -> jax.Array:
  """The stored plan of each episode key: float[B, T, H, W, 3] (jittable). A key that is not
  stored (the padding of a last batch) gets the first plan; its episode is dropped."""
  data = jax.random.key_data(keys)                                   # [B, 2]
  hit = jnp.all(table_keys[None] == data[:, None], axis=-1)          # [B, M]
  return table_plans[jnp.argmax(hit, axis=1)]


def episode_fn(env, idm_apply, idm_params, execution, stored: dict,
               num_actions: Optional[int] = None) -> rollout_lib.BoundJit:
  """jit((goal, keys) -> Rollout) executing the stored plans of `stored` (`load`) with this
  inverse dynamics and executor; the table and `idm_params` bound."""
  n = int(num_actions or stored["num_actions"])
  if not 1 <= n <= stored["plans"].shape[1]:
    raise ValueError(f"num_actions={n}; the stored plans have {stored['plans'].shape[1]} frames")
  if n * execution.frame_stride > env.config.episode_length:
    raise ValueError(f"num_actions={n} x frame_stride={execution.frame_stride} exceeds "
                     f"episode_length={env.config.episode_length}")
  h, w = env.config.height, env.config.width
  if stored["plans"].shape[2:] != (h, w, 3):
    raise ValueError(f"stored plans of {stored['plans'].shape[2:]} frames; the env renders "
                     f"{(h, w, 3)}")

  def run(table_keys, table_plans, p, goal, keys):
    video = lookup(table_keys, table_plans, keys)[:, :n]
    return rollout_lib.video_episodes(env, idm_apply, p, goal, keys, video, execution=execution)

  table = (jnp.asarray(stored["keys"]), jnp.asarray(stored["plans"]))
  return rollout_lib.BoundJit(jax.jit(run), (*table, idm_params))
