"""Reading demo datasets: validation, iteration, and device-resident copies."""
import os

import jax
import jax.numpy as jnp
import numpy as np

from unipi_jax.data import store


class DemoDataset:
  """A validated, read-only view of a dataset directory written by ``generate``.

  Attributes:
    directory: the dataset directory.
    manifest: the parsed manifest.json.
    split: the instruction split stored beside the data (split.json, as JSON: the env's
      `split_info()`; for a mixed dataset {"tasks": {task: split_info}}).
    episodes: number of episodes.
    specs: per-episode {name: {"shape", "dtype"}} of every stored array.
    tasks: the task names of a mixed dataset (`data.mixed`), in generation order; for a
      single-task dataset the one env name.
  """

  def __init__(self, directory, manifest, split):
    self.directory = directory
    self.manifest = manifest
    self.split = split
    self.episodes = manifest["episodes"]
    self.specs = manifest["arrays"]
    self.tasks = (list(manifest["config"]["tasks"]) if manifest.get("tasks")
                  else [manifest.get("env")])
    self._last = None   # (shard index, keys, arrays): the shard `episodes_range` read last

  @classmethod
  def open(cls, directory, verify=True):
    """Opens ``directory``; with ``verify`` checks every shard's presence and sha256 first."""
    m = store.load_manifest(directory)
    if not m["complete"] or any(e is None for e in m["shards"]):
      done = sum(e is not None for e in m["shards"])
      raise store.CorruptDatasetError(f"{directory} is incomplete: {done}/{m['num_shards']} shards "
                                      "written; rerun generation with the same arguments to resume")
    for e in m["shards"]:
      path = os.path.join(directory, e["file"])
      if not os.path.exists(path):
        raise store.CorruptDatasetError(f"shard {path} listed in the manifest is missing")
      if verify and store.sha256_file(path) != e["sha256"]:
        raise store.CorruptDatasetError(f"shard {path} is corrupt: sha256 differs from the manifest")
    split_path = os.path.join(directory, store.SPLIT)
    if not os.path.exists(split_path):
      raise store.CorruptDatasetError(f"{directory} has no {store.SPLIT}")
    try:
      split = store.read_json(split_path)
    except ValueError as e:
      raise store.CorruptDatasetError(f"{split_path} is not valid JSON: {e}") from e
    return cls(directory, m, split)

  def __len__(self):
    return self.episodes

  def shard(self, index, keys=None):
    """Arrays of shard ``index`` (checksum verified), optionally only ``keys``."""
    arrays = store.read_shard(self.directory, self.manifest["shards"][index], self.specs)
    return arrays if keys is None else {k: arrays[k] for k in self._check_keys(keys)}

  def _check_keys(self, keys):
    for k in keys:
      if k not in self.specs:
        raise ValueError(f"unknown array {k!r}; the dataset holds {sorted(self.specs)}")
    return list(keys)

  def load(self, keys=None, frame_stride=1):
    """All episodes as one dict of numpy arrays; ``frame_stride`` subsamples frames/qpos in time."""
    keys = self._check_keys(keys or sorted(self.specs))
    parts = [self.shard(i, keys) for i in range(self.manifest["num_shards"])]
    out = {k: np.concatenate([p[k] for p in parts]) for k in keys}
    return subsample_time(out, frame_stride)

  def episodes_range(self, start, stop, keys=None):
    """Episodes [start, stop) as one dict of numpy arrays, reading only the shards that hold
    them (so a long dataset is read a piece at a time). The last shard read is kept, so
    consecutive ranges smaller than a shard read (and checksum) each shard once."""
    if not 0 <= start < stop <= self.episodes:
      raise ValueError(f"episodes [{start}, {stop}); expected 0 <= start < stop <= "
                       f"{self.episodes}, the episodes of {self.directory}")
    keys = self._check_keys(keys or sorted(self.specs))
    per = int(self.manifest["episodes_per_shard"])
    parts = []
    for i in range(start // per, (stop - 1) // per + 1):
      lo = i * per
      if self._last is None or self._last[:2] != (i, keys):
        self._last = (i, keys, self.shard(i, keys))
      arrays = self._last[2]
      parts.append({k: v[max(start - lo, 0):stop - lo] for k, v in arrays.items()})
    return {k: np.concatenate([p[k] for p in parts]) for k in keys}

  def __iter__(self):
    """Yields one episode at a time as a dict of numpy arrays."""
    for i in range(self.manifest["num_shards"]):
      arrays = self.shard(i)
      for j in range(next(iter(arrays.values())).shape[0]):
        yield {k: v[j] for k, v in arrays.items()}

  def batches(self, batch_size, seed=0, keys=None, drop_remainder=True):
    """Host-side shuffled batches (one pass) as dicts of numpy arrays."""
    data = self.load(keys)
    order = np.random.default_rng(seed).permutation(self.episodes)
    stop = self.episodes - (self.episodes % batch_size if drop_remainder else 0)
    for s in range(0, stop, batch_size):
      idx = order[s:s + batch_size]
      yield {k: v[idx] for k, v in data.items()}

  def to_device(self, keys=None, frame_stride=1, sharding=None):
    """The dataset as a dict of jax arrays in device memory (see ``load_to_device``)."""
    data = self.load(keys or numeric_keys(self.specs), frame_stride)
    return {k: jax.device_put(v, sharding) for k, v in data.items()}


def dataset_vocabulary(directory):
  """The "vocabulary" instructions of a mixed dataset's manifest (`data.mixed`: every
  instruction of its tasks' goal tables); [] for a single-task dataset or no directory."""
  if not directory or not os.path.exists(os.path.join(directory, store.MANIFEST)):
    return []
  return list(store.load_manifest(directory).get("vocabulary") or [])


def numeric_keys(specs):
  """Names of the arrays that can live on a device (everything but strings)."""
  return sorted(k for k, s in specs.items() if not s["dtype"].lstrip("<>|=").startswith("U"))


def subsample_time(arrays, frame_stride):
  """Keeps every ``frame_stride``-th frame of the per-frame arrays (frames, qpos)."""
  if frame_stride < 1:
    raise ValueError(f"frame_stride must be >= 1, got {frame_stride}")
  if frame_stride == 1:
    return arrays
  return {k: (v[:, ::frame_stride] if k in ("frames", "qpos") else v) for k, v in arrays.items()}


def load_to_device(directory, keys=None, frame_stride=1, sharding=None, verify=True):
  """Opens a dataset and returns its numeric arrays as jax arrays on device.

  No disk I/O happens after this call: batches come from ``sample_batch``.
  """
  return DemoDataset.open(directory, verify=verify).to_device(keys, frame_stride, sharding)


def sample_batch(data, rng, batch_size):
  """Jittable: a uniformly sampled batch (with replacement) of a device-resident dataset."""
  n = next(iter(data.values())).shape[0]
  idx = jax.random.randint(rng, (batch_size,), 0, n)
  return take_batch(data, idx)


def take_batch(data, idx):
  """Jittable: episodes ``idx`` of every array of ``data``."""
  return {k: jnp.take(v, idx, axis=0) for k, v in data.items()}
