"""CLIPort multi-task suite (paper 4.2): colours, primitive objects and the shared task base."""
from unipi_jax.envs.tasks.cliport import colours, objects
from unipi_jax.envs.tasks.cliport.base import CliportConfig, CliportEnv, PickPlaceTask

__all__ = ["CliportConfig", "CliportEnv", "PickPlaceTask", "colours", "objects"]
