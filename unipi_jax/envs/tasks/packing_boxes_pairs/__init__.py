"""CLIPort's packing-boxes-pairs (seen / unseen colours): env, config, language.

  env.py       PackingBoxesPairsConfig, PackingBoxesPairsEnv (scene, oracle plan, success)
  language.py  the instruction template and the goal table
"""
from unipi_jax.envs.tasks.packing_boxes_pairs.env import (PackingBoxesPairsConfig, PackingBoxesPairsEnv,
                                                          PackingBoxesPairsSeenColours,
                                                          PackingBoxesPairsUnseenColours)

__all__ = ["PackingBoxesPairsConfig", "PackingBoxesPairsEnv", "PackingBoxesPairsSeenColours",
           "PackingBoxesPairsUnseenColours"]
