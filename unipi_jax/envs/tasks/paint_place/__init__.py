"""The paint-and-place task (paper 4.1): env, success checks, instruction language, oracle.

  env.py      PaintPlaceConfig, PaintPlaceTask, PaintPlaceEnv (reset, painting, progress)
  success.py  the success checks (box, relations; pure functions of arrays)
  language.py the instruction grammar, goals and the seen/novel split
  oracle.py   the scripted waypoint oracle (`PaintPlaceEnv.oracle_action`)
"""
from unipi_jax.envs.tasks.paint_place.env import PaintPlaceConfig, PaintPlaceEnv, PaintPlaceTask

__all__ = ["PaintPlaceConfig", "PaintPlaceEnv", "PaintPlaceTask"]
