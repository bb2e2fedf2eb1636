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
import sys

from absl import app, flags
from ml_collections import config_flags

from experiments.cli import check_overrides, run_main
from unipi_jax.training import sharding
from unipi_jax.training.checkpoint import WorkdirMismatchError
from unipi_jax.training.loop import train_and_evaluate

_CONFIG = config_flags.DEFINE_config_file("config", None, "experiments/configs/<name>.py[:variant]",
                                          lock_config=True)
_WORKDIR = flags.DEFINE_string("workdir", None, "run directory (checkpoints, logs, samples)")
_OVERWRITE = flags.DEFINE_bool("overwrite", False, "delete a workdir holding a different run")
_DISTRIBUTED = flags.DEFINE_bool("distributed", False,
                                 "call jax.distributed.initialize() with cluster auto-detection")
flags.mark_flags_as_required(["config", "workdir"])


def main(argv):
  if len(argv) > 1:
    raise app.UsageError(f"unexpected arguments: {argv[1:]}")
  sharding.maybe_initialize_distributed(force=_DISTRIBUTED.value)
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
  run_main(_cli, prog="experiments.train")
