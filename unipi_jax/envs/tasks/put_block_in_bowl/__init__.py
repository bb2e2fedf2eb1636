"""CLIPort's put-block-in-bowl (seen / unseen colours): env, config, language.

  env.py       PutBlockInBowlConfig, PutBlockInBowlEnv (scene, oracle plan, success)
  language.py  the instruction template and the goal table
"""
from unipi_jax.envs.tasks.put_block_in_bowl.env import (PutBlockInBowlConfig, PutBlockInBowlEnv,
                                                        PutBlockInBowlSeenColours,
                                                        PutBlockInBowlUnseenColours)

__all__ = ["PutBlockInBowlConfig", "PutBlockInBowlEnv", "PutBlockInBowlSeenColours",
           "PutBlockInBowlUnseenColours"]
