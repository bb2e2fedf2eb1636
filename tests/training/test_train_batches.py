"""Clip geometry of the three kinds, hand-checked on frames whose pixels hold their time index."""
import jax.numpy as jnp
import numpy as np
import pytest

from experiments.configs import tsr as tsr_config
from unipi_jax.training import batches, inputs as inputs_lib


def _data(num=3, length=80):
  t = np.arange(length + 1, dtype=np.uint8)
  frames = np.broadcast_to(t[None, :, None, None, None], (num, length + 1, 2, 2, 3)).copy()
  actions = np.broadcast_to(np.arange(length, dtype=np.float32)[None, :, None], (num, length, 7))
  return {"frames": frames, "actions": actions.copy(), "instr": np.zeros(num, np.int32),
          "text_ids": np.ones((1, 4), np.int32), "text_mask": np.ones((1, 4), bool)}


def _times(video):
  return video[..., 0, 0, 0].tolist()


def test_planner_clip_is_ten_frames_at_stride_eight(helpers):
  c = helpers.planner_cfg()
  c.video.num_frames, c.video.stride = 10, 8
  idx = {"episode": np.array([0, 2], np.int32), "start": np.zeros(2, np.int32)}
  b = batches.select(c, _data(), idx)
  assert _times(b["video"]) == [list(range(8, 81, 8))] * 2
  assert b["first_frame"][:, 0, 0, 0].tolist() == [0, 0]
  # subsampled storage (every 8th frame) and device arrays give the same batch
  assert batches.frame_step(c, 80) == 8
  d = _data()
  d["frames"] = d["frames"][:, ::8]
  sub = batches.select(c, {k: jnp.asarray(v) for k, v in d.items()},
                       {k: jnp.asarray(v) for k, v in idx.items()}, 8)
  np.testing.assert_array_equal(sub["video"], b["video"])


def test_tsr_clip_and_lowres():
  c = tsr_config.get_config("tiny")
  idx = {"episode": np.array([1], np.int32), "start": np.zeros(1, np.int32)}
  b = batches.select(c, _data(), idx)
  assert _times(b["video"]) == [list(range(4, 81, 4))]
  assert _times(b["lowres"]) == [list(range(8, 81, 8))]
  assert batches.frame_step(c, 80) == 4 and batches.frame_step(c, 81) == 1


def test_frames_past_the_end_repeat_the_last_one(helpers):
  c = helpers.planner_cfg()
  c.video.num_frames, c.video.stride = 3, 4
  b = batches.select(c, _data(length=8), {"episode": np.zeros(1, np.int32),
                                          "start": np.zeros(1, np.int32)})
  assert _times(b["video"]) == [[4, 8, 8]]


def test_idm_pair_and_action(helpers):
  c = helpers.idm_cfg()
  c.idm.frame_gap, c.idm.action_offset = 4, 3
  b = batches.select(c, _data(), {"episode": np.array([0], np.int32),
                                  "start": np.array([10], np.int32)})
  assert _times(b["frames"]) == [[10, 14]]
  assert b["action"][0, 0] == 13
  c.idm.action_offset = 4
  with pytest.raises(ValueError, match="action_offset=4"):
    batches.check_config(c, 80)


def test_dataset_stored_at_a_frame_stride(tmp_path, helpers):
  c = helpers.planner_cfg()
  c.video.num_frames, c.video.stride = 10, 8
  d = _data(num=4)
  ep = {"frames": d["frames"][:, ::4], "actions": d["actions"],
        "instruction": np.array(["put a red block in the box"] * 4)}
  inputs = inputs_lib.load_inputs(c, str(tmp_path), ep, stored_stride=4)
  assert inputs.frame_step == 8 and inputs.train["frames"].shape[1] == 11
  assert inputs.episode_len == 80
  b = batches.select(c, inputs.train, {"episode": np.zeros(1, np.int32),
                                       "start": np.zeros(1, np.int32)}, inputs.frame_step)
  assert _times(b["video"]) == [list(range(8, 81, 8))]
  with pytest.raises(ValueError, match="stores every 4-th frame"):
    inputs_lib.load_inputs(helpers.idm_cfg(), str(tmp_path), ep, stored_stride=4)


def test_random_start_fraction_and_stride(helpers):
  c = helpers.planner_cfg()
  c.video.num_frames, c.video.stride = 10, 8
  c.train.batch_size = 256
  c.video.random_start, c.video.start_stride = 0.5, 4
  idx = batches.step_indices(c, 3, 5, 80)
  start = idx["start"]
  assert (start % 4 == 0).all() and start.min() == 0 and start.max() <= 80 - 8
  zero = np.mean(start == 0)  # half start at 0, plus 1/19 of the random ones
  assert 0.4 < zero < 0.65, zero
  assert len(set(start.tolist())) > 10
  np.testing.assert_array_equal(batches.step_indices(c, 3, 5, 80)["start"], start)  # pure
  # starts at multiples of 4 read only multiples of 4: the loader keeps every 4th frame
  assert batches.frame_step(c, 80) == 4
  # a clip starting at 72 runs past the episode end: its frames repeat the last one
  b = batches.select(c, _data(), {"episode": np.array([0], np.int32), "start": np.array([72], np.int32)})
  assert _times(b["video"]) == [[80] * 10]
  assert b["first_frame"][:, 0, 0, 0].tolist() == [72]
  c.video.random_start = 1.5
  with pytest.raises(ValueError, match="random_start=1.5"):
    batches.step_indices(c, 0, 5, 80)
