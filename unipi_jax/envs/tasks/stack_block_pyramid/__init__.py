"""stack-block-pyramid-seq (CLIPort): env, instruction language.

  env.py      StackBlockPyramidConfig, PyramidTask, StackBlockPyramidEnv (reset, success, oracle)
  language.py CLIPort's per-step templates, goals, goal table, goal checks
"""
from unipi_jax.envs.tasks.stack_block_pyramid.env import (
    PyramidTask, StackBlockPyramidConfig, StackBlockPyramidEnv, StackBlockPyramidSeqSeenColors,
    StackBlockPyramidSeqUnseenColors)

__all__ = ["PyramidTask", "StackBlockPyramidConfig", "StackBlockPyramidEnv",
           "StackBlockPyramidSeqSeenColors", "StackBlockPyramidSeqUnseenColors"]
