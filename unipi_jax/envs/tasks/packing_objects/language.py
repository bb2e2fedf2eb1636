"""Instructions of the packing-objects tasks: CLIPort's templates and the goal table.

Goal int32[1] = [object], an index into `objects.NAMES`.
  seq:   "pack the white mug in the brown box"
  group: "pack all the white mug objects in the brown box"
"""
import numpy as np

from unipi_jax.envs.tasks.cliport import objects

TEMPLATES = {"seq": "pack the {obj} in the brown box", "group": "pack all the {obj} objects in the brown box"}
GOAL_SIZE = 1


def goal_table(object_set, mode):
  """int32[K, 1]: every object of `object_set` in `mode`."""
  return np.asarray([[objects.NAMES.index(n)] for n in objects.object_names(object_set, mode)], np.int32)


def instruction(kind, goal):
  """Text of a goal int[1] for task kind "seq" or "group"."""
  return TEMPLATES[kind].format(obj=objects.NAMES[int(np.asarray(goal).reshape(-1)[0])])
