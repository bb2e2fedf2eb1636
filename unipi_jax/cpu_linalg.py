"""MJX's Cholesky factorisations and triangular solves on the CPU, without a thread-pool deadlock.

MJX's Newton solver and its dense mass-matrix solve call `jax.scipy.linalg.cho_factor` and
`cho_solve`. On the CPU backend JAX lowers those to jaxlib's LAPACK kernels (potrf, trsm),
which split a large batch into chunks, schedule the chunks on XLA's intra-op thread pool and
block until they are done. When every thread of that pool is itself blocked in such a kernel
(two batched solves of one program running at once on a 2-core machine), the chunks never
run: the program waits forever with no CPU time used. A batch of 100 scenes of the harness's
gpu-size state_bc policy did this on the 2-core machine (BUILD.md section 5, "The CPU hang
at batch 100"); a batch of 4 stays under jaxlib's threshold for splitting and runs.

`use_xla_linalg_on_cpu()` lowers both primitives on the CPU platform to XLA's own Cholesky
and TriangularSolve ops instead (XLA expands them into ordinary loops of the program, which
never wait on the pool) wherever jaxlib would split the batch, with a margin: where the
batch's work is under half of jaxlib's threshold (`SPLIT_FLOP`, jaxlib's own cost estimate:
n^3 / 3 a Cholesky, m * k * m a solve, 3x for complex), its kernel runs inline on the calling
thread, cannot wait on the pool, and is kept (it is faster there, and compiles faster).
Other platforms keep their lowerings. The command-line entry points call it
(`experiments.cli.run_main`); code that steps the environments on a CPU by itself can call it
once before its first compile. It is idempotent.
"""
import math
import threading
import warnings

_LOCK = threading.Lock()
_APPLIED = False
# jaxlib's kMinWorkPerTask (jaxlib/cpu/lapack_kernels.cc, GetLapackBatchChunkSize): a batch
# whose estimated FLOPs reach it is split over the pool; LAPACK is kept below SPLIT_FLOP / MARGIN
SPLIT_FLOP = 200_000
MARGIN = 2


def lapack_is_inline(batch: int, cost_per_matrix: int) -> bool:
  """Whether jaxlib runs a batched LAPACK kernel of this work inline (with MARGIN to spare)."""
  return batch * cost_per_matrix * MARGIN < SPLIT_FLOP


def _batch(aval):
  return math.prod(aval.shape[:-2])


def _complex_factor(aval):
  import numpy as np
  return 3 if np.issubdtype(aval.dtype, np.complexfloating) else 1


def _cholesky_rule(linalg):
  def rule(ctx, x):
    aval, = ctx.avals_in
    n = aval.shape[-1]
    cost = (n * n * n // 3) * _complex_factor(aval)
    if lapack_is_inline(_batch(aval), cost):
      return linalg._cholesky_cpu_lowering(ctx, x)
    return linalg._cholesky_lowering(ctx, x)
  return rule


def _triangular_solve_rule(linalg):
  def rule(ctx, a, b, *, left_side, **kwargs):
    _, b_aval = ctx.avals_in
    rows, cols = b_aval.shape[-2:]
    cost = rows * cols * (rows if left_side else cols) * _complex_factor(b_aval)
    lower = (linalg._triangular_solve_cpu_lower if lapack_is_inline(_batch(b_aval), cost)
             else linalg._triangular_solve_lowering)
    return lower(ctx, a, b, left_side=left_side, **kwargs)
  return rule


def use_xla_linalg_on_cpu() -> bool:
  """Registers the CPU lowerings of cholesky and triangular_solve described above.

  Returns True when they are registered (now or before); False, with a warning, when this
  JAX does not have the lowerings under the names this module knows (the LAPACK kernels
  then stay, and with them the deadlock above on a machine with few cores). Programs
  compiled before the call keep the lowering they were compiled with."""
  global _APPLIED
  with _LOCK:
    if _APPLIED:
      return True
    try:
      from jax._src.interpreters import mlir
      from jax._src.lax import linalg
      for name in ("_cholesky_lowering", "_cholesky_cpu_lowering", "_triangular_solve_lowering",
                   "_triangular_solve_cpu_lower"):
        getattr(linalg, name)
      rules = ((linalg.cholesky_p, _cholesky_rule(linalg)),
               (linalg.triangular_solve_p, _triangular_solve_rule(linalg)))
    except (ImportError, AttributeError) as e:
      import jax
      warnings.warn(f"unipi_jax.cpu_linalg: JAX {jax.__version__} has no {e}; batched "
                    "Cholesky solves on the CPU keep jaxlib's LAPACK kernels, which can "
                    "deadlock at large batches on few cores", RuntimeWarning, stacklevel=2)
      return False
    for primitive, rule in rules:
      mlir.register_lowering(primitive, rule, platform="cpu")
    _APPLIED = True
    return True


def applied() -> bool:
  """Whether `use_xla_linalg_on_cpu` has registered its lowerings in this process (a process
  that compiles programs for this one must do the same to lower them alike)."""
  return _APPLIED
