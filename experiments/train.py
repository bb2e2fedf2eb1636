"""Train the planner, the temporal super-resolution model or the inverse dynamics.

  python -m experiments.train --config experiments/configs/planner.py:tiny \
      --workdir /tmp/run --config.data.dir=DATA [--config.key=value ...] [--overwrite]

The config file's docstring gives its launch commands. A workdir that already
holds the same run is resumed; one holding a different run is refused unless
--overwrite (which replaces it once the new run's inputs loaded; a directory
that is not a run is never deleted). Errors are one line with exit status 2
(--debug: the traceback). On several hosts set JAX_COORDINATOR_ADDRESS,
JAX_NUM_PROCESSES and JAX_PROCESS_ID (or pass --distributed to auto-detect).
"""
import importlib.util
import sys

from absl import app, flags
from ml_collections import config_flags

_CONFIG = config_flags.DEFINE_config_file("config", None, "experiments/configs/<name>.py[:variant]",
                                          lock_config=True)
_WORKDIR = flags.DEFINE_string("workdir", None, "run directory (checkpoints, logs, samples)")
_OVERWRITE = flags.DEFINE_bool("overwrite", False, "delete a workdir holding a different run")
_DISTRIBUTED = flags.DEFINE_bool("distributed", False,
                                 "call jax.distributed.initialize() with cluster auto-detection")
flags.mark_flags_as_required(["config", "workdir"])


def load_config(spec):
  """The ConfigDict of "path/to/config.py[:variant]" (what --config loads)."""
  path, _, variant = spec.partition(":")
  module_spec = importlib.util.spec_from_file_location("_train_config", path)
  if module_spec is None:
    raise ValueError(f"--config={spec!r}: {path!r} is not a Python config file")
  module = importlib.util.module_from_spec(module_spec)
  module_spec.loader.exec_module(module)
  return module.get_config(variant or None)


def check_overrides(argv):
  """ValueError naming the first `--config.KEY=...` whose KEY the config does not have."""
  spec = next((a.split("=", 1)[1] for a in argv if a.startswith("--config=")), None)
  if spec is None and "--config" in argv[:-1]:
    spec = argv[argv.index("--config") + 1]
  if spec is None:
    return
  config = load_config(spec)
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


def main(argv):
  if len(argv) > 1:
    raise app.UsageError(f"unexpected arguments: {argv[1:]}")
  from unipi_jax.training import sharding
  sharding.maybe_initialize_distributed(force=_DISTRIBUTED.value)
  from unipi_jax.training.checkpoint import WorkdirMismatchError
  from unipi_jax.training.loop import train_and_evaluate
  try:
    train_and_evaluate(_CONFIG.value, _WORKDIR.value, overwrite=_OVERWRITE.value)
  except WorkdirMismatchError as e:
    if "different config" in str(e) and not _OVERWRITE.value:
      raise WorkdirMismatchError(f"{e} (or pass --overwrite to replace it once the new run's "
                                 "inputs load)") from e
    raise


def _cli():
  check_overrides(sys.argv[1:])
  app.run(main)


if __name__ == "__main__":
  from experiments.cli import run_main
  run_main(_cli, prog="experiments.train")
