"""The IDM readout against a stand-in IDM whose outputs are set by hand."""
import jax.numpy as jnp
import numpy as np
import pytest

from unipi_jax.eval import idm_readout
from unipi_jax.planning import actions as actions_lib

SPACE = actions_lib.get_space("joints_raw")   # decode = identity: outputs are the targets


def _episode():
  """One episode of 8 steps, frames every step; suction on at steps 2-5 (label steps 1, 3,
  5, 7 of the pairs with gap 2, offset 1: off, on, on, off -> one release pair, the last)."""
  actions = np.zeros((1, 8, 7), np.float32)
  actions[0, 2:6, 6] = 1.0
  actions[0, :, :6] = np.linspace(0, 0.7, 8)[:, None] * 0.1
  frames = np.zeros((1, 9, 2, 2, 3), np.uint8)
  frames[0, :, 0, 0, 0] = np.arange(9) * 20       # the pair's first frame tells its step
  return frames, actions


def test_pairs_and_labels_by_hand():
  frames, actions = _episode()
  prev, nxt, labels = idm_readout.pair_views(frames, actions, 1, 2, 1)
  assert prev.shape[:2] == (1, 4)
  np.testing.assert_array_equal(prev[0, :, 0, 0, 0], [0, 40, 80, 120])
  np.testing.assert_array_equal(nxt[0, :, 0, 0, 0], [40, 80, 120, 160])
  np.testing.assert_array_equal(labels[0, :, 6], [0, 1, 1, 0])
  stored = frames[:, ::2]                          # the same pairs from frames kept every 2 steps
  np.testing.assert_array_equal(idm_readout.pair_views(stored, actions, 2, 2, 1)[0], prev)
  with pytest.raises(ValueError, match="frame gap 3 is not a multiple"):
    idm_readout.pair_views(stored, actions, 2, 3, 1)


def test_metrics_of_a_hand_set_idm():
  """The stand-in returns the label's joints exactly (tip error 0) and suction 0.9 on every
  pair but the release pair, where it says 0.7: at 0.5 the release is missed (read on),
  the carrying pairs are read; at 0.98 nothing is read on."""
  frames, actions = _episode()
  _, _, labels = idm_readout.pair_views(frames, actions, 1, 2, 1)
  suction = np.array([0.9, 0.9, 0.9, 0.7], np.float32)

  def idm_fn(x):                                   # x [N, 2, H, W, C] in [-1, 1]
    step = jnp.round((x[:, 0, 0, 0, 0] + 1) * 127.5 / 40).astype(int)
    return jnp.concatenate([jnp.asarray(labels[0, :, :6])[step],
                            jnp.asarray(suction)[step][:, None]], axis=-1)

  r = idm_readout.readout(idm_fn, SPACE, frames, actions, stored_stride=1, frame_gap=2,
                          action_offset=1, thresholds=(0.5, 0.98), batch=3)
  assert r["pairs"] == 4 and r["release_pairs"] == 1 and r["carry_pairs"] == 2
  assert r["tip_cm"] == pytest.approx(0.0, abs=1e-4)
  assert r["suction_accuracy"] == {"0.5": 0.5, "0.98": 0.5}   # pairs 0 and 3 wrong / 1 and 2
  assert r["release_recall"] == {"0.5": 0.0, "0.98": 1.0}
  assert r["carry_recall"] == {"0.5": 1.0, "0.98": 0.0}
  table = idm_readout.markdown({"stand-in": r}, (0.5, 0.98))
  assert "| stand-in | 4 | 0.00 | 50.0% | 0.0% | 100.0% | 50.0% | 100.0% | 0.0% |" in table
  with pytest.raises(ValueError, match=r"thresholds=\[1.0\]"):
    idm_readout.readout(idm_fn, SPACE, frames, actions, stored_stride=1, frame_gap=2,
                        action_offset=1, thresholds=(1.0,))
