"""unipi_jax.cpu_linalg: on the CPU, batched Cholesky factorisations and triangular solves that
jaxlib would split over its thread pool lower to XLA's own ops, smaller ones keep LAPACK, and
both agree with NumPy. (tests/conftest.py applies it for the whole suite, as the commands do.)"""
import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from unipi_jax import cpu_linalg
from unipi_jax.cpu_linalg import use_xla_linalg_on_cpu


def _spd(batch, n, seed=0):
  m = np.random.default_rng(seed).normal(size=(batch, n, n)).astype(np.float32)
  return m @ np.swapaxes(m, -1, -2) + n * np.eye(n, dtype=np.float32)


def test_the_threshold_is_half_of_jaxlibs_split():
  assert cpu_linalg.SPLIT_FLOP == 200_000 and cpu_linalg.MARGIN == 2
  assert cpu_linalg.lapack_is_inline(8, 9000)            # 8 x 30^3/3 = 72k: LAPACK, inline
  assert not cpu_linalg.lapack_is_inline(16, 9000)       # 144k, under jaxlib's 200k: XLA anyway
  assert not cpu_linalg.lapack_is_inline(100, 9000)      # the batch-100 deadlock's shape
  assert cpu_linalg.lapack_is_inline(111, 900) and not cpu_linalg.lapack_is_inline(112, 900)


def test_large_batches_lower_to_xla_ops_small_ones_keep_lapack_and_both_match_numpy():
  assert use_xla_linalg_on_cpu() and use_xla_linalg_on_cpu()   # idempotent
  chol = jax.jit(jnp.linalg.cholesky)
  big, small = _spd(100, 30), _spd(4, 30, seed=1)
  big_text, small_text = chol.lower(big).as_text(), chol.lower(small).as_text()
  assert "stablehlo.cholesky" in big_text and "potrf" not in big_text
  assert "potrf" in small_text and "stablehlo.cholesky" not in small_text
  for a in (big, small):
    np.testing.assert_allclose(np.asarray(chol(a)), np.linalg.cholesky(a), rtol=1e-4, atol=1e-4)

  def solve(a, b):
    return jax.scipy.linalg.cho_solve(jax.scipy.linalg.cho_factor(a), b)

  a, b = _spd(300, 30, seed=2), np.random.default_rng(3).normal(size=(300, 30, 1)).astype(np.float32)
  text = jax.jit(solve).lower(a, b).as_text()       # 300 x 30 x 1 x 30 = 270k FLOP a solve
  assert "stablehlo.triangular_solve" in text and "lapack" not in text
  np.testing.assert_allclose(np.asarray(jax.jit(solve)(a, b)), np.linalg.solve(a, b),
                             rtol=1e-3, atol=1e-5)
  # a failed factorisation has NaNs on its diagonal (jaxlib's kernel makes the whole matrix
  # NaN), so a solve with it is NaN either way; the other matrices of the batch are unharmed
  bad = np.array(big); bad[1] = -np.eye(30, dtype=np.float32)
  out = np.asarray(chol(bad))
  assert np.isfinite(out[0]).all() and np.isnan(np.diagonal(out[1])).all()


XML = """<mujoco><option solver="Newton"/><worldbody><geom type="plane" size="1 1 .1"/>
<body pos="0 0 .2"><freejoint/><geom type="box" size=".05 .05 .05"/></body>
<body pos=".3 0 .2"><freejoint/><geom type="sphere" size=".05"/></body></worldbody></mujoco>"""


def test_a_large_batched_mjx_newton_step_has_no_lapack_cholesky_on_the_cpu():
  use_xla_linalg_on_cpu()
  m = mjx.put_model(mujoco.MjModel.from_xml_string(XML))     # nv = 12: 576 FLOP a Cholesky
  step = jax.jit(jax.vmap(mjx.step, in_axes=(None, 0)))
  d = jax.vmap(lambda _: mjx.make_data(m))(jnp.arange(512))
  assert "potrf" not in step.lower(m, d).as_text()
  assert "potrf" in step.lower(m, jax.tree.map(lambda x: x[:8], d)).as_text()
  for _ in range(3):
    d = step(m, d)
  assert np.isfinite(np.asarray(d.qpos)).all()
