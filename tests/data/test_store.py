"""Shards, manifest, checksums, resume and device-resident reading, on synthetic episodes."""
import json
import os

import jax
import numpy as np
import pytest

from unipi_jax.data import dataset, store, writer
from unipi_jax.envs.tasks.paint_place import language

T, H, W = 4, 3, 5


def _synthetic_shard(index, n):
  base = index * 100
  ids = np.arange(base, base + n)
  goals = language.all_goals()[ids % 10]
  return {
      "frames": (ids[:, None, None, None, None] + np.zeros((n, T + 1, H, W, 3))).astype(np.uint8),
      "actions": np.tile(ids[:, None, None], (1, T, 7)).astype(np.float32),
      "qpos": np.zeros((n, T + 1, 6), np.float32),
      "instruction": np.array([language.instruction_text(g) for g in goals], f"<U{language.MAX_LEN}"),
      "goal": goals,
      "seed": ids.astype(np.int64),
      "success": ids % 2 == 0,
  }


def _write(tmp, make=_synthetic_shard, episodes=7, per_shard=3, **kw):
  return writer.write_dataset(str(tmp), make, env="synthetic", split="seen", config={"seed": 1},
                              episodes=episodes, episodes_per_shard=per_shard,
                              split_info=language.make_split().to_json(), progress=False, **kw)


def test_round_trip(tmp_path):
  m = _write(tmp_path)
  assert m["complete"] and m["num_shards"] == 3
  assert [e["episodes"] for e in m["shards"]] == [3, 3, 1]
  assert m["arrays"]["frames"] == {"shape": [T + 1, H, W, 3], "dtype": "|u1"}
  assert m["arrays"]["instruction"]["dtype"] == "<U64"
  ds = dataset.DemoDataset.open(str(tmp_path))
  data = ds.load()
  np.testing.assert_array_equal(data["seed"], [0, 1, 2, 100, 101, 102, 200])
  assert data["frames"][4, 2, 0, 0, 0] == 101
  assert data["instruction"][0] == "put a red block in the box"
  np.testing.assert_array_equal(language.parse_many(list(data["instruction"])), data["goal"])
  episodes = list(ds)
  assert len(episodes) == 7 and episodes[6]["seed"] == 200
  assert len(ds.split["seen"]) == len(language.make_split().seen)
  assert language.load_split(os.path.join(tmp_path, "split.json")).seen.shape == (
      language.make_split().seen.shape)
  assert sorted(os.listdir(tmp_path)) == ["manifest.json", "shard-00000.npz", "shard-00001.npz",
                                          "shard-00002.npz", "split.json"]


def test_a_range_of_episodes_reads_only_its_shards(tmp_path):
  _write(tmp_path)                                      # shards of 3, 3 and 1 episodes
  ds = dataset.DemoDataset.open(str(tmp_path))
  part = ds.episodes_range(2, 7, ["seed", "frames"])    # across all three shards
  np.testing.assert_array_equal(part["seed"], [2, 100, 101, 102, 200])
  assert part["frames"].shape == (5, T + 1, H, W, 3) and part["frames"][1, 0, 0, 0, 0] == 100
  np.testing.assert_array_equal(ds.episodes_range(3, 5, ["seed"])["seed"], [100, 101])
  os.remove(os.path.join(tmp_path, "shard-00000.npz"))  # a range in the other shards reads none
  np.testing.assert_array_equal(ds.episodes_range(3, 7, ["seed"])["seed"], [100, 101, 102, 200])
  for start, stop in ((0, 0), (-1, 2), (5, 8)):
    with pytest.raises(ValueError, match=r"expected 0 <= start < stop <= 7"):
      ds.episodes_range(start, stop)


def test_consecutive_small_ranges_read_each_shard_once(tmp_path, monkeypatch):
  _write(tmp_path)                                      # shards of 3, 3 and 1 episodes
  ds = dataset.DemoDataset.open(str(tmp_path))
  reads, read = [], store.read_shard
  monkeypatch.setattr(store, "read_shard", lambda d, e, s: reads.append(e["file"]) or read(d, e, s))
  seeds = [ds.episodes_range(i, i + 1, ["seed"])["seed"][0] for i in range(7)]
  assert seeds == [0, 1, 2, 100, 101, 102, 200]
  assert reads == ["shard-00000.npz", "shard-00001.npz", "shard-00002.npz"]
  ds.episodes_range(6, 7, ["seed", "frames"])           # other keys: read again
  assert reads[-1] == "shard-00002.npz" and len(reads) == 4


def test_corrupt_and_missing_shards_are_detected(tmp_path):
  _write(tmp_path)
  path = tmp_path / "shard-00001.npz"
  raw = bytearray(path.read_bytes())
  raw[len(raw) // 2] ^= 0xFF
  path.write_bytes(bytes(raw))
  with pytest.raises(store.CorruptDatasetError, match="shard-00001.npz is corrupt"):
    dataset.DemoDataset.open(str(tmp_path))
  os.remove(path)
  with pytest.raises(store.CorruptDatasetError, match="shard-00001.npz .* missing"):
    dataset.DemoDataset.open(str(tmp_path))
  (tmp_path / "manifest.json").write_text("{not json")
  with pytest.raises(store.CorruptDatasetError, match="not valid JSON"):
    dataset.DemoDataset.open(str(tmp_path))


def test_resume_skips_finished_shards(tmp_path):
  calls = []

  def crashing(index, n):
    if index == 2:
      raise KeyboardInterrupt("killed")
    calls.append(index)
    return _synthetic_shard(index, n)

  with pytest.raises(KeyboardInterrupt):
    _write(tmp_path, crashing)
  m = json.loads((tmp_path / "manifest.json").read_text())
  assert not m["complete"] and m["shards"][2] is None and calls == [0, 1]
  with pytest.raises(store.CorruptDatasetError, match="incomplete: 2/3"):
    dataset.DemoDataset.open(str(tmp_path))
  mtime = os.path.getmtime(tmp_path / "shard-00000.npz")
  (tmp_path / "shard-00001.npz").write_bytes(b"garbage")  # a damaged finished shard is redone
  calls.clear()
  _write(tmp_path, lambda i, n: (calls.append(i), _synthetic_shard(i, n))[1])
  assert calls == [1, 2]
  assert os.path.getmtime(tmp_path / "shard-00000.npz") == mtime
  assert dataset.DemoDataset.open(str(tmp_path)).load()["seed"][-1] == 200
  with pytest.raises(ValueError, match="different run"):
    _write(tmp_path, episodes=8)


def test_bad_shard_contents_rejected(tmp_path):
  def wrong_shape(index, n):
    arrays = _synthetic_shard(index, n)
    if index == 1:
      arrays["actions"] = arrays["actions"][:, :, :6]
    return arrays

  with pytest.raises(store.CorruptDatasetError, match="'actions' has shape"):
    _write(tmp_path, wrong_shape)


def test_device_resident_sampling(tmp_path):
  _write(tmp_path)
  data = dataset.load_to_device(str(tmp_path), frame_stride=2)
  assert "instruction" not in data and isinstance(data["frames"], jax.Array)
  assert data["frames"].shape == (7, 3, H, W, 3) and data["qpos"].shape == (7, 3, 6)
  batch = jax.jit(dataset.sample_batch, static_argnums=2)(data, jax.random.key(0), 16)
  assert batch["actions"].shape == (16, T, 7)
  # every sampled episode is internally consistent: frame pixel == action value == seed
  np.testing.assert_array_equal(np.asarray(batch["frames"][:, 0, 0, 0, 0]),
                                np.asarray(batch["seed"]).astype(np.uint8))
  np.testing.assert_array_equal(np.asarray(batch["actions"][:, 0, 0]), np.asarray(batch["seed"]))
  with pytest.raises(ValueError, match="unknown array 'pixels'"):
    dataset.DemoDataset.open(str(tmp_path)).load(["pixels"])


def test_only_the_writers_own_temporary_files_are_removed(tmp_path):
  (tmp_path / "notes.tmp-1").write_text("a user's file")
  (tmp_path / "shard-00000.npz.tmp-99").write_bytes(b"half a shard")
  (tmp_path / "manifest.json.tmp-7").write_text("{")
  _write(tmp_path)
  assert (tmp_path / "notes.tmp-1").read_text() == "a user's file"
  assert not (tmp_path / "shard-00000.npz.tmp-99").exists()
  assert not (tmp_path / "manifest.json.tmp-7").exists()


def test_a_second_writer_of_a_dataset_is_refused(tmp_path):
  from unipi_jax import locks
  with locks.DirLock(str(tmp_path), "dataset being written"):
    with pytest.raises(locks.LockHeldError, match=rf"locked by pid {os.getpid()}"):
      _write(tmp_path)
  assert not (tmp_path / store.MANIFEST).exists()
  _write(tmp_path)                                   # released: the writer goes ahead


def test_threaded_writes_equal_one_after_another(tmp_path):
  one = _write(tmp_path / "one", episodes=11, per_shard=2, writers=0)
  many = _write(tmp_path / "many", episodes=11, per_shard=2, writers=3)
  assert many["complete"] and many["num_shards"] == one["num_shards"] == 6
  assert [e["episodes"] for e in many["shards"]] == [2, 2, 2, 2, 2, 1]
  assert [e["successes"] for e in many["shards"]] == [e["successes"] for e in one["shards"]]
  assert many["success_rate"] == one["success_rate"] == 6 / 11
  a = dataset.DemoDataset.open(str(tmp_path / "one")).load()
  b = dataset.DemoDataset.open(str(tmp_path / "many")).load()
  assert sorted(a) == sorted(b)
  for k in a:
    np.testing.assert_array_equal(a[k], b[k])
  with pytest.raises(ValueError, match=r"writers=-1; expected an int >= 0"):
    _write(tmp_path / "bad", writers=-1)


def test_a_failed_shard_write_keeps_the_shards_written_beside_it(tmp_path, monkeypatch):
  real = store.write_shard

  def disk_full_at_1(directory, index, arrays, compress=True):
    if index == 1:
      raise OSError("No space left on device")
    return real(directory, index, arrays, compress)

  monkeypatch.setattr(store, "write_shard", disk_full_at_1)
  with pytest.raises(OSError, match="No space left"):
    _write(tmp_path, episodes=7, per_shard=2, writers=2)
  m = json.loads((tmp_path / "manifest.json").read_text())
  assert not m["complete"] and m["shards"][0] is not None and m["shards"][1] is None
  assert not (tmp_path / "shard-00001.npz").exists()
  written = [i for i, e in enumerate(m["shards"]) if e is not None]
  monkeypatch.setattr(store, "write_shard", real)
  calls = []
  _write(tmp_path, lambda i, n: (calls.append(i), _synthetic_shard(i, n))[1], episodes=7,
         per_shard=2, writers=2)
  assert calls == [i for i in range(4) if i not in written] and 1 in calls
  data = dataset.DemoDataset.open(str(tmp_path)).load()
  np.testing.assert_array_equal(data["seed"], [0, 1, 100, 101, 200, 201, 300])
