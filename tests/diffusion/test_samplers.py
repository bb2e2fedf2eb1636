"""Both samplers against exact Gaussian denoisers; determinism, jit and vmap."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from unipi_jax import diffusion

MEAN, STD, SHAPE, STEPS = 0.5, 0.5, (4096, 4), 256
SCHEDULE = diffusion.cosine_schedule()
NOISE = np.random.default_rng(0).standard_normal((STEPS + 1,) + SHAPE).astype(np.float32)

CONFIGS = {  # name: (sampler kwargs, gamma for the recursion model)
    "ddim_eta0": dict(sampler="ddim", eta=0.0),
    "ddim_eta1": dict(sampler="ddim", eta=1.0),
    "ancestral": dict(sampler="ancestral"),
    "ancestral_gamma0": dict(sampler="ancestral", var_interp=0.0),
}


def _run_all(oracles, runs, noise=NOISE, num_steps=STEPS, mean=MEAN, std=STD):
  """Runs several sampler settings in ONE jitted program (one compile); returns numpy arrays.

  runs: {name: sampler kwargs, optionally with "prediction"}.
  """
  def one(nz, kw):
    prediction = kw.get("prediction", "v")
    fn = oracles.gaussian_denoiser(mean, std, prediction)
    return diffusion.sample(fn, None, nz.shape[1:], cond=None, schedule=SCHEDULE,
                            num_steps=num_steps, noise=nz, **kw)
  out = jax.jit(lambda nz: {name: one(nz, kw) for name, kw in runs.items()})(noise)
  return jax.tree.map(np.asarray, out)


@pytest.fixture(scope="module")
def samples(oracles):
  return _run_all(oracles, CONFIGS)


@pytest.mark.parametrize("name", list(CONFIGS))
def test_matches_exact_discrete_law(samples, oracles, name):
  """Sample moments equal the float64 propagation of the same discrete steps."""
  kw = CONFIGS[name]
  want_m, want_s = oracles.predicted_moments(MEAN, STD, STEPS, kw["sampler"], kw.get("eta", 0.0),
                                     kw.get("var_interp", 1.0))
  x = samples[name]
  se_mean, se_std = STD / np.sqrt(x.size), STD / np.sqrt(2 * x.size)
  assert abs(x.mean() - want_m) < 5 * se_mean
  assert abs(x.std() - want_s) < 5 * se_std


@pytest.mark.parametrize("name", list(CONFIGS))
def test_recovers_the_data_distribution(samples, name):
  x = samples[name]
  assert abs(x.mean() - MEAN) < 0.02
  assert abs(x.std() / STD - 1) < 0.03, x.std()


def test_ddim_eta1_is_the_ancestral_step(samples):
  np.testing.assert_allclose(samples["ddim_eta1"], samples["ancestral"], atol=1e-4)


def test_parametrisations_give_the_same_samples(oracles):
  runs = {p: dict(sampler="ddim", prediction=p) for p in diffusion.PREDICTIONS}
  out = _run_all(oracles, runs, NOISE[:17, :64], 16)
  np.testing.assert_allclose(out["eps"], out["v"], atol=2e-4)
  np.testing.assert_allclose(out["x0"], out["v"], atol=2e-4)


def test_identical_noise_identical_output_and_vmap(oracles):
  fn = oracles.gaussian_denoiser(MEAN, STD)
  one = lambda nz: diffusion.sample(fn, None, (8, 3), cond=None, schedule=SCHEDULE, num_steps=8,
                                    sampler="ancestral", noise=nz)
  noises = np.stack([oracles.unit_noise(8, (8, 3), seed=s) for s in range(3)])
  batched = np.asarray(jax.jit(jax.vmap(one))(noises))
  single = jax.jit(one)
  for i in range(3):
    np.testing.assert_allclose(batched[i], single(noises[i]), atol=1e-6)
  np.testing.assert_array_equal(single(noises[0]), single(noises[0].copy()))
  assert not np.allclose(batched[0], batched[1])


def test_rng_path_equals_documented_noise_stack_under_vmap(oracles):
  fn = oracles.gaussian_denoiser(MEAN, STD)
  shape, n = (6, 2), 2

  def both(rng):
    kw = dict(cond=None, schedule=SCHEDULE, num_steps=n, sampler="ddim", eta=0.7)
    stack = jnp.stack([jax.random.normal(jax.random.fold_in(rng, k), shape)
                       for k in range(n + 1)])
    return (diffusion.sample(fn, rng, shape, **kw),
            diffusion.sample(fn, None, shape, noise=stack, **kw))

  keys = jax.random.split(jax.random.key(0, impl="rbg"), 2)
  from_rng, from_noise = jax.jit(jax.vmap(both))(keys)  # also: the rng path under vmap
  np.testing.assert_allclose(from_rng, from_noise, atol=1e-6)
  assert not np.allclose(from_rng[0], from_rng[1])


def test_clip_and_dynamic_threshold_bound_the_output(oracles):
  runs = {"plain": dict(sampler="ddim"), "clip": dict(sampler="ddim", clip_x0=1.0),
          "dyn": dict(sampler="ddim", dynamic_threshold=0.9)}
  out = _run_all(oracles, runs, NOISE[:9, :256], 8, mean=0.0, std=3.0)  # data far outside [-1, 1]
  assert np.abs(out["plain"]).max() > 2.0
  assert np.abs(out["clip"]).max() <= 1.0 and np.abs(out["dyn"]).max() <= 1.0 + 1e-6
  at_bound = lambda x: np.mean(np.abs(x) >= 1.0 - 1e-6)
  assert at_bound(out["dyn"]) < at_bound(out["clip"])  # rescales instead of saturating


def test_dynamic_thresholding_by_hand():
  x = np.array([[0.5, -3.0, 2.0, 1.0], [0.1, -0.2, 0.3, 0.4]], np.float32)
  got = np.asarray(diffusion.dynamic_thresholding(x, 0.5))
  s0 = 1.5  # median of |x0| = (1 + 2) / 2; row 2's median 0.25 is raised to 1
  np.testing.assert_allclose(got[0], np.clip(x[0], -s0, s0) / s0, rtol=1e-6)
  np.testing.assert_allclose(got[1], x[1], rtol=1e-6)


def _sdedit_moments(x_start, t_start, mean=MEAN, std=STD):
  """Exact laws of the output when the chain starts at z = alpha x* + sigma eps, t = t_start.

  For Gaussian data the probability-flow ODE maps z_t to m + s (z_t - alpha m) / r with
  r^2 = alpha^2 s^2 + sigma^2 (it keeps the standardised value), so DDIM (eta 0) returns
  N(m + s alpha (x* - m) / r, (s sigma / r)^2). The exact reverse SDE returns a draw of
  p(x | z_t) = N(m + k (z_t - alpha m), s^2 sigma^2 / r^2), k = alpha s^2 / r^2, averaged
  over eps: mean m + k alpha (x* - m), variance k^2 sigma^2 + s^2 sigma^2 / r^2.
  """
  t_min, t_max = np.arctan(np.exp(-10.0)), np.arctan(np.exp(10.0))
  logsnr = -2.0 * np.log(np.tan(t_min + t_start * (t_max - t_min)))
  alpha2 = 1.0 / (1.0 + np.exp(-logsnr))
  alpha, sigma2 = np.sqrt(alpha2), 1.0 - alpha2
  r = np.sqrt(alpha2 * std ** 2 + sigma2)
  k = alpha * std ** 2 / r ** 2
  ddim = (mean + std * alpha * (x_start - mean) / r, std * np.sqrt(sigma2) / r)
  sde = (mean + k * alpha * (x_start - mean),
         np.sqrt(k ** 2 * sigma2 + std ** 2 * sigma2 / r ** 2))
  return ddim, sde


@pytest.mark.parametrize("t_start", [0.3, 0.6])
def test_part_way_start_matches_the_exact_gaussian_law(oracles, t_start):
  """SDEdit: from x* = 1.5 noised to t_start, DDIM follows the ODE's affine map and the
  ancestral chain the posterior; both against the closed forms of `_sdedit_moments`."""
  x_start = jnp.full(SHAPE, 1.5)
  fn = oracles.gaussian_denoiser(MEAN, STD)
  run = lambda **kw: np.asarray(jax.jit(lambda nz: diffusion.sample(
      fn, None, SHAPE, cond=None, schedule=SCHEDULE, num_steps=STEPS, noise=nz,
      x_start=x_start, t_start=t_start, **kw))(NOISE))
  (m_ode, s_ode), (m_sde, s_sde) = _sdedit_moments(1.5, t_start)
  assert m_ode != pytest.approx(m_sde, abs=0.01)     # the two laws differ: the test can tell
  for x, m, s in ((run(sampler="ddim"), m_ode, s_ode), (run(sampler="ancestral"), m_sde, s_sde)):
    n = x.size
    assert abs(x.mean() - m) < 5 * s / np.sqrt(n) + 2e-3, (x.mean(), m)
    assert abs(x.std() - s) < 5 * s / np.sqrt(2 * n) + 2e-3, (x.std(), s)


def test_part_way_start_at_t1_is_the_plain_chain(oracles):
  """t_start = 1 with any x_start is the chain from pure noise (alpha(1) ~ 7e-5)."""
  fn = oracles.gaussian_denoiser(MEAN, STD)
  nz = NOISE[:17, :64]
  plain = diffusion.sample(fn, None, nz.shape[1:], cond=None, schedule=SCHEDULE, num_steps=16,
                           noise=nz)
  start = diffusion.sample(fn, None, nz.shape[1:], cond=None, schedule=SCHEDULE, num_steps=16,
                           noise=nz, x_start=jnp.ones(nz.shape[1:]), t_start=1.0)
  np.testing.assert_allclose(np.asarray(start), np.asarray(plain), atol=1e-3)


def test_part_way_start_rejects_bad_arguments(oracles):
  fn = oracles.gaussian_denoiser(MEAN, STD)
  kw = dict(cond=None, schedule=SCHEDULE, num_steps=4, noise=NOISE[:5, :8])
  with pytest.raises(ValueError, match="t_start=0.5 starts part-way and needs x_start"):
    diffusion.sample(fn, None, (8, 4), t_start=0.5, **kw)
  with pytest.raises(ValueError, match=r"t_start must be a number in \(0, 1\], got 0"):
    diffusion.sample(fn, None, (8, 4), x_start=jnp.zeros((8, 4)), t_start=0, **kw)
  with pytest.raises(ValueError, match=r"x_start must have the sample shape \(8, 4\), got \(8, 3\)"):
    diffusion.sample(fn, None, (8, 4), x_start=jnp.zeros((8, 3)), t_start=0.5, **kw)
