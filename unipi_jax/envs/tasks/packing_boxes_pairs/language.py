"""Instructions of packing-boxes-pairs: CLIPort's template and the goal table.

Goal int32[2] = [first colour, second colour], indices into `colours.NAMES`,
two different colours of the split's list, in the order the text names them:
"pack all the blue and red blocks into the brown box".
"""
import itertools

import numpy as np

from unipi_jax.envs.tasks.cliport import colours

TEMPLATE = "pack all the {colors} blocks into the brown box"
GOAL_SIZE = 2


def goal_table(colour_set, mode):
  """int32[K, 2]: every ordered pair of distinct colours of `colour_set` in `mode`."""
  names = colours.goal_colours(colour_set, mode)
  return np.asarray(sorted((colours.NAMES.index(a), colours.NAMES.index(b))
                           for a, b in itertools.permutations(names, 2)), np.int32)


def instruction(goal):
  """Text of a goal int[2]."""
  g = np.asarray(goal).reshape(-1)
  return TEMPLATE.format(colors=f"{colours.NAMES[int(g[0])]} and {colours.NAMES[int(g[1])]}")
