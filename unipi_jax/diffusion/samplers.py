"""Ancestral (DDPM) and DDIM samplers in continuous time, as one `lax.scan`.

Time grid: t_i = i / N, i = N, ..., 0 (uniform in t, N = num_steps). Step k
(k = 1..N) moves z from t = t_{N-k+1} to s = t_{N-k}; the model is called once per
step (twice in one batch with guidance). The output is the x0 estimate of the
last step (taken at t = 1/N); it is not renoised to s = 0.

With c = 1 - SNR_t / SNR_s = -expm1(logsnr_t - logsnr_s) in (0, 1], the x0 estimate
x0_hat and the matching eps_hat = (z_t - alpha_t x0_hat) / sigma_t, every update is

  z_s = alpha_s x0_hat + d_eps * eps_hat + d_noise * xi,  xi ~ N(0, I):

  DDIM (eta):      d_eps = sigma_s sqrt(1 - eta^2 c),  d_noise = eta sigma_s sqrt(c)
  ancestral (gamma = var_interp):
                   d_eps = sigma_s sqrt(1 - c),  d_noise = sqrt(c) sigma_s^gamma sigma_t^(1-gamma)

Ancestral is the DDPM / VDM step with the posterior q(z_s | z_t, x = x0_hat),
whose mean is alpha_s x0_hat + sigma_s sqrt(1 - c) eps_hat and whose variance is
c sigma_s^2 ("posterior variance", gamma = 1, the default, as in VDM). gamma < 1
interpolates in log space towards the forward variance sigma_{t|s}^2 = c sigma_t^2
(gamma = 0, DDPM's larger choice), as in improved DDPM / Imagen Video. DDIM with
eta = 1 therefore equals ancestral with gamma = 1; DDIM with eta = 0 is the
deterministic probability-flow discretisation.
"""
import jax
import jax.numpy as jnp

from unipi_jax.diffusion.guidance import guided_denoise
from unipi_jax.diffusion.objectives import x0_eps_from_prediction
from unipi_jax.diffusion.priors import as_prior_tuple
from unipi_jax.diffusion.schedules import alpha_sigma, batch_broadcast
from unipi_jax.diffusion.thresholding import threshold_x0
from unipi_jax.diffusion.validation import check_sample_args, check_start


def update_coefficients(logsnr_t, logsnr_s, sampler, eta=0.0, var_interp=1.0):
  """(alpha_s, d_eps, d_noise) of the update z_s = alpha_s x0 + d_eps eps + d_noise xi."""
  c = -jnp.expm1(logsnr_t - logsnr_s)
  alpha_s, sigma_s = alpha_sigma(logsnr_s)
  if sampler == "ddim":
    return alpha_s, sigma_s * jnp.sqrt(1.0 - eta ** 2 * c), eta * sigma_s * jnp.sqrt(c)
  _, sigma_t = alpha_sigma(logsnr_t)
  d_eps = sigma_s * jnp.exp(0.5 * (logsnr_t - logsnr_s))
  return alpha_s, d_eps, jnp.sqrt(c) * sigma_s ** var_interp * sigma_t ** (1.0 - var_interp)


def _is_stochastic(sampler, eta):
  return sampler == "ancestral" or not (isinstance(eta, (int, float)) and eta == 0)


def _estimate(z, logsnr, *, denoise_fn, cond, uncond, guidance_weight, prediction, priors,
              clip_x0, dynamic_threshold):
  """(x0_hat, eps_hat) at (z, logsnr [B]) after guidance, priors and thresholding."""
  out = guided_denoise(denoise_fn, z, logsnr, cond, guidance_weight, uncond)
  if jnp.shape(out) != z.shape:
    raise ValueError(f"denoise_fn returned shape {jnp.shape(out)}, expected {z.shape}")
  x0, eps = x0_eps_from_prediction(out.astype(jnp.float32), z, logsnr, prediction)
  for p in priors:
    x0 = p.guide_x0(x0, z, logsnr)
  x0 = threshold_x0(x0, clip_x0, dynamic_threshold)
  for p in priors:
    x0 = p.constrain_x0(x0)
  if priors or clip_x0 is not None or dynamic_threshold is not None:
    alpha, sigma = alpha_sigma(logsnr)
    eps = (z - batch_broadcast(alpha, z) * x0) / batch_broadcast(sigma, z)
  return x0, eps


def sample(denoise_fn, rng, shape, *, cond, schedule, num_steps, sampler="ddim",
           guidance_weight=0.0, prior=None, noise=None, prediction="v", eta=0.0,
           clip_x0=None, dynamic_threshold=None, uncond=None, var_interp=1.0,
           x_start=None, t_start=1.0):
  """Draws x0 [*shape] by reverse diffusion; pure, jittable and vmappable.

  Args:
    denoise_fn: `denoise_fn(z_t [*shape], logsnr float32[B], cond) -> output [*shape]`
      (with guidance it gets a batch of 2B: cond first, then uncond).
    rng: PRNG key; ignored when `noise` is given (may then be None).
    shape: static sample shape [B, ...], e.g. (B, T, H, W, C) for videos.
    cond: condition pytree with leading dim B, or None for an unconditional model.
    schedule: a `Schedule`. num_steps: static int N >= 1 (N model evaluations).
    sampler: "ddim" or "ancestral" (see the module docstring).
    guidance_weight: w of (1 + w) s(z|c) - w s(z); Python 0 skips the uncond branch.
    prior: None, a DiracPrior / ScorePrior, or a sequence of them (priors.py).
    noise: optional float[N + 1, *shape]. noise[0] is the initial z_1 and noise[k]
      the unit normal xi used by step k (k = 1..N). The last step returns x0_hat, so
      noise[N] is never read (it keeps the layout uniform); DDIM with eta = 0 reads
      only noise[0]. Without `noise`, noise[k] = normal(fold_in(rng, k), shape), so
      passing that stack as `noise` reproduces the rng path exactly.
    prediction: the model's output type, "v" (default), "eps" or "x0". v is the
      default because x0 = alpha z - sigma v and eps = sigma z + alpha v are
      well-conditioned over the whole log-SNR range [-20, 20], where eps-prediction
      divides by alpha (4.5e-5 at logsnr = -20) and x0-prediction by sigma; it is
      also Imagen Video's choice, which the paper follows.
    eta: DDIM noise level in [0, 1] (DDIM only).
    clip_x0: clip x0_hat to [-clip_x0, clip_x0] each step (1.0 for images in [-1, 1]).
    dynamic_threshold: Imagen's percentile p in (0, 1), e.g. 0.995 (range from clip_x0, else 1).
    uncond: the unconditional condition; defaults to zeros like `cond`.
    var_interp: ancestral variance interpolation gamma in [0, 1]; 1 = posterior variance.
    x_start, t_start: start part-way (SDEdit): with `x_start` float[*shape] the chain
      begins at z = alpha(t_start) x_start + sigma(t_start) noise[0] and runs its
      num_steps over the grid t_i = t_start * i / N instead of from pure noise at
      t = 1. t_start is a static float in (0, 1]; without x_start it must be 1.

  Returns:
    float32[*shape], the final x0 estimate.

  Example (data is the point mass x = cond, so the exact denoiser is known; with
  guidance_weight=w the same call returns (1 + w) * cond, the null condition being 0):

  >>> import jax, jax.numpy as jnp
  >>> from unipi_jax import diffusion
  >>> def denoise_fn(z, logsnr, cond):  # exact v-prediction when x0 = cond
  ...   return diffusion.convert(cond, z, logsnr, "x0", "v")
  >>> cond = jnp.arange(6.0).reshape(2, 3) / 6
  >>> sample_fn = jax.jit(lambda rng, cond: diffusion.sample(
  ...     denoise_fn, rng, (2, 3), cond=cond, schedule=diffusion.cosine_schedule(),
  ...     num_steps=16, sampler="ddim"))
  >>> x = sample_fn(jax.random.key(0), cond)
  >>> x.shape, bool(jnp.allclose(x, cond, atol=1e-4))
  ((2, 3), True)
  """
  priors = as_prior_tuple(prior)
  shape = check_sample_args(
      rng=rng, shape=shape, cond=cond, schedule=schedule, num_steps=num_steps,
      sampler=sampler, guidance_weight=guidance_weight, priors=priors, noise=noise,
      prediction=prediction, eta=eta, clip_x0=clip_x0, dynamic_threshold=dynamic_threshold,
      uncond=uncond, var_interp=var_interp)
  estimate = lambda z, l: _estimate(
      z, l, denoise_fn=denoise_fn, cond=cond, uncond=uncond, guidance_weight=guidance_weight,
      prediction=prediction, priors=priors, clip_x0=clip_x0, dynamic_threshold=dynamic_threshold)
  stochastic = _is_stochastic(sampler, eta)
  batch = shape[0]
  t_start = check_start(x_start, t_start, shape)
  logsnrs = schedule.logsnr(jnp.linspace(t_start, 0.0, num_steps + 1))

  def noise_at(k):
    if noise is not None:
      return jnp.asarray(noise[k], jnp.float32)
    return jax.random.normal(jax.random.fold_in(rng, k), shape, jnp.float32)

  def step(carry, xs):
    z, _ = carry
    k, step_noise = xs
    logsnr_t, logsnr_s = logsnrs[k - 1], logsnrs[k]
    x0, eps = estimate(z, jnp.full((batch,), logsnr_t))
    alpha_s, d_eps, d_noise = update_coefficients(logsnr_t, logsnr_s, sampler, eta, var_interp)
    z = alpha_s * x0 + d_eps * eps
    if stochastic:
      xi = step_noise if noise is not None else noise_at(k)
      z = z + d_noise * xi
    spread = jnp.full((batch,), jnp.sqrt(d_eps ** 2 + d_noise ** 2))
    for p in priors:
      z = p.constrain_z(z, jnp.full((batch,), logsnr_s), spread, x0)
    return (z, x0), None

  z = noise_at(0)
  if x_start is not None:
    alpha0, sigma0 = alpha_sigma(logsnrs[0])
    z = alpha0 * jnp.asarray(x_start, jnp.float32) + sigma0 * z
  for p in priors:
    z = p.init_z(z, jnp.full((batch,), logsnrs[0]))
  steps = jnp.arange(1, num_steps + 1)
  step_noises = jnp.asarray(noise[1:], jnp.float32) if noise is not None and stochastic else None
  (_, x0), _ = jax.lax.scan(step, (z, jnp.zeros(shape, jnp.float32)), (steps, step_noises))
  return x0
