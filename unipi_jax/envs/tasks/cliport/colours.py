"""CLIPort's colour table and its seen/unseen colour split (after Ravens' `utils.COLORS`).

Ravens draws its blocks, bowls and kits from eleven named colours (the Tableau
palette) and splits the goal colours of its "-seen-colors" / "-unseen-colors"
tasks into a train list and an eval list that share three colours (blue, red,
green). A "seen-colors" task uses the train list in every mode; an
"unseen-colors" task uses the train list in mode "train" and the eval list in
modes "val" and "test" (Ravens' `get_colors`). Distractors may take any of the
eleven colours that the instruction does not name.
"""
import numpy as np

# name -> RGB in [0, 1] (Ravens' Tableau palette, listed in its order)
COLOURS = {
  "blue": (78, 121, 167),
  "red": (255, 87, 89),
  "green": (89, 169, 79),
  "orange": (242, 142, 43),
  "yellow": (237, 201, 72),
  "purple": (176, 122, 161),
  "pink": (255, 157, 167),
  "cyan": (118, 183, 178),
  "brown": (156, 117, 95),
  "white": (255, 255, 255),
  "gray": (186, 176, 172),
}
NAMES = tuple(COLOURS)
RGB = np.asarray([COLOURS[n] for n in NAMES], np.float32) / 255.0  # [11, 3], rows in NAMES order
TRAIN = ("blue", "red", "green", "yellow", "brown", "gray", "cyan")
EVAL = ("blue", "red", "green", "orange", "purple", "pink", "white")
MODES = ("train", "val", "test")
COLOUR_SETS = ("seen", "unseen", "full")


def goal_colours(colour_set, mode):
  """Colour names an instruction may name: `colour_set` is the task name's "seen" / "unseen"
  (or "full": both lists), `mode` one of MODES."""
  if colour_set not in COLOUR_SETS:
    raise ValueError(f"colour_set={colour_set!r}: expected one of {COLOUR_SETS}")
  if mode not in MODES:
    raise ValueError(f"mode={mode!r}: expected one of {MODES}")
  if colour_set == "full":
    return tuple(n for n in NAMES if n in TRAIN or n in EVAL)
  if colour_set == "seen" or mode == "train":
    return TRAIN
  return EVAL


def index(names):
  """int32 indices into NAMES of colour names."""
  return np.asarray([NAMES.index(n) for n in names], np.int32)


def goal_indices(colour_set, split):
  """Sorted indices into NAMES of the colours instructions of `split` (a mode, or "all": the
  union over MODES) may name."""
  modes = MODES if split == "all" else (split,)
  names = {n for m in modes for n in goal_colours(colour_set, m)}
  return tuple(sorted(index(sorted(names)).tolist()))

