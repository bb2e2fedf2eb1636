"""CLIPort's packing-{seen,unseen}-google-objects-{seq,group} with primitive-built objects.

  env.py       PackingObjectsConfig, PackingObjectsSeqEnv, PackingObjectsGroupEnv and the
               four registered variants
  language.py  the instruction templates and the goal table
"""
from unipi_jax.envs.tasks.packing_objects.env import (PackingObjectsConfig, PackingObjectsEnv,
                                                      PackingObjectsGroupEnv, PackingObjectsSeqEnv,
                                                      PackingSeenObjectsGroup, PackingSeenObjectsSeq,
                                                      PackingUnseenObjectsGroup, PackingUnseenObjectsSeq)

__all__ = ["PackingObjectsConfig", "PackingObjectsEnv", "PackingObjectsGroupEnv", "PackingObjectsSeqEnv",
           "PackingSeenObjectsGroup", "PackingSeenObjectsSeq", "PackingUnseenObjectsGroup",
           "PackingUnseenObjectsSeq"]
