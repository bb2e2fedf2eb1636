"""`run_main(main)`: a command's errors as one line and exit status 2 (`--debug`: the traceback).

Bad input raises ValueError / FileNotFoundError (and a held lock LockHeldError)
naming the value; a user needs that sentence, not the stack. `--debug`
anywhere on the command line is removed before `main` parses its arguments and
lets the exception propagate. First, on the CPU backend, batched Cholesky solves large enough
for jaxlib to split them over its thread pool are lowered to XLA's own ops (`unipi_jax.cpu_linalg`:
jaxlib's LAPACK kernels can deadlock there on few cores).

The config helpers load ml_collections config files and their `--config.KEY=VALUE`
overrides, the one way every command reads a config (experiments/train.py and
experiments/reproduce.py).
"""
import importlib.util
import os
import sys

from absl import flags
from ml_collections import config_flags

from unipi_jax.locks import LockHeldError

USER_ERRORS = (ValueError, FileNotFoundError, NotADirectoryError, LockHeldError)


def run_main(main, prog=None):
  """Calls `main()`; a user error becomes `prog: error: <one line>` on stderr and exit 2."""
  from unipi_jax.cpu_linalg import use_xla_linalg_on_cpu
  use_xla_linalg_on_cpu()
  debug = "--debug" in sys.argv[1:]
  if debug:
    sys.argv = [a for a in sys.argv if a != "--debug"]
  try:
    return main()
  except USER_ERRORS as e:
    if debug:
      raise
    prog = prog or sys.argv[0]
    text = "; ".join(line.strip() for line in str(e).splitlines() if line.strip())
    print(f"{prog}: error: {text} (--debug: the traceback)", file=sys.stderr, flush=True)
    sys.exit(2)


# a workdir's own compilation cache (the main job's, a table's, an evaluation's of that workdir)
WORKDIR_CACHE = ".jax_cache"


def use_compile_cache(cache_dir, min_compile_s=2.0):
  """Keeps XLA's compilations in `cache_dir` (JAX's persistent compilation cache, programs
  that took at least `min_compile_s` to compile), unless one is configured already (e.g. by
  JAX_COMPILATION_CACHE_DIR); returns the cache folder. The stage processes a command starts
  inherit it, and a rerun or a resumed command loads its programs instead of compiling them."""
  import jax
  cache = jax.config.jax_compilation_cache_dir
  if not cache:
    cache = os.path.abspath(cache_dir)
    jax.config.update("jax_compilation_cache_dir", cache)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", min_compile_s)
  return cache


def user_cache_dir(*parts):
  """$XDG_CACHE_HOME/unipi_jax/PARTS (default ~/.cache/unipi_jax/PARTS)."""
  root = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
  return os.path.join(root, "unipi_jax", *parts)


# ---- ml_collections config files with `--config.KEY=VALUE` overrides -------------

def load_config_file(spec):
  """The ConfigDict of "path/to/config.py[:arg]" (`get_config(arg)` of that file), no overrides."""
  path, _, arg = spec.partition(":")
  module_spec = importlib.util.spec_from_file_location("_config_file", path)
  if module_spec is None:
    raise ValueError(f"--config={spec!r}: {path!r} is not a Python config file")
  module = importlib.util.module_from_spec(module_spec)
  module_spec.loader.exec_module(module)
  return module.get_config(arg or None)


def _config_spec(argv):
  spec = next((a.split("=", 1)[1] for a in argv if a.startswith("--config=")), None)
  if spec is None and "--config" in argv[:-1]:
    spec = argv[argv.index("--config") + 1]
  return spec


def check_overrides(argv):
  """ValueError naming the first `--config.KEY=...` whose KEY the config does not have."""
  spec = _config_spec(argv)
  if spec is None:
    return
  config = load_config_file(spec)
  for arg in argv:
    if not arg.startswith("--config.") or "=" not in arg:
      continue
    key = arg[len("--config."):].split("=", 1)[0]
    node = config
    for i, part in enumerate(key.split(".")):
      if not hasattr(node, "keys") or part not in node.keys():
        where = ".".join(key.split(".")[:i]) or "the top level"
        known = sorted(node.keys()) if hasattr(node, "keys") else []
        raise ValueError(f"unknown config key {key!r} in {arg!r}: {where} has no {part!r} "
                         f"(known: {known})")
      node = node[part]


def parse_config(argv):
  """The ConfigDict of `--config=path.py[:arg]` in `argv` with its `--config.KEY=VALUE`
  overrides applied, exactly as an absl `--config` flag (ml_collections) parses them;
  an unknown key is a ValueError naming it (`check_overrides`)."""
  argv = ["config", *argv]
  check_overrides(argv)
  values = flags.FlagValues()
  config_flags.DEFINE_config_file("config", None, "config file", flag_values=values,
                                  lock_config=True, sys_argv=argv)
  values(argv)
  return values.config
