"""stack-block-pyramid-seq (CLIPort): env (on the CLIPort base) and instruction language.

  env.py      StackBlockPyramidConfig, StackBlockPyramidEnv and the two registered variants
  language.py CLIPort's per-step templates, goals, goal table, goal checks
"""
from unipi_jax.envs.tasks.stack_block_pyramid.env import (
    StackBlockPyramidConfig, StackBlockPyramidEnv, StackBlockPyramidSeqSeenColors,
    StackBlockPyramidSeqUnseenColors)

__all__ = ["StackBlockPyramidConfig", "StackBlockPyramidEnv", "StackBlockPyramidSeqSeenColors",
           "StackBlockPyramidSeqUnseenColors"]
