"""Exported weights: bf16 round trip, file size cap, checksums, and clear errors naming the file."""
import os

import jax
import jax.numpy as jnp
import ml_dtypes
import numpy as np
import pytest

from unipi_jax.eval import pretrained


def _params():
  rng = np.random.default_rng(0)
  return {"dense": {"kernel": rng.normal(size=(64, 300)).astype(np.float32),
                    "bias": np.linspace(-1, 1, 300, dtype=np.float32)},
          "conv": {"kernel": rng.normal(size=(3, 3, 8, 16)).astype(np.float32)}}


def test_round_trip_in_bf16_with_a_file_cap(tmp_path):
  params = _params()
  index = pretrained.write_params(str(tmp_path), params, step=7, max_file_bytes=40_000)
  assert len(index["files"]) >= 2  # 64*300*2 = 38400 bytes fill one file; the rest go to others
  assert all(f["bytes"] <= 40_000 + 1_000 for f in index["files"].values())  # + npz headers
  expected = jax.tree.map(lambda a: jax.ShapeDtypeStruct(a.shape, a.dtype), params)
  flat, step = pretrained.read_params(str(tmp_path), expected)
  assert step == 7
  back = pretrained.like(flat, expected)
  for a, b in zip(jax.tree.leaves(params), jax.tree.leaves(back)):
    np.testing.assert_array_equal(b, a.astype(ml_dtypes.bfloat16).astype(np.float32))
    np.testing.assert_allclose(b, a, rtol=1e-2, atol=1e-2)


def test_corrupt_missing_and_mismatched_files_are_named(tmp_path):
  params = _params()
  index = pretrained.write_params(str(tmp_path), params, step=1)
  name = sorted(index["files"])[0]
  path = tmp_path / name
  data = bytearray(path.read_bytes())
  data[len(data) // 2] ^= 0xFF
  path.write_bytes(bytes(data))
  with pytest.raises(ValueError, match=f"{name} is corrupt"):
    pretrained.read_params(str(tmp_path))
  os.remove(path)
  with pytest.raises(ValueError, match=f"{name} not found"):
    pretrained.read_params(str(tmp_path))
  other = tmp_path / "other"
  pretrained.write_params(str(other), params, step=1)
  wrong = jax.tree.map(lambda a: jax.ShapeDtypeStruct(a.shape, a.dtype), params)
  wrong["dense"]["bias"] = jax.ShapeDtypeStruct((301,), jnp.float32)
  with pytest.raises(ValueError, match="params.json does not match .*wrong shape \\['dense/bias'\\]"):
    pretrained.read_params(str(other), wrong)
  (other / "params.json").write_text("{not json")
  with pytest.raises(ValueError, match="params.json is not a parameter index"):
    pretrained.read_params(str(other))
  with pytest.raises(ValueError, match="holds no exported parameters"):
    pretrained.read_params(str(tmp_path / "nowhere"))
  with pytest.raises(ValueError, match="dtype='int8'"):
    pretrained.write_params(str(other), params, step=1, dtype="int8")
