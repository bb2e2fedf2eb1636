"""Training: state, optimizer, mesh/sharding, steps, checkpoints, the loop.

  train_and_evaluate(config, workdir, overwrite=False)  the whole run (loop.py)

A trained run is loaded back with `unipi_jax.eval.load_trained(workdir)`.
"""
from unipi_jax.training.checkpoint import (config_differences, config_to_dict, make_manager,
                                           prepare_workdir, read_config)
from unipi_jax.training.loop import setup, train_and_evaluate
from unipi_jax.training.metrics import MetricBuffer, MetricWriter, NonFiniteError
from unipi_jax.training.optim import lr_schedule, make_optimizer
from unipi_jax.training.sharding import (batch_sharding, fsdp_spec, make_mesh,
                                         maybe_initialize_distributed, param_shardings,
                                         replicated, state_shardings)
from unipi_jax.training.state import TrainState, step_rng
from unipi_jax.training.steps import make_train_step, noise_schedule, video_cond

__all__ = [
    "MetricBuffer", "MetricWriter", "NonFiniteError", "TrainState",
    "batch_sharding", "config_differences", "config_to_dict", "fsdp_spec",
    "lr_schedule", "make_manager", "make_mesh", "make_optimizer",
    "make_train_step", "maybe_initialize_distributed", "noise_schedule", "param_shardings",
    "prepare_workdir", "read_config", "replicated", "setup", "state_shardings", "step_rng",
    "train_and_evaluate", "video_cond",
]
