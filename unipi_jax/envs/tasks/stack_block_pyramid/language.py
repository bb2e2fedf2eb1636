"""Instructions and goals of stack-block-pyramid-seq (CLIPort's per-step templates).

CLIPort builds a pyramid of six blocks on a three-shade stand in six language
steps, one block each:

  step 0..2 (bottom row): "put the <c> block on the lightest brown block"
                          ("... the middle brown block", "... the darkest brown block")
  step 3, 4 (middle row): "put the <c> block on the <a> and <b> blocks"
  step 5 (top):           "put the <c> block on the <a> and <b> blocks"

where <a>, <b> are the colours of the two blocks the new one rests on (steps
3, 4, 5 rest on blocks 0+1, 1+2 and 3+4). A goal is int32[4]
``[step, colour, colour a, colour b]``, colours as indices into
``cliport.colours.NAMES``; bottom-row goals carry -1 in the last two slots.
The goal table of a colour set holds every step with every combination of
distinct colours of that set.
"""
import itertools

import numpy as np

from unipi_jax.envs.tasks.cliport import colours

NUM_BLOCKS = 6
NUM_STEPS = 6
GOAL_SIZE = 4
NONE = -1
TEMPLATE = "put the {pick} block on {place}"
SHADE_NAMES = ("lightest", "middle", "darkest")
# the two blocks each upper block rests on (by step)
SUPPORTS = {3: (0, 1), 4: (1, 2), 5: (3, 4)}
GOAL_KINDS = ("bottom", "middle", "top")
_STEP_KIND = np.array([0, 0, 0, 1, 1, 2], np.int32)


def goal_table(colour_set):
  """int32[K, 4] every goal over the colours ``colour_set`` (indices into COLOUR_NAMES)."""
  rows = [(s, c, NONE, NONE) for s in range(3) for c in colour_set]
  for s in range(3, NUM_STEPS):
    rows += [(s, c, a, b) for c, a, b in itertools.permutations(colour_set, 3)]
  return np.asarray(rows, np.int32).reshape(-1, GOAL_SIZE)


def goal_kinds(goals):
  """int32[B] index into GOAL_KINDS (bottom, middle or top row) of goals int32[B, 4]."""
  return _STEP_KIND[np.asarray(goals)[:, 0]]


def instruction_text(goal):
  """The instruction of one goal int[4]."""
  step, c, a, b = (int(v) for v in goal)
  if step < 3:
    place = f"the {SHADE_NAMES[step]} brown block"
  else:
    place = f"the {colours.NAMES[a]} and {colours.NAMES[b]} blocks"
  return TEMPLATE.format(pick=colours.NAMES[c], place=place)


def check_goals(goals, colour_set):
  """ValueError naming the first bad row of goals int[B, 4] (shape, step, colours)."""
  goals = np.asarray(goals)
  if goals.ndim != 2 or goals.shape[1] != GOAL_SIZE or not np.issubdtype(goals.dtype, np.integer):
    raise ValueError(f"goals of shape {goals.shape} and dtype {goals.dtype}: expected int [B, {GOAL_SIZE}] "
                     "[step, colour, colour a, colour b]")
  allowed = set(int(c) for c in colour_set)
  names = [colours.NAMES[c] for c in sorted(allowed)]
  for i, g in enumerate(goals.tolist()):
    step, c, a, b = g
    if not 0 <= step < NUM_STEPS:
      raise ValueError(f"goal row {i} {g}: step {step} outside 0..{NUM_STEPS - 1}")
    want = [c] if step < 3 else [c, a, b]
    if any(v not in allowed for v in want) or len(set(want)) != len(want):
      raise ValueError(f"goal row {i} {g}: expected distinct colours of {names} "
                       f"({'colour' if step < 3 else 'colour, a, b'})")
    if step < 3 and (a, b) != (NONE, NONE):
      raise ValueError(f"goal row {i} {g}: a bottom-row step (0..2) has no supporting blocks; "
                       f"expected -1 in the last two slots")
