"""On-disk demo store: .npz shards, a JSON manifest, sha256 checksums.

Layout of a dataset directory::

  manifest.json     format, counts, per-episode shapes/dtypes, split, config, shards
  split.json        the seen/novel instruction split the data was drawn from
  shard-00000.npz   arrays with a leading episode axis (no pickle, no objects)
  ...

Every file is written under a temporary name and renamed into place, so a
killed writer leaves either the old file or the new one, never half of one.
The manifest lists only shards that were completely written; a shard whose
bytes no longer match its checksum is reported as corrupt.
"""
import hashlib
import json
import os

import numpy as np

from unipi_jax import atomic

FORMAT = "unipi_jax.demos/1"
MANIFEST = "manifest.json"
SPLIT = "split.json"


class CorruptDatasetError(ValueError):
  """A dataset directory is missing files, or a file does not match the manifest."""


def shard_name(index):
  return f"shard-{index:05d}.npz"


def sha256_file(path, chunk=1 << 22):
  h = hashlib.sha256()
  with open(path, "rb") as f:
    for block in iter(lambda: f.read(chunk), b""):
      h.update(block)
  return h.hexdigest()


def read_json(path):
  with open(path) as f:
    return json.load(f)


def array_specs(arrays):
  """Per-episode {name: {"shape", "dtype"}} of a dict of batched arrays."""
  return {k: {"shape": list(v.shape[1:]), "dtype": v.dtype.str} for k, v in sorted(arrays.items())}


def check_arrays(arrays, specs, where):
  """Raises CorruptDatasetError unless ``arrays`` match ``specs`` (names, shapes, dtypes)."""
  if set(arrays) != set(specs):
    raise CorruptDatasetError(f"{where}: arrays {sorted(arrays)} differ from manifest {sorted(specs)}")
  n = {v.shape[0] for v in arrays.values()}
  if len(n) != 1:
    raise CorruptDatasetError(f"{where}: arrays disagree on the episode count: {sorted(n)}")
  for k, spec in specs.items():
    v = arrays[k]
    if list(v.shape[1:]) != spec["shape"] or v.dtype.str != spec["dtype"]:
      raise CorruptDatasetError(f"{where}: {k!r} has shape {list(v.shape[1:])} dtype {v.dtype.str}, "
                                f"manifest says {spec['shape']} {spec['dtype']}")


def write_shard(directory, index, arrays, compress=True):
  """Writes one shard atomically; returns its manifest entry (file, episodes, bytes, sha256)."""
  for k, v in arrays.items():
    if v.dtype == object:
      raise ValueError(f"array {k!r} has dtype object; shards hold plain numeric/unicode arrays only")
  path = os.path.join(directory, shard_name(index))
  with atomic.atomic_open(path, "wb") as f:
    (np.savez_compressed if compress else np.savez)(f, **arrays)
  n = next(iter(arrays.values())).shape[0]
  return {"file": shard_name(index), "episodes": int(n), "bytes": os.path.getsize(path),
          "sha256": sha256_file(path)}


def read_shard(directory, entry, specs=None, verify=True):
  """Loads one shard as a dict of numpy arrays, checking checksum and contents."""
  path = os.path.join(directory, entry["file"])
  if not os.path.exists(path):
    raise CorruptDatasetError(f"shard {path} listed in the manifest is missing")
  if verify and sha256_file(path) != entry["sha256"]:
    raise CorruptDatasetError(f"shard {path} is corrupt: sha256 differs from the manifest")
  try:
    with np.load(path, allow_pickle=False) as z:
      arrays = {k: z[k] for k in z.files}
  except Exception as e:  # zip/npy format errors
    raise CorruptDatasetError(f"shard {path} cannot be read: {e}") from e
  if specs is not None:
    check_arrays(arrays, specs, path)
    n = next(iter(arrays.values())).shape[0]
    if n != entry["episodes"]:
      raise CorruptDatasetError(f"shard {path} holds {n} episodes, manifest says {entry['episodes']}")
  return arrays


def shard_is_valid(directory, entry):
  """True when the shard file exists and matches its checksum."""
  path = os.path.join(directory, entry["file"])
  return os.path.exists(path) and sha256_file(path) == entry["sha256"]


def new_manifest(*, env, split, config, episodes, episodes_per_shard, specs):
  num_shards = -(-episodes // episodes_per_shard)
  return {"format": FORMAT, "env": env, "split": split, "config": config, "episodes": episodes,
          "episodes_per_shard": episodes_per_shard, "num_shards": num_shards, "arrays": specs,
          "shards": [None] * num_shards, "complete": False}


def load_manifest(directory):
  """Reads and validates manifest.json; raises CorruptDatasetError with the reason."""
  path = os.path.join(directory, MANIFEST)
  if not os.path.exists(path):
    raise CorruptDatasetError(f"{directory} has no {MANIFEST}; is it a dataset directory?")
  try:
    m = read_json(path)
  except json.JSONDecodeError as e:
    raise CorruptDatasetError(f"{path} is not valid JSON: {e}") from e
  if m.get("format") != FORMAT:
    raise CorruptDatasetError(f"{path}: format {m.get('format')!r}, expected {FORMAT!r}")
  for key in ("episodes", "episodes_per_shard", "num_shards", "arrays", "shards", "complete"):
    if key not in m:
      raise CorruptDatasetError(f"{path}: missing key {key!r}")
  if len(m["shards"]) != m["num_shards"]:
    raise CorruptDatasetError(f"{path}: {len(m['shards'])} shard entries, num_shards={m['num_shards']}")
  return m
