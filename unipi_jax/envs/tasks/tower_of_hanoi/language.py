"""Instructions and goals of tower-of-hanoi-seq (CLIPort's per-step template).

Three disks of distinct colours start stacked on the stand's lighter-brown
side (largest at the bottom) and move to its darker-brown side in the seven
moves of the optimal solution (``MOVES``); CLIPort gives each move as

  "move the <c> ring to the <place>"

with <place> one of "lighter brown side", "middle of the stand", "darker brown
side". A goal is int32[2] ``[step, colour]``: the move (0..6) and the colour of
the disk it moves (an index into ``colours.NAMES``); the other two disks'
colours are drawn per episode. The goal table of a colour set holds every step
with every colour of that set.
"""
import numpy as np

from unipi_jax.envs.tasks.cliport import colours

NUM_DISKS = 3
GOAL_SIZE = 2
TEMPLATE = "move the {obj} ring to the {loc}"
ROD_NAMES = ("lighter brown side", "middle of the stand", "darker brown side")
GOAL_KINDS = ("small disk", "medium disk", "large disk")


def solve(n, src=0, dst=2, via=1):
  """The optimal moves of an n-disk tower from rod src to dst: tuple of (disk, from, to);
  disk 0 is the smallest."""
  if n == 0:
    return ()
  return solve(n - 1, src, via, dst) + ((n - 1, src, dst),) + solve(n - 1, via, dst, src)


MOVES = np.asarray(solve(NUM_DISKS), np.int32)   # [7, 3] (disk, from rod, to rod)
NUM_STEPS = len(MOVES)


def rods_before(step):
  """int32[NUM_DISKS] the rod of each disk before move ``step`` (host)."""
  rods = np.zeros(NUM_DISKS, np.int32)
  for disk, _, to in MOVES[:step]:
    rods[disk] = to
  return rods


# rod of every disk before each step: [NUM_STEPS, NUM_DISKS]
RODS_BEFORE = np.stack([rods_before(s) for s in range(NUM_STEPS)])


def goal_table(colour_set):
  """int32[K, 2] every goal over the colours ``colour_set``."""
  return np.asarray([(s, c) for s in range(NUM_STEPS) for c in colour_set], np.int32).reshape(-1, 2)


def goal_kinds(goals):
  """int32[B] index into GOAL_KINDS (the disk the move takes) of goals int32[B, 2]."""
  return MOVES[np.asarray(goals)[:, 0], 0].astype(np.int32)


def instruction_text(goal):
  """The instruction of one goal int[2]."""
  step, c = (int(v) for v in goal)
  return TEMPLATE.format(obj=colours.NAMES[c], loc=ROD_NAMES[MOVES[step, 2]])


def check_goals(goals, colour_set):
  """ValueError naming the first bad row of goals int[B, 2]."""
  goals = np.asarray(goals)
  if goals.ndim != 2 or goals.shape[1] != GOAL_SIZE or not np.issubdtype(goals.dtype, np.integer):
    raise ValueError(f"goals of shape {goals.shape} and dtype {goals.dtype}: expected int "
                     f"[B, {GOAL_SIZE}] [step, colour]")
  allowed = sorted(int(c) for c in colour_set)
  for i, (step, c) in enumerate(goals.tolist()):
    if not 0 <= step < NUM_STEPS:
      raise ValueError(f"goal row {i} {[step, c]}: step {step} outside 0..{NUM_STEPS - 1}")
    if c not in allowed:
      raise ValueError(f"goal row {i} {[step, c]}: colour {c} is not one of this task's colours "
                       f"{[colours.NAMES[k] for k in allowed]} ({allowed})")
