"""Shipped weights: a trained UniPi workdir exported as small, checksummed parameter files.

Layout of an exported folder (e.g. `pretrained/paint_place/`):

  data/manifest.json        the environment (name, config) the models were trained on
  planner/ tsr/ idm/        one folder per model:
      config.json           the training run's config
      tokenizer.model       the instruction tokenizer (video models)
      params.json           index: every parameter's path, shape, stored dtype, file,
                            plus the sha256 and size of every file and the training step
      params-NN.npz         the EMA parameters (bf16 stored as uint16 bits), no pickle,
                            files of at most `max_file_bytes`
  PROVENANCE.json           commit, command, card and date of the run that made them
  results.md                that run's results table

`eval.trained.load_trained(folder, frame_shape=...)` reads such a folder like a
training run (it dispatches here when the folder holds a params.json): it
rebuilds the network from config.json, checks every array against the shapes
its initialisation gives (`read_params`), and returns the same `Trained`, so
the evaluation harness runs on an exported folder as on a workdir. A missing,
corrupt or mismatched file is a ValueError naming the file. `eval.export`
writes such a folder from a workdir.
"""
from __future__ import annotations

import hashlib
import io
import json
import os

import jax
import ml_dtypes
import numpy as np

from unipi_jax import atomic
from unipi_jax.params import param_name

INDEX_FILE = "params.json"
PROVENANCE_FILE = "PROVENANCE.json"
RESULTS_FILE = "results.md"
MODELS = ("planner", "tsr", "idm")
DTYPES = ("bfloat16", "float16", "float32")
MAX_FILE_BYTES = 15 * 2**20


# the settings a CPU profile ("eval_cpu") may change: the sampling budget only
CPU_EVAL_KEYS = ("num_steps", "tsr_num_steps")


def shipped_eval(folder: str, *, cpu: bool = False) -> dict:
  """The evaluation settings recorded with shipped weights (PROVENANCE.json's "eval"; {} if none).

  With `cpu`, the folder's CPU profile ("eval_cpu": fewer sampling steps, so that a 2-core
  machine evaluates in minutes; measured against "eval" on the same scenes) replaces the
  steps it names. A profile naming any other key is a ValueError naming the file.
  """
  path = os.path.join(folder, PROVENANCE_FILE)
  if not os.path.exists(path):
    return {}
  with open(path) as f:
    prov = json.load(f)
  ev = dict(prov.get("eval", {}))
  if cpu and "eval_cpu" in prov:
    profile = prov["eval_cpu"]
    bad = sorted(set(profile) - set(CPU_EVAL_KEYS))
    steps_ok = all(type(v) is int and v >= 1 for v in profile.values())   # not a bool
    if bad or not steps_ok:
      raise ValueError(f"{path}: \"eval_cpu\" is {profile!r}; expected positive integer "
                       f"steps for keys among {CPU_EVAL_KEYS}")
    ev.update(profile)
  return ev


def is_exported(folder: str) -> bool:
  """Whether `folder` holds an exported model (a params.json index)."""
  return os.path.exists(os.path.join(folder, INDEX_FILE))


def like(flat: dict, expected, put=lambda a, s: a):
  """The pytree of `expected` with each leaf taken from `flat` by its "a/b/c" path.

  `put(array, expected_leaf)` converts each array (e.g. dtype and device)."""
  return jax.tree_util.tree_map_with_path(lambda p, s: put(flat[param_name(p)], s), expected)


def _encode(x, dtype):
  """float array -> (stored array, stored dtype name): bf16 is kept as its uint16 bits."""
  x = np.asarray(jax.device_get(x))
  if not np.issubdtype(x.dtype, np.floating) and x.dtype != ml_dtypes.bfloat16:
    return x, str(x.dtype)
  if dtype == "bfloat16":
    return x.astype(ml_dtypes.bfloat16).view(np.uint16), "bfloat16"
  return x.astype(dtype), dtype


def _decode(x, stored):
  if stored == "bfloat16":
    return x.view(ml_dtypes.bfloat16).astype(np.float32)
  return x.astype(np.float32) if np.issubdtype(x.dtype, np.floating) else x


def _sha256(path):
  h = hashlib.sha256()
  with open(path, "rb") as f:
    for chunk in iter(lambda: f.read(1 << 20), b""):
      h.update(chunk)
  return h.hexdigest()


def write_params(folder: str, params, *, step: int, dtype: str = "bfloat16",
                 max_file_bytes: int = MAX_FILE_BYTES) -> dict:
  """Writes `params` (a nested dict of arrays) as params-NN.npz + params.json; returns the index."""
  if dtype not in DTYPES:
    raise ValueError(f"dtype={dtype!r}; expected one of {DTYPES}")
  os.makedirs(folder, exist_ok=True)
  leaves = jax.tree_util.tree_flatten_with_path(params)[0]
  flat = {param_name(p): _encode(v, dtype) for p, v in leaves}
  groups, current, size = [], {}, 0
  for k, (arr, _) in flat.items():
    if arr.nbytes > max_file_bytes:
      raise ValueError(f"parameter {k} has {arr.nbytes} bytes, over max_file_bytes={max_file_bytes}")
    if current and size + arr.nbytes > max_file_bytes:
      groups.append(current)
      current, size = {}, 0
    current[k] = arr
    size += arr.nbytes
  if current:
    groups.append(current)
  index = {"step": int(step), "dtype": dtype, "params": {}, "files": {}}
  for i, group in enumerate(groups):
    name = f"params-{i:02d}.npz"
    buf = io.BytesIO()
    np.savez(buf, **{f"a{j}": a for j, a in enumerate(group.values())})
    atomic.write_bytes(os.path.join(folder, name), buf.getvalue())
    for j, k in enumerate(group):
      arr, stored = flat[k]
      index["params"][k] = {"file": name, "key": f"a{j}", "shape": list(arr.shape), "dtype": stored}
    index["files"][name] = {"sha256": _sha256(os.path.join(folder, name)),
                            "bytes": os.path.getsize(os.path.join(folder, name))}
  atomic.write_json(os.path.join(folder, INDEX_FILE), index, sort_keys=True)
  return index


def read_params(folder: str, expected=None):
  """(params as a flat {"a/b/c": float32 numpy array} dict, step) from `folder` (see `like`).

  `expected` (a pytree of ShapeDtypeStructs, e.g. from `jax.eval_shape` of the
  network's init) is checked path by path. Raises ValueError naming the file for
  a missing or corrupt file, a checksum mismatch, or a parameter whose shape or
  presence differs.
  """
  index_path = os.path.join(folder, INDEX_FILE)
  try:
    with open(index_path) as f:
      index = json.load(f)
    entries, files = index["params"], index["files"]
  except FileNotFoundError:
    raise ValueError(f"{index_path} not found: {folder} holds no exported parameters") from None
  except (json.JSONDecodeError, KeyError, TypeError) as e:
    raise ValueError(f"{index_path} is not a parameter index ({e})") from None
  arrays = {}
  for name, meta in files.items():
    path = os.path.join(folder, name)
    if not os.path.exists(path):
      raise ValueError(f"{path} not found (listed in {index_path})")
    if os.path.getsize(path) != meta["bytes"] or _sha256(path) != meta["sha256"]:
      raise ValueError(f"{path} is corrupt: its size or sha256 differs from {index_path}")
    try:
      with np.load(path, allow_pickle=False) as z:
        arrays[name] = {k: z[k] for k in z.files}
    except (ValueError, OSError) as e:
      raise ValueError(f"{path} is not a readable .npz ({e})") from None
  flat = {}
  for k, meta in entries.items():
    arr = arrays[meta["file"]].get(meta["key"])
    if arr is None or list(arr.shape) != meta["shape"]:
      raise ValueError(f"{os.path.join(folder, meta['file'])}: parameter {k} is missing or has the "
                       f"wrong shape")
    flat[k] = _decode(arr, meta["dtype"])
  if expected is not None:
    want = {param_name(p): tuple(v.shape)
            for p, v in jax.tree_util.tree_flatten_with_path(expected)[0]}
    got = {k: tuple(v.shape) for k, v in flat.items()}
    if want != got:
      missing = sorted(set(want) - set(got))[:3]
      extra = sorted(set(got) - set(want))[:3]
      wrong = sorted(k for k in set(want) & set(got) if want[k] != got[k])[:3]
      raise ValueError(f"{index_path} does not match the network its config.json builds: "
                       f"missing {missing}, unexpected {extra}, wrong shape {wrong}")
  return flat, int(index["step"])

