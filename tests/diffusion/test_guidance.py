"""Classifier-free guidance: one batched call, hand-combined outputs, w = 0, Gaussian check."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from unipi_jax import diffusion

B, D = 4, 3
SCHEDULE = diffusion.cosine_schedule()


def _recording_fn(calls):
  def fn(z, logsnr, cond):
    calls.append((z.shape, logsnr.shape, cond["a"].shape))
    return z * cond["a"][:, None] + logsnr[:, None]
  return fn


def test_guided_denoise_is_one_batched_call_combined_by_hand():
  z = np.arange(B * D, dtype=np.float32).reshape(B, D) / 10
  logsnr = np.array([-1.0, 0.0, 1.0, 2.0], np.float32)
  cond = {"a": np.array([1.0, 2.0, 3.0, 4.0], np.float32)}
  calls = []
  got = diffusion.guided_denoise(_recording_fn(calls), z, logsnr, cond, 1.5)
  assert calls == [((2 * B, D), (2 * B,), (2 * B,))]
  c_out, u_out = z * cond["a"][:, None] + logsnr[:, None], 0 * z + logsnr[:, None]
  np.testing.assert_allclose(got, 2.5 * c_out - 1.5 * u_out, rtol=1e-6)
  # a given uncond and one weight per example
  w = np.array([0.0, 1.0, 2.0, 3.0], np.float32)
  got = diffusion.guided_denoise(_recording_fn([]), z, logsnr, cond, w,
                                 uncond={"a": np.full(B, 0.5, np.float32)})
  u_out = 0.5 * z + logsnr[:, None]
  np.testing.assert_allclose(got, (1 + w[:, None]) * c_out - w[:, None] * u_out, rtol=1e-6)
  calls = []
  diffusion.guided_denoise(_recording_fn(calls), z, logsnr, cond, 0.0)
  assert calls == [((B, D), (B,), (B,))]  # w = 0 (Python) skips the unconditional branch


def test_guiding_v_equals_guiding_eps():
  """The documented claim: guidance on the v output is eps-space guidance."""
  rng = np.random.default_rng(0)
  z, v_c, v_u = (rng.standard_normal((B, D)).astype(np.float32) for _ in range(3))
  logsnr = np.array([-4.0, -1.0, 1.0, 4.0], np.float32)
  table = {0: v_c, 1: v_u}
  fn = lambda zz, l, c: jnp.concatenate([table[0], table[1]])  # cond batch first, then uncond
  cond = {"a": np.ones((B,), np.float32)}

  @jax.jit
  def both():
    guided_v = diffusion.guided_denoise(fn, z, logsnr, cond, 3.0)
    eps = lambda v: diffusion.convert(v, z, logsnr, "v", "eps")
    return eps(guided_v), 4.0 * eps(v_c) - 3.0 * eps(v_u)

  from_v, in_eps = both()
  np.testing.assert_allclose(from_v, in_eps, atol=1e-5)


def test_sampler_calls_the_model_once_per_step_with_batch_2b():
  calls = []
  cond = {"a": jnp.ones((B,))}
  jax.eval_shape(lambda: diffusion.sample(
      _recording_fn(calls), jax.random.key(0), (B, D), cond=cond, schedule=SCHEDULE,
      num_steps=3, sampler="ancestral", guidance_weight=2.0))
  assert calls == [((2 * B, D), (2 * B,), (2 * B,))]  # one traced call inside the scan


def test_cfg_on_conditional_gaussians(oracles):
  """Data N(c, s^2) given cond c, N(0, s^2) for the null cond; the exact denoiser is affine
  in the mean, so guidance w must equal sampling the conditional model at mean (1 + w) c."""
  n, std, steps = 2048, 0.3, 64
  c = np.where(np.arange(n) % 2 == 0, 1.0, -1.0).astype(np.float32)[:, None] * np.ones((1, 2))
  noise = np.random.default_rng(1).standard_normal((steps + 1, n, 2)).astype(np.float32)
  fn = oracles.conditional_denoiser(std)
  run = lambda cond, w: diffusion.sample(fn, None, (n, 2), cond=cond, schedule=SCHEDULE,
                                         num_steps=steps, noise=noise, guidance_weight=w)

  @jax.jit
  def all_runs(c):
    return (run(c, 0.0), run(c, jnp.float32(0.0)), run(c, 2.0), run(3.0 * c, 0.0))

  plain, w0_batched, w2, scaled = jax.tree.map(np.asarray, all_runs(c))
  np.testing.assert_allclose(w0_batched, plain, atol=1e-6)
  np.testing.assert_allclose(w2, scaled, atol=1e-4)
  for sign in (1.0, -1.0):
    x = plain[c[:, 0] == sign]
    assert abs(x.mean() - sign) < 0.02 and abs(x.std() / std - 1) < 0.05
    assert abs(w2[c[:, 0] == sign].mean() - 3 * sign) < 0.03


def _video_cond():
  """A hand-made video condition: ids, mask, first frame and low-res clip, batch 2."""
  return {"text_ids": np.array([[5, 7, 0], [3, 0, 0]], np.int32),
          "text_mask": np.array([[True, True, False], [True, False, False]]),
          "first_frame": np.full((2, 2, 2, 3), 0.25, np.float32),
          "lowres": np.full((2, 2, 2, 2, 3), -0.5, np.float32)}


def test_null_text_keeps_frames_and_zeroes_text():
  cond = _video_cond()
  null = diffusion.guidance.null_text(cond)
  assert sorted(null) == sorted(cond)
  np.testing.assert_array_equal(null["text_ids"], np.zeros((2, 3), np.int32))
  assert null["text_mask"].dtype == bool and not null["text_mask"].any()
  np.testing.assert_array_equal(null["first_frame"], cond["first_frame"])
  np.testing.assert_array_equal(null["lowres"], cond["lowres"])
  emb = {"text": np.ones((2, 3, 4), np.float32), "text_mask": cond["text_mask"],
         "first_frame": cond["first_frame"]}
  null = diffusion.guidance.null_text(emb)
  assert not null["text"].any() and not null["text_mask"].any()
  np.testing.assert_array_equal(null["first_frame"], emb["first_frame"])
  with pytest.raises(ValueError, match="none of the keys"):
    diffusion.guidance.null_text({"first_frame": cond["first_frame"]})


def test_text_dropout_at_p1_keeps_frames_and_at_p0_keeps_all():
  cond = _video_cond()
  keys = diffusion.guidance.TEXT_KEYS
  drop = jax.jit(lambda c, r, p: diffusion.drop_condition(c, r, p, keys=keys))
  out = drop(cond, jax.random.key(0), 1.0)
  assert not np.asarray(out["text_ids"]).any() and not np.asarray(out["text_mask"]).any()
  np.testing.assert_array_equal(out["first_frame"], cond["first_frame"])
  np.testing.assert_array_equal(out["lowres"], cond["lowres"])
  out = drop(cond, jax.random.key(0), 0.0)
  for k in cond:
    np.testing.assert_array_equal(out[k], cond[k])
  # p = 0.5 on many examples: the same examples lose ids and mask, frames never change
  big = jax.tree.map(lambda x: np.repeat(x, 200, axis=0), cond)
  out = drop(big, jax.random.key(1), 0.5)
  dropped = ~np.asarray(out["text_mask"]).any(1)
  assert 0.35 < dropped.mean() < 0.65
  np.testing.assert_array_equal(np.asarray(out["text_ids"]).any(1), ~dropped)
  np.testing.assert_array_equal(out["first_frame"], big["first_frame"])


def test_guided_denoise_with_text_null_keeps_the_frame_term():
  """s = first frame + text term: guidance with the text-only null amplifies the text
  term only; the all-zero default null would amplify the frame too."""
  cond = _video_cond()
  fn = lambda z, l, c: (z + c["first_frame"][:, 0, 0, :1]
                        + jnp.sum(c["text_mask"], axis=1, keepdims=True))
  z, logsnr = np.zeros((2, 1), np.float32), np.zeros((2,), np.float32)
  got = diffusion.guided_denoise(fn, z, logsnr, cond, 2.0,
                                 uncond=diffusion.guidance.null_text(cond))
  np.testing.assert_allclose(got, [[0.25 + 3 * 2.0], [0.25 + 3 * 1.0]], rtol=1e-6)
  got = diffusion.guided_denoise(fn, z, logsnr, cond, 2.0)
  np.testing.assert_allclose(got, [[3 * 0.25 + 3 * 2.0], [3 * 0.25 + 3 * 1.0]], rtol=1e-6)
