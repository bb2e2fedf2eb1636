"""assembling-kits-seq (CLIPort): env (on the CLIPort base) and the twenty kit shapes.

  env.py     AssemblingKitsConfig, AssemblingKitsEnv, kit slots and holes, the two registered variants
  shapes.py  CLIPort's kit shapes built from primitives, their symmetries and train/test sets
"""
from unipi_jax.envs.tasks.assembling_kits.env import (AssemblingKitsConfig, AssemblingKitsEnv,
                                                      AssemblingKitsSeqSeenColors,
                                                      AssemblingKitsSeqUnseenColors)

__all__ = ["AssemblingKitsConfig", "AssemblingKitsEnv", "AssemblingKitsSeqSeenColors",
           "AssemblingKitsSeqUnseenColors"]
