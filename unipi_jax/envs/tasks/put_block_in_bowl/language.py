"""Instructions of put-block-in-bowl: CLIPort's template and the goal table.

Goal int32[2] = [pick colour, place colour], indices into `colours.NAMES`; the
two colours differ (CLIPort samples them without replacement from the split's
list). "put the red blocks in a green bowl".
"""
import itertools

import numpy as np

from unipi_jax.envs.tasks.cliport import colours

TEMPLATE = "put the {pick} blocks in a {place} bowl"
GOAL_SIZE = 2


def goal_table(colour_set, mode):
  """int32[K, 2]: every ordered pair of distinct colours of `colour_set` in `mode`."""
  names = colours.goal_colours(colour_set, mode)
  pairs = [(colours.NAMES.index(a), colours.NAMES.index(b))
           for a, b in itertools.permutations(names, 2)]
  return np.asarray(sorted(pairs), np.int32)


def instruction(goal):
  """Text of a goal int[2]."""
  g = np.asarray(goal).reshape(-1)
  return TEMPLATE.format(pick=colours.NAMES[int(g[0])], place=colours.NAMES[int(g[1])])
