"""Demos redrawn by a planner (data.denoised) and an IDM run reading them at the plan stride.

The planner is a stand-in whose denoisers return z / alpha, so a DDIM chain started at
t_start returns its start plus (sigma / alpha)(t_start) * eps: at t_start = 0.002 the
redrawn frames equal the demo's within a uint8 level or two, at 0.7 they do not.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from experiments.configs import idm as idm_config
from unipi_jax import diffusion
from unipi_jax.data import denoised, writer
from unipi_jax.data.dataset import DemoDataset
from unipi_jax.planning import planner as P
from unipi_jax.training import batches
from unipi_jax.training import inputs as inputs_lib

E, T, H, W = 6, 8, 4, 6          # episodes, control steps, frame size
TF, TC, STRIDE = 4, 2, 2         # plan: 4 frames 2 steps apart (8 steps), coarse 2


def _identity_x0(params, z, logsnr, cond):
  return z / jnp.sqrt(jax.nn.sigmoid(logsnr))[:, None, None, None, None]


MODELS = P.PlannerModels(coarse_apply=_identity_x0, tsr_apply=_identity_x0,
                         schedule=diffusion.cosine_schedule(), coarse_frames=TC,
                         fine_frames=TF, frame_stride=STRIDE, prediction="x0")


def _source(path):
  rng = np.random.default_rng(0)
  arrays = {"frames": rng.integers(30, 220, (E, T + 1, H, W, 3)).astype(np.uint8),
            "actions": rng.standard_normal((E, T, 7)).astype(np.float32),
            "qpos": rng.standard_normal((E, T + 1, 6)).astype(np.float32),
            "instruction": np.array([f"put a block {i % 2}" for i in range(E)], "<U16"),
            "success": np.ones(E, bool)}
  writer.write_dataset(path, lambda i, n: {k: v[i * 4:i * 4 + n] for k, v in arrays.items()},
                       env="paint_place", split="seen", config={"frame_stride": 1},
                       episodes=E, episodes_per_shard=4, split_info={"seen": []}, progress=False)
  return arrays


def _write(src, out, t_starts, calls=None, **kw):
  def text_fn(instructions):
    if calls is not None:
      calls.append(len(instructions))
    text = {"text_ids": jnp.ones((len(instructions), 2), jnp.int32),
            "text_mask": jnp.ones((len(instructions), 2), bool)}
    return text, text
  return denoised.write_denoised(
      src, out, models=MODELS, params={"coarse": {}, "tsr": {}}, text_fn=text_fn,
      coarse_sampling=P.SampleConfig(0.0, "ddim", 4), tsr_sampling=P.SampleConfig(0.0, "ddim", 4),
      t_starts=t_starts, episodes=kw.pop("episodes", E), batch_size=4,
      episodes_per_shard=kw.pop("episodes_per_shard", 4), progress=False, **kw)


@pytest.fixture(scope="module")
def redrawn(tmp_path_factory):
  root = tmp_path_factory.mktemp("denoised")
  src, out = str(root / "src"), str(root / "out")
  arrays = _source(src)
  calls = []
  manifest = _write(src, out, (0.002, 0.7), calls, provenance={"planner": "stand-in"})
  return arrays, src, out, manifest, calls


def test_output_shards_need_not_line_up_with_the_source_shards(redrawn, tmp_path):
  # source shards of 4 episodes, output shards of 3: each output shard reads its episodes
  # from one or two source shards
  arrays, src, _, _, _ = redrawn
  m = _write(src, str(tmp_path / "out3"), (0.0, 0.7), episodes_per_shard=3)
  assert [e["episodes"] for e in m["shards"]] == [3, 3]
  got = DemoDataset.open(str(tmp_path / "out3")).load()
  np.testing.assert_array_equal(got["source_episode"], np.arange(E))
  np.testing.assert_array_equal(got["actions"], arrays["actions"])
  np.testing.assert_array_equal(got["instruction"], arrays["instruction"])
  kept = got["t_start"] == 0.0                          # level 0: the source's frames
  np.testing.assert_array_equal(got["frames"][kept][:, 1:],
                                arrays["frames"][kept][:, STRIDE::STRIDE][:, :TF])


def test_frames_are_the_plan_stride_redrawn_and_labels_are_kept(redrawn):
  arrays, _, out, manifest, _ = redrawn
  got = DemoDataset.open(out).load()
  assert got["frames"].shape == (E, TF + 1, H, W, 3)
  np.testing.assert_array_equal(got["frames"][:, 0], arrays["frames"][:, 0])   # x0 as rendered
  np.testing.assert_array_equal(got["actions"], arrays["actions"])
  np.testing.assert_array_equal(got["instruction"], arrays["instruction"])
  np.testing.assert_array_equal(got["source_episode"], np.arange(E))
  np.testing.assert_allclose(got["t_start"], [0.002, 0.7] * 3, rtol=1e-6)
  assert "qpos" not in got                      # per-frame state is not redrawn
  low = got["t_start"] < 0.01
  demo = arrays["frames"][:, STRIDE::STRIDE].astype(int)
  diff = np.abs(got["frames"][:, 1:].astype(int) - demo)
  assert diff[low].max() <= 2                    # sigma / alpha = 0.003 at t = 0.002
  assert diff[~low].mean() > 20                  # at t = 0.7, sigma / alpha = 1.96
  cfg = manifest["config"]
  assert cfg["frame_stride"] == STRIDE and cfg["episode_length"] == T
  assert cfg["denoised"]["t_starts"] == [0.002, 0.7] and cfg["denoised"]["planner"] == "stand-in"
  assert cfg["denoised"]["coarse"]["num_steps"] == 4


def test_batches_are_padded_and_a_rerun_resumes_without_sampling(redrawn):
  _, src, out, manifest, calls = redrawn
  assert calls and set(calls) == {4}             # every call at the batch size (padded)
  again = []
  m = _write(src, out, (0.002, 0.7), again, provenance={"planner": "stand-in"})
  assert again == [] and m["shards"] == manifest["shards"]
  with pytest.raises(ValueError, match="holds a different run"):
    _write(src, out, (0.002, 0.5), provenance={"planner": "stand-in"})


def test_level_zero_keeps_the_rendered_frames_without_sampling(redrawn, tmp_path):
  arrays, src, _, _, _ = redrawn
  calls = []
  _write(src, str(tmp_path / "mixed"), (0.0, 0.7), calls)
  got = DemoDataset.open(str(tmp_path / "mixed")).load()
  np.testing.assert_array_equal(got["t_start"], np.float32([0.0, 0.7] * 3))
  kept = got["t_start"] == 0
  np.testing.assert_array_equal(got["frames"][kept], arrays["frames"][kept, ::STRIDE])
  assert np.abs(got["frames"][~kept, 1:].astype(int)
                - arrays["frames"][~kept, STRIDE::STRIDE]).mean() > 20
  assert len(calls) == 2                         # the 3 redrawn: one padded call a shard of 4


def test_steps_scale_with_the_noise_level():
  assert [denoised.steps_for(t, 16) for t in (1.0, 0.5, 0.3, 0.01)] == [16, 8, 5, 1]


def test_bad_arguments_are_named(redrawn, tmp_path):
  _, src, _, _, _ = redrawn
  with pytest.raises(ValueError, match=r"t_starts=\[0.0\]; expected noise levels in \[0, 1\]"):
    _write(src, str(tmp_path / "a"), [0.0])
  with pytest.raises(ValueError, match=r"t_starts=\[0.5, 1.5\]; expected noise levels"):
    _write(src, str(tmp_path / "a2"), [0.5, 1.5])
  with pytest.raises(ValueError, match=r"episodes=7; the source .* holds 6"):
    _write(src, str(tmp_path / "b"), [0.5], episodes=7)
  short = {"frames": np.zeros((1, 5, H, W, 3), np.uint8), "actions": np.zeros((1, 4, 7))}
  with pytest.raises(ValueError, match="shorter than the plan"):
    denoised.plan_view(short, 1, STRIDE, TF)
  with pytest.raises(ValueError, match="not a multiple of it"):
    denoised.plan_view(short, 4, STRIDE, TF)


def test_an_idm_run_reads_pairs_at_the_stored_stride(redrawn):
  """frame_gap 2 on frames stored every 2 steps: pairs start at even steps s and are
  stored frames (s / 2, s / 2 + 1), labelled with the demo's action s + offset."""
  _, _, out, _, _ = redrawn
  c = idm_config.get_config("tiny")
  c.data.dir, c.data.holdout, c.idm.frame_gap, c.idm.action_offset = out, 0, 2, 1
  inp = inputs_lib.load_inputs(c, None)
  assert inp.frame_step == STRIDE and inp.episode_len == T
  got = DemoDataset.open(out).load()
  for step in range(3):
    idx = batches.step_indices(c, step, inp.num_episodes, inp.episode_len, inp.frame_step)
    s = idx["start"]
    assert np.all(s % STRIDE == 0) and np.all(s <= T - 2)
    batch = batches.select(c, inp.train, idx, inp.frame_step)
    e = idx["episode"]
    np.testing.assert_array_equal(batch["frames"][:, 0], got["frames"][e, s // 2])
    np.testing.assert_array_equal(batch["frames"][:, 1], got["frames"][e, s // 2 + 1])
    np.testing.assert_array_equal(batch["action"], got["actions"][e, s + 1])
  c.idm.frame_gap = 3                             # not a multiple of the stored stride
  with pytest.raises(ValueError, match="stores every 2-th frame"):
    inputs_lib.load_inputs(c, None)
