"""tower-of-hanoi-seq (CLIPort): env (on the CLIPort base) and instruction language.

  env.py      TowerOfHanoiConfig, TowerOfHanoiEnv, the disks and stand, the two registered variants
  language.py CLIPort's per-move template, the optimal moves, goals, goal table, goal checks
"""
from unipi_jax.envs.tasks.tower_of_hanoi.env import (TowerOfHanoiConfig, TowerOfHanoiEnv,
                                                     TowerOfHanoiSeqSeenColors, TowerOfHanoiSeqUnseenColors)

__all__ = ["TowerOfHanoiConfig", "TowerOfHanoiEnv", "TowerOfHanoiSeqSeenColors",
           "TowerOfHanoiSeqUnseenColors"]
