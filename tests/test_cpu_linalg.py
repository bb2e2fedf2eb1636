"""unipi_jax.cpu_linalg: MJX's Cholesky solves lower to XLA's own ops on the CPU, and agree
with NumPy. (tests/conftest.py applies it for the whole suite, as the commands do.)"""
import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from unipi_jax.cpu_linalg import use_xla_linalg_on_cpu


def _spd(batch, n, seed=0):
  m = np.random.default_rng(seed).normal(size=(batch, n, n)).astype(np.float32)
  return m @ np.swapaxes(m, -1, -2) + n * np.eye(n, dtype=np.float32)


def test_cholesky_and_cho_solve_lower_to_xla_ops_and_match_numpy():
  assert use_xla_linalg_on_cpu() and use_xla_linalg_on_cpu()   # idempotent
  a = _spd(100, 30)                       # above jaxlib's threshold for splitting the batch
  b = np.random.default_rng(1).normal(size=(100, 30)).astype(np.float32)

  def solve(a, b):
    return jax.scipy.linalg.cho_solve(jax.scipy.linalg.cho_factor(a), b[..., None])[..., 0]

  text = jax.jit(solve).lower(a, b).as_text()
  assert "stablehlo.cholesky" in text and "stablehlo.triangular_solve" in text
  assert "lapack" not in text
  np.testing.assert_allclose(np.asarray(jax.jit(jnp.linalg.cholesky)(a)), np.linalg.cholesky(a),
                             rtol=1e-4, atol=1e-4)
  np.testing.assert_allclose(np.asarray(jax.jit(solve)(a, b)), np.linalg.solve(a, b[..., None])[..., 0],
                             rtol=1e-3, atol=1e-5)
  # a failed factorisation has NaNs on its diagonal (jaxlib's kernel makes the whole matrix
  # NaN), so a solve with it is NaN either way; the other matrices of the batch are unharmed
  bad = np.array(a[:2]); bad[1] = -np.eye(30, dtype=np.float32)
  out = np.asarray(jax.jit(jnp.linalg.cholesky)(bad))
  assert np.isfinite(out[0]).all() and np.isnan(np.diagonal(out[1])).all()
  assert np.isnan(np.asarray(jax.jit(solve)(bad, b[:2]))[1]).all()


XML = """<mujoco><option solver="Newton"/><worldbody><geom type="plane" size="1 1 .1"/>
<body pos="0 0 .2"><freejoint/><geom type="box" size=".05 .05 .05"/></body>
<body pos=".3 0 .2"><freejoint/><geom type="sphere" size=".05"/></body></worldbody></mujoco>"""


def test_a_batched_mjx_newton_step_has_no_lapack_call_on_the_cpu():
  use_xla_linalg_on_cpu()
  m = mjx.put_model(mujoco.MjModel.from_xml_string(XML))
  d = jax.vmap(lambda _: mjx.make_data(m))(jnp.arange(64))
  step = jax.jit(jax.vmap(mjx.step, in_axes=(None, 0)))
  assert "lapack" not in step.lower(m, d).as_text()
  for _ in range(20):
    d = step(m, d)
  assert np.isfinite(np.asarray(d.qpos)).all()
