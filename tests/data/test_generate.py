"""Generated paint-and-place datasets: round trip, split file, resume, preview GIF."""
import os

import imageio.v2 as imageio
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from unipi_jax.data import dataset, generate, preview
from unipi_jax.envs.tasks.paint_place import language as L
from unipi_jax.envs import registry


def test_resolution_parsing():
  assert generate.parse_resolution("48x64") == (48, 64)
  with pytest.raises(ValueError, match="'48by64': expected HEIGHTxWIDTH"):
    generate.parse_resolution("48by64")


def test_goal_sampling_is_deterministic_per_episode():
  goals = L.make_split().seen
  a = L.sample_demo_goals(goals, 0.5, 3, np.arange(100))
  b = L.sample_demo_goals(goals, 0.5, 3, np.arange(50, 100))
  np.testing.assert_array_equal(a[50:], b)
  assert 25 < (a[:, 0] == L.PLACE).sum() < 75
  assert {tuple(g) for g in a} <= {tuple(g) for g in goals}


@pytest.fixture(scope="module")
def env():
  """paint_place at 24x32, one env object for the module: its batch functions
  (`generate.make_batch_fn`, cached per env) compile once for both slow tests."""
  return registry.make("paint_place", split="all", height=24, width=32)  # same compile as test_oracle


@pytest.mark.slow
def test_tiny_dataset_round_trip(env, tmp_path):
  out = str(tmp_path / "ds")
  m = generate.write_episodes(env, "paint_place", "novel", 8, out, seed=4, batch_size=8,
                              episodes_per_shard=8, progress=False)
  assert m["complete"] and m["success_rate"] == 1.0
  ds = dataset.DemoDataset.open(out)
  data = ds.load()
  assert data["frames"].shape == (8, 81, 24, 32, 3) and data["frames"].dtype == np.uint8
  assert data["actions"].dtype == np.float32 and data["instruction"].dtype == np.dtype("<U64")
  np.testing.assert_array_equal(L.parse_many(list(data["instruction"])), data["goal"])
  novel = {tuple(g) for g in L.load_split(os.path.join(out, "split.json")).novel}
  assert all(tuple(g) in novel for g in data["goal"])
  np.testing.assert_array_equal(data["episode"], np.arange(8))
  mtime = os.path.getmtime(os.path.join(out, "shard-00000.npz"))
  generate.write_episodes(env, "paint_place", "novel", 8, out, seed=4, batch_size=8,
                          episodes_per_shard=8, progress=False)  # finished: nothing regenerated
  assert os.path.getmtime(os.path.join(out, "shard-00000.npz")) == mtime
  strided = generate.write_episodes(env, "paint_place", "novel", 8, str(tmp_path / "s4"), seed=4,
                                    batch_size=8, episodes_per_shard=4, progress=False, frame_stride=4)
  assert strided["arrays"]["frames"]["shape"] == [21, 24, 32, 3] and strided["num_shards"] == 2
  again = dataset.DemoDataset.open(str(tmp_path / "s4")).load()
  np.testing.assert_array_equal(again["frames"], data["frames"][:, ::4])  # same episodes, re-batched
  np.testing.assert_array_equal(again["actions"], data["actions"])
  np.testing.assert_array_equal(again["qpos"], data["qpos"][:, ::4])
  gif = preview.write_gif(str(tmp_path / "p.gif"), data["frames"][:4], list(data["instruction"][:4]),
                          columns=2, scale=2, frame_stride=8)
  frames = imageio.mimread(gif)
  assert len(frames) == 11 and frames[0].shape[1] == 2 * (2 * 32 + 4)


@pytest.mark.slow
def test_carry_collection_and_strided_rendering_equal_scan_collection(env):
  # the round trip's env and batch of 8: its scan and stride-4 programs are reused here, so
  # only the carry program compiles (when this test runs alone, all three do)
  idx = np.arange(8, dtype=np.int32)
  goals = L.sample_demo_goals(env.split.seen, 0.5, 0, idx)
  length = env.config.episode_length
  args = (jax.random.key(3), jnp.asarray(idx), jnp.asarray(goals))
  out = {mode: generate.make_batch_fn(env, length, collect=mode)(*args)
         for mode in generate.COLLECT_MODES}
  for key in out["scan"]:
    np.testing.assert_array_equal(out["carry"][key], out["scan"][key], err_msg=key)
  assert out["scan"]["frames"].shape == (8, length + 1, 24, 32, 3)
  # rendering only every 4th step (an outer scan of 20 kept steps, an inner one of 4 control
  # steps) gives the every-step episode's frames and qpos strided, the same actions and success
  strided = generate.make_batch_fn(env, length, "scan", 4)(*args)
  assert strided["frames"].shape == (8, 21, 24, 32, 3) and strided["qpos"].shape == (8, 21, 6)
  for key in out["scan"]:
    every = out["scan"][key][:, ::4] if key in ("frames", "qpos") else out["scan"][key]
    np.testing.assert_array_equal(strided[key], every, err_msg=key)
  with pytest.raises(ValueError, match="collect='stack'"):
    generate.episode(env, jax.random.key(0), goals[0], 80, collect="stack")
  for stride, collect in ((3, "scan"), (0, "scan"), (8, "carry")):
    with pytest.raises(ValueError, match=f"frame_stride={stride} with collect='{collect}'"):
      generate.episode(env, jax.random.key(0), goals[0], 80, collect, stride)


def test_a_task_without_instructions_is_rejected_by_name():
  with pytest.raises(ValueError, match=r"--task 'blocks'.*no instructions.*'paint_place'"):
    generate.make_env("blocks", "seen", (24, 32))


def test_an_env_without_an_oracle_is_refused_before_any_compile(tmp_path):
  env = registry.make("blocks", height=24, width=32)
  with pytest.raises(ValueError, match="Env has no scripted oracle.*'paint_place'"):
    generate.write_episodes(env, "blocks", "seen", 2, str(tmp_path / "d"), batch_size=2)
  with pytest.raises(ValueError, match="no scripted oracle"):
    env.oracle_action(None)
  assert not os.path.exists(tmp_path / "d")


def test_a_batch_larger_than_a_shard_is_made_once():
  calls = []

  def batch_fn(key, idx, goals):     # episode i: every frame value i, every qpos i / 10
    calls.append(int(idx[0]))
    t = jnp.arange(9)
    return {"frames": (idx[:, None, None] + 0 * t[None, :, None]).astype(jnp.uint8),
            "qpos": (idx[:, None, None] / 10 + 0 * t[None, :, None]).astype(jnp.float32),
            "goal": goals, "success": idx % 2 == 0}

  goal_fn = lambda idx: np.stack([idx, -idx], 1).astype(np.int32)
  eps = generate.BatchedEpisodes(batch_fn, None, goal_fn, batch_size=5)
  got = [eps.take(s, 2) for s in (0, 2, 4, 6, 8)]          # shards of 2 from batches of 5
  assert calls == [0, 5] and eps.batches == 2
  frames = np.concatenate([g["frames"] for g in got])
  assert frames.shape == (10, 9, 1)
  np.testing.assert_array_equal(frames[:, 0, 0], np.arange(10))
  np.testing.assert_array_equal(np.concatenate([g["goal"] for g in got])[:, 1], -np.arange(10))
  again = eps.take(3, 4)                                     # back before the held batch
  assert calls == [0, 5, 3] and again["frames"][:, 0, 0].tolist() == [3, 4, 5, 6]


def test_the_next_batch_is_dispatched_before_the_current_one_is_copied(monkeypatch):
  """With `end`, batch k+1 goes to the device before batch k is copied to the host; the
  episodes are those made without prefetching, and nothing is made past `end`."""
  events = []

  def batch_fn(key, idx, goals):
    events.append(f"make {int(idx[0])}")
    return {"frames": jnp.broadcast_to(idx[:, None, None], (idx.shape[0], 3, 1)).astype(jnp.uint8),
            "goal": goals}

  to_host = generate.to_host
  monkeypatch.setattr(generate, "to_host",
                      lambda out: events.append(f"copy {int(out['goal'][0, 0])}") or to_host(out))
  goal_fn = lambda idx: np.stack([idx, -idx], 1).astype(np.int32)
  eps = generate.BatchedEpisodes(batch_fn, None, goal_fn, batch_size=4, end=10)
  got = np.concatenate([eps.take(s, 2)["frames"][:, 0, 0] for s in range(0, 10, 2)])
  np.testing.assert_array_equal(got, np.arange(10))
  assert events == ["make 0", "make 4", "copy 0", "make 8", "copy 4", "copy 8"]
  assert (eps.batches, eps.prefetched) == (3, 2)
  # a jump elsewhere drops the batch made ahead (8 .. 11 is not what is asked for)
  eps = generate.BatchedEpisodes(batch_fn, None, goal_fn, batch_size=4, end=10)
  events.clear()
  assert eps.take(2, 1)["frames"][0, 0, 0] == 2 and eps.take(9, 1)["frames"][0, 0, 0] == 9
  assert events == ["make 2", "make 6", "copy 2", "make 9", "copy 9"]
  assert (eps.batches, eps.prefetched) == (3, 0)


def test_balanced_batch_makes_the_fewest_batches_with_the_least_surplus():
  # 18182 episodes (200k over 11 tasks) at most 4096 a batch: 5 batches either way, of 3637
  # (18185 made) instead of 4096 (20480 made)
  assert generate.balanced_batch(18182, 4096) == 3637
  assert generate.balanced_batch(5632, 512) == 512      # divides: unchanged
  assert generate.balanced_batch(9, 4) == 3             # 3 batches of 3, not 4 + 4 + 4
  assert generate.balanced_batch(3, 8) == 3             # fewer episodes than a batch
  for episodes in range(1, 40):
    for cap in range(1, 12):
      b = generate.balanced_batch(episodes, cap)
      n = -(-episodes // b)
      assert b <= cap and n == -(-episodes // cap) and n * b - episodes < n
  with pytest.raises(ValueError, match=r"episodes=0, batch_size=4; expected both >= 1"):
    generate.balanced_batch(0, 4)


def test_write_episodes_makes_balanced_batches(tiny_tasks, tmp_path):
  """9 episodes at most 4 a batch are made as 3 batches of 3; the stored episodes are those
  of one batch of 9 (a stand-in batch function: episode i's frames are all i)."""
  env = generate.make_env("tiny_turn", None, (12, 16))
  length = env.config.episode_length
  sizes = []

  def batch_fn(key, idx, goals):
    sizes.append(int(idx.shape[0]))
    n = idx.shape[0]
    return {"frames": jnp.broadcast_to(idx[:, None, None, None, None].astype(jnp.uint8),
                                       (n, length + 1, 12, 16, 3)),
            "actions": jnp.zeros((n, length, 7)), "qpos": jnp.zeros((n, length + 1, 6)),
            "goal": goals, "success": idx % 2 == 0}

  def write(name, batch_size):
    sizes.clear()
    m = generate.write_episodes(env, "tiny_turn", None, 9, str(tmp_path / name), seed=0,
                                batch_size=batch_size, episodes_per_shard=2, progress=False,
                                batch_fn=batch_fn, writers=0)
    assert m["complete"] and m["episodes"] == 9
    return dataset.DemoDataset.open(str(tmp_path / name)).load()

  a = write("b4", 4)
  assert sizes == [3, 3, 3]
  b = write("b9", 9)
  assert sizes == [9]
  np.testing.assert_array_equal(a["frames"][:, 0, 0, 0, 0], np.arange(9))
  for k in ("frames", "goal", "success", "episode", "instruction"):
    np.testing.assert_array_equal(a[k], b[k])
