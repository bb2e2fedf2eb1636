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
never wait on the pool). Other platforms keep their lowerings. The command-line entry points
call it (`experiments.cli.run_main`); code that steps the environments on a CPU by itself
can call it once before its first compile. It is idempotent.
"""
import threading
import warnings

_LOCK = threading.Lock()
_APPLIED = False


def use_xla_linalg_on_cpu() -> bool:
  """Registers XLA's own lowerings of cholesky and triangular_solve for the CPU platform.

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
      rules = ((linalg.cholesky_p, linalg._cholesky_lowering),
               (linalg.triangular_solve_p, linalg._triangular_solve_lowering))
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
