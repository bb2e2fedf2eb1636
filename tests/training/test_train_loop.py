"""The training loop: resume reproduces an uninterrupted run; the NaN guard; logs."""
import json
import os
import time

import imageio.v3 as iio
import jax
import numpy as np
import pytest

from unipi_jax.models import ConditionalVideoModel
from unipi_jax.training import NonFiniteError, checkpoint, train_and_evaluate


def _model(helpers, denoiser=None):
  return ConditionalVideoModel(denoiser or helpers.MLPDenoiser(), helpers.Embedder())


def _cfg(helpers, steps):
  c = helpers.planner_cfg(num_steps=steps)
  c.mesh.num_devices = 1
  c.train.tensorboard = False
  return c


def test_resume_reproduces_uninterrupted_run(tmp_path, helpers):
  data = helpers.episodes()
  with_samples = _cfg(helpers, 4)
  with_samples.train.sample_every = 4       # a sampling/eval pass must not change training
  full = train_and_evaluate(with_samples, str(tmp_path / "full"), model=_model(helpers),
                            episodes=data)
  train_and_evaluate(_cfg(helpers, 2), str(tmp_path / "split"), model=_model(helpers), episodes=data)
  resumed = train_and_evaluate(_cfg(helpers, 4), str(tmp_path / "split"), model=_model(helpers), episodes=data)
  assert int(full.step) == int(resumed.step) == 4
  for a, b in ((full.params, resumed.params), (full.ema_params, resumed.ema_params),
               (full.opt_state, resumed.opt_state)):
    jax.tree.map(lambda x, y: np.testing.assert_allclose(x, y, rtol=1e-6, atol=1e-7), a, b)
  # logs: the resumed run appended steps 4 after 2; same loss at step 4 as the full run.
  read = lambda d: [json.loads(l) for l in open(tmp_path / d / "metrics.jsonl")]
  split, whole = read("split"), read("full")
  assert [m["step"] for m in split] == [2, 4] and [m["step"] for m in whole] == [2, 4, 4]
  np.testing.assert_allclose(split[1]["loss"], whole[1]["loss"], rtol=1e-6)
  assert np.isfinite(whole[2]["eval_loss"])
  # GIF: first frame + 4 planned frames; 2 held-out examples side by side, truth below.
  gif = iio.imread(tmp_path / "full" / "samples" / "step_00000004.gif")
  assert gif.shape[:3] == (5, 16, 16)
  assert sorted(os.listdir(tmp_path / "split" / "checkpoints")) == ["2", "4"]
  assert os.path.exists(tmp_path / "split" / "tokenizer.model")


def test_nan_guard_stops_and_keeps_last_good_checkpoint(tmp_path, helpers):
  data, work = helpers.episodes(), str(tmp_path / "run")
  train_and_evaluate(_cfg(helpers, 2), work, model=_model(helpers), episodes=data)
  with pytest.raises(NonFiniteError, match=r"non-finite loss at step 2 .*step 2\) is kept"):
    train_and_evaluate(_cfg(helpers, 4), work, model=_model(helpers, helpers.MLPDenoiser(nan_output=True)), episodes=data)
  assert sorted(os.listdir(os.path.join(work, "checkpoints"))) == ["2"]
  assert checkpoint.make_manager(work, _cfg(helpers, 4)).latest_step() == 2


@pytest.mark.skipif(jax.default_backend() == "gpu", reason="checks the error off a GPU")
def test_cudnn_attention_off_gpu_is_a_clear_error(helpers):
  from unipi_jax.training import networks
  c = helpers.planner_cfg(num_steps=1)
  c.model.overrides.attention_impl = "cudnn"
  with pytest.raises(ValueError, match="attention_impl='cudnn' needs a CUDA GPU"):
    networks.unet_config(c)
  c.model.overrides.attention_impl = None
  assert networks.unet_config(c).attention_impl is None


def test_deadline_stops_at_a_checkpoint_and_the_rerun_finishes(tmp_path, helpers):
  data = helpers.episodes()
  stopped = train_and_evaluate(_cfg(helpers, 4), str(tmp_path / "run"), model=_model(helpers),
                               episodes=data, deadline=0.0)  # already past: stop after 1 step
  assert int(stopped.step) == 1
  manager = checkpoint.make_manager(str(tmp_path / "run"), _cfg(helpers, 4))
  assert manager.latest_step() == 1
  done = train_and_evaluate(_cfg(helpers, 4), str(tmp_path / "run"), model=_model(helpers),
                            episodes=data)
  assert int(done.step) == 4


def test_past_the_deadline_a_run_trains_on_until_train_until_short_of_its_last_update(
    tmp_path, helpers):
  data, run = helpers.episodes(), str(tmp_path / "run")
  now = time.time()
  kw = dict(model=_model(helpers), episodes=data)
  # the deadline has passed, train_until is far: on to step 3 of 4, not 4
  assert int(train_and_evaluate(_cfg(helpers, 4), run, deadline=now - 1, train_until=now + 600,
                                **kw).step) == 3
  assert checkpoint.make_manager(run, _cfg(helpers, 4)).latest_step() == 3
  # a command that starts past its deadline at step 3 leaves the last update to the next one
  assert int(train_and_evaluate(_cfg(helpers, 4), run, deadline=now - 1, train_until=now + 600,
                                **kw).step) == 3
  # train_until passed too: one update, as a plain deadline (from step 0 of a fresh run)
  assert int(train_and_evaluate(_cfg(helpers, 4), str(tmp_path / "b"), deadline=now - 2,
                                train_until=now - 1, **kw).step) == 1
  assert int(train_and_evaluate(_cfg(helpers, 4), run, **kw).step) == 4
  with pytest.raises(ValueError, match="train_until=1.0 with deadline=2.0; expected a deadline"):
    train_and_evaluate(_cfg(helpers, 4), run, deadline=2.0, train_until=1.0, **kw)
  with pytest.raises(ValueError, match="train_until=1.0 with deadline=None"):
    train_and_evaluate(_cfg(helpers, 4), run, train_until=1.0, **kw)


def test_warm_start_from_exported_params(tmp_path, helpers):
  """`train.init_from`: a fresh run starts at the export's step from its (bf16) params."""
  import ml_dtypes
  from unipi_jax.eval import pretrained
  data = helpers.episodes()
  first = train_and_evaluate(_cfg(helpers, 2), str(tmp_path / "a"), model=_model(helpers),
                             episodes=data)
  pretrained.write_params(str(tmp_path / "export"), first.ema_params, step=2)
  c = _cfg(helpers, 2)
  c.train.init_from = str(tmp_path / "export")
  same = train_and_evaluate(c, str(tmp_path / "b"), model=_model(helpers), episodes=data)
  assert int(same.step) == 2    # already at num_steps: no update taken, the state saved as is
  assert checkpoint.make_manager(str(tmp_path / "b"), c).latest_step() == 2
  bf16 = lambda x: np.asarray(x).astype(ml_dtypes.bfloat16).astype(np.float32)
  jax.tree.map(lambda got, want: np.testing.assert_array_equal(np.asarray(got), bf16(want)),
               same.params, first.ema_params)
  c = _cfg(helpers, 4)
  c.train.init_from = str(tmp_path / "export")
  c.train.log_every = 1
  c.optim.lr, c.optim.warmup_steps = 1e-3, 8
  more = train_and_evaluate(c, str(tmp_path / "c"), model=_model(helpers), episodes=data)
  assert int(more.step) == 4
  # fresh optimizer moments and count: the updates at steps 2 and 3 are the warm-up's first two,
  # at lr 1e-3 * 0/8 and 1e-3 * 1/8, and the log says so (not the schedule at steps 2 and 3)
  logged = [json.loads(l) for l in open(tmp_path / "c" / "metrics.jsonl")]
  assert [m["step"] for m in logged] == [3, 4]
  np.testing.assert_allclose([m["lr"] for m in logged], [0.0, 1.25e-4], atol=1e-9)
  moved = jax.tree.leaves(jax.tree.map(lambda a, b: float(np.abs(np.asarray(a) - bf16(b)).max()),
                                       more.params, first.ema_params))
  assert max(moved) > 0
  c.train.init_from = str(tmp_path / "nowhere")
  with pytest.raises(ValueError, match="nowhere.*holds no exported parameters"):
    train_and_evaluate(c, str(tmp_path / "d"), model=_model(helpers), episodes=data)


def test_warm_start_fine_tunes_only_the_trainable_parameters(tmp_path, helpers):
  """`optim.trainable`: a fine-tune from an export moves the matched parameters, no other."""
  import ml_dtypes
  from unipi_jax.eval import pretrained
  from unipi_jax.params import param_name
  data = helpers.episodes()
  first = train_and_evaluate(_cfg(helpers, 2), str(tmp_path / "a"), model=_model(helpers),
                             episodes=data)
  pretrained.write_params(str(tmp_path / "export"), first.ema_params, step=2)
  names = [param_name(p) for p, _ in jax.tree_util.tree_flatten_with_path(first.ema_params)[0]]
  head = sorted(n for n in names if n.endswith("/kernel"))[-1].rsplit("/", 1)[0]
  c = _cfg(helpers, 5)
  c.train.init_from = str(tmp_path / "export")
  c.optim.warmup_steps = 0
  c.optim.trainable = f"^{head}/"
  tuned = train_and_evaluate(c, str(tmp_path / "b"), model=_model(helpers), episodes=data)
  assert int(tuned.step) == 5
  bf16 = lambda x: np.asarray(x).astype(ml_dtypes.bfloat16).astype(np.float32)
  moved = {param_name(p): float(np.abs(np.asarray(a) - bf16(b)).max()) for (p, a), b in zip(
      jax.tree_util.tree_flatten_with_path(tuned.params)[0], jax.tree.leaves(first.ema_params))}
  assert all(v > 0 for n, v in moved.items() if n.startswith(head + "/")), moved
  assert all(v == 0 for n, v in moved.items() if not n.startswith(head + "/")), moved
  assert len(moved) > 2
