"""Resumable, atomic writing of a sharded dataset from a shard-producing function.

One writer at a time: `DIR/.lock` (unipi_jax.locks) is held while writing. On
start, only the temporary files of this writer's own names are removed. Shards are
compressed and written by a few threads while the next shard is made (zlib and
sha256 release Python's lock), and the manifest lists a shard only once its file is
complete, so a killed run resumes from the shards it finished, in any order.
"""
import concurrent.futures
import glob
import os
import re

import tqdm

from unipi_jax import atomic, locks
from unipi_jax.data import store

DEFAULT_WRITERS = 4   # threads writing shards while the next shard is made


def check_writers(writers):
  """ValueError unless `writers` (threads writing shards) is an int >= 0."""
  if isinstance(writers, bool) or not isinstance(writers, int) or writers < 0:
    raise ValueError(f"writers={writers!r}; expected an int >= 0 (threads writing shards)")


def run_differences(m, env, split, config, episodes, episodes_per_shard):
  """{key: (found, requested)} where manifest `m` differs from the requested run ({}: same)."""
  want = {"env": env, "split": split, "config": config, "episodes": episodes,
          "episodes_per_shard": episodes_per_shard}
  return {k: (m.get(k), v) for k, v in want.items() if m.get(k) != v}


def _own_tmp_files(directory):
  """Leftover temporary files of this writer's own files (shards, manifest, split), by name.

  Only `<shard-NNNNN.npz|manifest.json|split.json>.tmp-<pid>` (unipi_jax.atomic's
  names for what this module writes) match; a user's `notes.tmp-1` does not.
  """
  pattern = re.compile(r"^(shard-\d{5}\.npz|%s|%s)\.tmp-\d+$" % (
      re.escape(store.MANIFEST), re.escape(store.SPLIT)))
  return sorted(os.path.join(directory, n) for n in os.listdir(directory) if pattern.match(n))


def _clean_tmp(directory):
  for path in _own_tmp_files(directory):
    os.remove(path)


def write_dataset(out_dir, make_shard, *, env, split, config, episodes, episodes_per_shard,
                  split_info, overwrite=False, progress=True, writers=DEFAULT_WRITERS):
  """Writes ``episodes`` episodes in shards of ``episodes_per_shard``; resumes a killed run.

  Args:
    out_dir: dataset directory (created if missing).
    make_shard: ``(shard_index, num_episodes) -> dict of numpy arrays`` with a leading episode
      axis; must be deterministic in its arguments so that a resumed run writes the same data.
      Called in order, on the calling thread.
    env, split, config: recorded in the manifest; a resume requires them unchanged.
    split_info: the instruction split as JSON (`env.split_info()`), written to split.json.
    overwrite: start afresh even if ``out_dir`` holds a different or finished run.
    writers: threads that compress and write shards while ``make_shard`` makes the next (at
      most ``writers + 1`` made shards wait in memory); 0 writes each shard before the next
      is made.
  Returns:
    the final manifest dict.
  """
  if episodes < 1 or episodes_per_shard < 1:
    raise ValueError(f"episodes ({episodes}) and episodes_per_shard ({episodes_per_shard}) must be >= 1")
  check_writers(writers)
  with locks.DirLock(out_dir, "dataset being written"):
    return _write_locked(out_dir, make_shard, env=env, split=split, config=config,
                         episodes=episodes, episodes_per_shard=episodes_per_shard,
                         split_info=split_info, overwrite=overwrite, progress=progress,
                         writers=writers)


def _write_locked(out_dir, make_shard, *, env, split, config, episodes, episodes_per_shard,
                  split_info, overwrite, progress, writers):
  _clean_tmp(out_dir)
  manifest = _start_manifest(out_dir, env, split, config, episodes, episodes_per_shard, overwrite)
  atomic.write_json(os.path.join(out_dir, store.SPLIT), split_info)
  todo = [i for i, e in enumerate(manifest["shards"]) if e is None or not store.shard_is_valid(out_dir, e)]
  sizes = {i: min(episodes_per_shard, episodes - i * episodes_per_shard) for i in todo}
  bar = tqdm.tqdm(total=episodes, initial=episodes - sum(sizes.values()), unit="ep",
                  disable=not progress, desc=f"{env}/{split}")
  compress = config.get("compress", True)

  def record(i, arrays, entry):
    # the calling thread only: the manifest lists shard i once its file is complete
    if "success" in arrays:
      entry["successes"] = int(arrays["success"].sum())
    manifest["shards"][i] = entry
    atomic.write_json(os.path.join(out_dir, store.MANIFEST), manifest, sort_keys=True)
    bar.update(sizes[i])

  pool = concurrent.futures.ThreadPoolExecutor(max_workers=writers) if writers else None
  pending = {}   # future -> (index, arrays)
  errors = []
  try:
    for i in todo:
      arrays = make_shard(i, sizes[i])
      specs = store.array_specs(arrays)
      if manifest["arrays"] is None:
        manifest["arrays"] = specs
      store.check_arrays(arrays, manifest["arrays"], f"generated shard {i}")
      if next(iter(arrays.values())).shape[0] != sizes[i]:
        raise ValueError(f"make_shard({i}, {sizes[i]}) returned the wrong number of episodes")
      if pool is None:
        record(i, arrays, store.write_shard(out_dir, i, arrays, compress=compress))
        continue
      pending[pool.submit(store.write_shard, out_dir, i, arrays, compress)] = (i, arrays)
      while len(pending) > writers:      # bound the made shards waiting in memory
        done, _ = concurrent.futures.wait(pending, return_when=concurrent.futures.FIRST_COMPLETED)
        for f in done:
          record(*pending.pop(f), f.result())
  finally:
    # every shard a thread wrote is recorded, also when making or writing another one failed,
    # so that a resumed run does not make it again
    for f in concurrent.futures.as_completed(list(pending)):
      i, arrays = pending.pop(f)
      if f.exception() is None:
        record(i, arrays, f.result())
      else:
        errors.append(f.exception())
    if pool is not None:
      pool.shutdown(wait=True)
  if errors:
    raise errors[0]
  bar.close()
  manifest["complete"] = True
  if all("successes" in e for e in manifest["shards"]):
    manifest["success_rate"] = sum(e["successes"] for e in manifest["shards"]) / episodes
  atomic.write_json(os.path.join(out_dir, store.MANIFEST), manifest, sort_keys=True)
  return manifest


def _start_manifest(out_dir, env, split, config, episodes, episodes_per_shard, overwrite):
  path = os.path.join(out_dir, store.MANIFEST)
  if os.path.exists(path) and not overwrite:
    m = store.load_manifest(out_dir)
    diff = run_differences(m, env, split, config, episodes, episodes_per_shard)
    if diff:
      raise ValueError(f"{out_dir} holds a different run ({diff}, as (found, requested)); "
                       "use another directory or overwrite it (generate_data --overwrite)")
    return m
  if os.path.exists(path):
    for f in glob.glob(os.path.join(out_dir, "shard-*.npz")):
      os.remove(f)
  m = store.new_manifest(env=env, split=split, config=config, episodes=episodes,
                         episodes_per_shard=episodes_per_shard, specs=None)
  atomic.write_json(path, m, sort_keys=True)
  return m
