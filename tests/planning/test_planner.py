"""Hierarchical planner with stand-in denoisers whose outputs are known in closed form.

The stand-ins predict x0 (prediction="x0") directly from the condition, so a
deterministic DDIM run ends exactly at the (guided) prediction:
  coarse: x0_hat = first_frame tiled over time + 0.1 * (frame index + 1) * text on
  tsr:    x0_hat = lowres with every frame repeated twice + 0.05 * text on
where "text on" is 1 when the text mask has a token and 0 for the null text.
With classifier-free guidance the coarse result is
  (1 + w) * x0_hat(cond) - w * x0_hat(null) = ff + (1 + w) * 0.1 * (k + 1),
because the null condition drops the text only and keeps the first frame (and
the TSR's low-res video: its result is lowres repeated + (1 + w_tsr) * 0.05).
"""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from unipi_jax import diffusion
from unipi_jax.planning import planner as P

B, TC, TF, H, W, C, L = 2, 5, 10, 4, 6, 3, 3


def _text_on(cond):
  return jnp.any(cond["text_mask"], axis=1).astype(jnp.float32)[:, None, None, None, None]


def coarse_apply(params, z, logsnr, cond):
  ramp = params["step"] * jnp.arange(1, z.shape[1] + 1, dtype=z.dtype)[None, :, None, None, None]
  assert cond["text_ids"].shape[0] == z.shape[0]
  return jnp.broadcast_to(cond["first_frame"][:, None], z.shape) + ramp * _text_on(cond)


TSR_TEXT = 0.05


def tsr_apply(params, z, logsnr, cond):
  return (jnp.repeat(cond["lowres"], z.shape[1] // cond["lowres"].shape[1], axis=1)
          + TSR_TEXT * _text_on(cond))


def _models(tsr=True):
  return P.PlannerModels(coarse_apply=coarse_apply, tsr_apply=tsr_apply if tsr else None,
                         schedule=diffusion.cosine_schedule(), coarse_frames=TC, fine_frames=TF,
                         frame_stride=2, prediction="x0")


@pytest.fixture(scope="module")
def inputs():
  ff = jax.random.uniform(jax.random.PRNGKey(0), (B, H, W, C), minval=-0.3, maxval=0.3)
  text = {"text_ids": jnp.ones((B, L), jnp.int32), "text_mask": jnp.ones((B, L), bool)}
  return ff, text


@pytest.mark.parametrize("w,w_tsr,sampler", [(0.0, 0.0, "ddim"), (1.5, 2.0, "ddim"),
                                             (0.5, 0.0, "ancestral")])
def test_coarse_then_tsr_closed_form(inputs, w, w_tsr, sampler):
  """Guidance per stage; the null keeps the first frame and the low-res video."""
  ff, text = inputs
  models = _models()
  fn = jax.jit(lambda ff, text, rng: P.sample_plan(
      {"step": 0.1}, {}, ff, text, rng, models=models,
      coarse=P.SampleConfig(w, sampler, 4), tsr=P.SampleConfig(w_tsr, "ddim", 3),
      return_coarse=True))
  video, coarse = fn(ff, text, jax.random.PRNGKey(1))
  assert video.shape == (B, TF, H, W, C) and coarse.shape == (B, TC, H, W, C)
  k = 0.1 * np.arange(1, TC + 1)[None, :, None, None, None]
  want = np.clip(np.asarray(ff)[:, None] + (1 + w) * k, -1, 1)
  np.testing.assert_allclose(coarse, want, atol=2e-5)
  np.testing.assert_allclose(video, np.clip(np.repeat(want, 2, axis=1) + (1 + w_tsr) * TSR_TEXT,
                                            -1, 1), atol=2e-5)
  assert models.horizon == TF and models.coarse_stride == 4


def test_without_temporal_hierarchy(inputs):
  ff, text = inputs
  video = P.sample_plan({"step": 0.0}, None, ff, text, jax.random.PRNGKey(0), models=_models(False),
                        coarse=P.SampleConfig(0.0, "ddim", 2))
  assert video.shape == (B, TC, H, W, C)
  np.testing.assert_allclose(video, np.broadcast_to(np.asarray(ff)[:, None], video.shape), atol=2e-5)


def test_dirac_prior_reaches_the_coarse_stage(inputs):
  ff, text = inputs
  goal = jnp.full((B, H, W, C), -0.7)
  prior = diffusion.DiracPrior.on_frames(goal, 2, TC)
  video, coarse = P.sample_plan({"step": 0.1}, {}, ff, text, jax.random.PRNGKey(2), models=_models(),
                                coarse=P.SampleConfig(1.0, "ddim", 4), tsr=P.SampleConfig(0.0, "ddim", 2),
                                prior=prior, return_coarse=True)
  np.testing.assert_allclose(coarse[:, 2], goal, atol=1e-6)
  # the TSR stand-in carries it to frames 4, 5 (plus its text term, unguided)
  np.testing.assert_allclose(video[:, 4], goal + TSR_TEXT, atol=1e-6)
  np.testing.assert_allclose(coarse[:, 1], np.clip(np.asarray(ff) + 2 * 0.2, -1, 1), atol=2e-5)


def test_bad_arguments_fail_before_sampling(inputs):
  ff, text = inputs
  m = _models()
  with pytest.raises(ValueError, match="sampler"):
    P.sample_plan({"step": 0.1}, {}, ff, text, jax.random.PRNGKey(0), models=m,
                  coarse=P.SampleConfig(1.0, "euler", 4))
  with pytest.raises(ValueError, match="num_steps"):
    P.sample_plan({"step": 0.1}, {}, ff, text, jax.random.PRNGKey(0), models=m,
                  coarse=P.SampleConfig(1.0, "ddim", 0))
  with pytest.raises(ValueError, match="text must be a dict"):
    P.sample_plan({"step": 0.1}, {}, ff, {"ids": text["text_ids"]}, jax.random.PRNGKey(0), models=m,
                  coarse=P.SampleConfig())
  with pytest.raises(ValueError, match="first_frame"):
    P.sample_plan({"step": 0.1}, {}, ff[0], text, jax.random.PRNGKey(0), models=m,
                  coarse=P.SampleConfig())


def test_host_planner_numpy_in_out():
  models = _models()
  tokenize = lambda sents: (np.ones((len(sents), L), np.int32), np.ones((len(sents), L), bool))
  host = P.HostPlanner(models, {"coarse": {"step": 0.0}, "tsr": {}}, tokenize,
                       coarse=P.SampleConfig(0.0, "ddim", 2))
  frame = np.full((H, W, C), 200, np.uint8)
  video = host(frame, "put a red block in the box", seed=3)
  assert video.dtype == np.uint8 and video.shape == (TF, H, W, C)
  # 200 -> 200/127.5 - 1, + TSR_TEXT (unguided) -> round(200 + 0.05 * 127.5) = 206
  assert np.abs(video.astype(int) - 206).max() <= 1
  with pytest.raises(ValueError, match="instructions"):
    host(np.stack([frame, frame]), ["one"])


def _identity_x0(params, z, logsnr, cond):
  """x0_hat = z / alpha: DDIM then ends at x_start + (sigma / alpha)(t_start) * eps."""
  alpha = jnp.sqrt(jax.nn.sigmoid(logsnr))[:, None, None, None, None]
  return z / alpha


def _repeat_lowres(params, z, logsnr, cond):
  return jnp.repeat(cond["lowres"], z.shape[1] // cond["lowres"].shape[1], axis=1)


def _denoise(inputs, tsr_apply, t_start=0.002):
  ff, text = inputs
  video = jax.random.uniform(jax.random.PRNGKey(3), (B, TF, H, W, C), minval=-0.8, maxval=0.8)
  models = P.PlannerModels(coarse_apply=_identity_x0, tsr_apply=tsr_apply,
                           schedule=diffusion.cosine_schedule(), coarse_frames=TC,
                           fine_frames=TF, frame_stride=2, prediction="x0")
  out = jax.jit(lambda v, rng: P.denoise_plan(
      {}, {}, ff, text, v, rng, models=models, t_start=t_start,
      coarse=P.SampleConfig(0.0, "ddim", 3), tsr=P.SampleConfig(0.0, "ddim", 2)))(
          video, jax.random.PRNGKey(4))
  return np.asarray(video), np.asarray(out)


def test_denoise_plan_starts_both_stages_from_the_given_video(inputs):
  """At t_start = 0.002 (sigma / alpha = 0.003) an identity denoiser returns its start:
  the TSR stage starts from the whole video, and it is conditioned on the coarse stage's
  result, which started from the video's coarse frames (fine frames 1, 3, 5, ...)."""
  video, out = _denoise(inputs, _identity_x0)
  np.testing.assert_allclose(out, video, atol=0.02)
  video, out = _denoise(inputs, _repeat_lowres)
  coarse = video[:, 1::2]
  np.testing.assert_allclose(out, np.repeat(coarse, 2, axis=1), atol=0.02)
  assert np.abs(out - video).max() > 0.1        # the two checks differ: the wiring is seen


def test_denoise_plan_noise_grows_with_t_start(inputs):
  """From t_start = 0.5 (sigma / alpha = tan(pi / 4) = 1) the identity chain returns
  x_start + eps, clipped to [-1, 1]: far from the start, unlike at 0.002."""
  video, out = _denoise(inputs, _identity_x0, t_start=0.5)
  assert np.abs(out - video).mean() > 0.3


def test_denoise_plan_rejects_a_video_of_the_wrong_shape(inputs):
  ff, text = inputs
  with pytest.raises(ValueError, match=r"video has shape \(2, 9, 4, 6, 3\); expected"):
    P.denoise_plan({}, {}, ff, text, jnp.zeros((B, TF - 1, H, W, C)), jax.random.PRNGKey(0),
                   models=_models(), t_start=0.5, coarse=P.SampleConfig())
  with pytest.raises(ValueError, match=r"t_start must be a number in \(0, 1\], got 1.5"):
    P.denoise_plan({}, {}, ff, text, jnp.zeros((B, TF, H, W, C)), jax.random.PRNGKey(0),
                   models=_models(), t_start=1.5, coarse=P.SampleConfig())
