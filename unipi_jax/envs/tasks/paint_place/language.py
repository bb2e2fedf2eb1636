"""Instruction language of the paint-and-place task: grammar, splits, parser.

Two instruction kinds (paper Table 1):

  Place:     "put a <colour> block in the box"   ("an" before a vowel: "an orange block")
  Relation:  "put a <colour> block <relation> the <colour> block"

with <relation> one of "left of", "right of", "in front of", "behind" and the
two colours of a relation instruction distinct. Every instruction maps to a
goal, an int32[4] array ``[kind, colour, relation, reference colour]``; place
goals carry ``-1`` in the last two slots.

The instruction set is split by combination, 70% seen / 30% novel, stratified
by kind (so both kinds exist on both sides, as Table 1 needs), deterministic
in a seed. A split is accepted only if every colour occurs in the seen part as
a target colour and as a reference colour, and every relation occurs there:
then every single word of the language occurs in a seen instruction. A split
failing that check is re-drawn with the next derived seed.
"""
import dataclasses
import json
import re

import numpy as np

from unipi_jax import atomic

COLOURS = ("red", "green", "blue", "yellow", "cyan", "purple", "orange", "pink")
RELATIONS = ("left of", "right of", "in front of", "behind")
KINDS = ("place", "relation")
PLACE, RELATION = 0, 1
NONE = -1
GOAL_SIZE = 4
SEEN_FRACTION = 0.7
DEFAULT_SPLIT_SEED = 0
MAX_LEN = 64  # characters; instruction strings are stored as '<U64'

# RGBA colours of the bowls and of blocks painted by them.
COLOUR_RGBA = np.array([
    [0.85, 0.10, 0.10, 1.0],  # red
    [0.15, 0.70, 0.20, 1.0],  # green
    [0.15, 0.30, 0.90, 1.0],  # blue
    [0.92, 0.88, 0.05, 1.0],  # yellow
    [0.10, 0.85, 0.85, 1.0],  # cyan
    [0.45, 0.15, 0.75, 1.0],  # purple
    [0.98, 0.42, 0.05, 1.0],  # orange
    [0.98, 0.35, 0.70, 1.0],  # pink
], np.float32)
WHITE_RGBA = np.array([0.95, 0.95, 0.95, 1.0], np.float32)

_FILLER = ("put", "a", "an", "block", "in", "the", "box")
VOCABULARY = tuple(sorted(set(_FILLER) | set(COLOURS)
                          | {w for r in RELATIONS for w in r.split()}))
_PLACE_RE = re.compile(r"^put an? (\w+) block in the box$")
_RELATION_RE = re.compile(r"^put an? (\w+) block (left of|right of|in front of|behind) the (\w+) block$")


def _a(colour):
  """The indefinite article before ``colour`` ("an orange block", "a red block")."""
  return "an" if colour[0] in "aeiou" else "a"


def instruction_text(goal):
  """The sentence of a goal ``[kind, colour, relation, reference colour]``."""
  kind, colour, relation, ref = (int(g) for g in goal)
  if kind == PLACE:
    return f"put {_a(COLOURS[colour])} {COLOURS[colour]} block in the box"
  if kind == RELATION:
    return (f"put {_a(COLOURS[colour])} {COLOURS[colour]} block {RELATIONS[relation]} "
            f"the {COLOURS[ref]} block")
  raise ValueError(f"goal kind {kind} is not one of {list(range(len(KINDS)))} ({KINDS})")


def by_kind(goals):
  """(Place goals, Relation goals) of int[N, 4] goals, each in the given order."""
  goals = np.asarray(goals)
  return goals[goals[:, 0] == PLACE], goals[goals[:, 0] == RELATION]


def sample_demo_goals(goals, place_fraction, seed, indices):
  """Goals of demo episodes ``indices``: Place with prob ``place_fraction``, uniform within a kind.

  Deterministic per (seed, episode index), independent of batching
  (`PaintPlaceEnv.demo_goals`).
  """
  place, rel = by_kind(goals)
  out = np.empty((len(indices), GOAL_SIZE), np.int32)
  for j, i in enumerate(indices):
    rng = np.random.default_rng([seed, int(i), 1])
    pool = place if len(rel) == 0 or (len(place) and rng.random() < place_fraction) else rel
    out[j] = pool[rng.integers(len(pool))]
  return out


def all_goals():
  """All instruction goals, place first, as int32[N, 4] in a fixed order."""
  goals = [(PLACE, c, NONE, NONE) for c in range(len(COLOURS))]
  goals += [(RELATION, c, r, ref) for c in range(len(COLOURS)) for r in range(len(RELATIONS))
            for ref in range(len(COLOURS)) if ref != c]
  return np.array(goals, np.int32)


def parse(text):
  """Parses an instruction into its goal int32[4]; raises ValueError on bad text."""
  if not isinstance(text, str):
    raise ValueError(f"instruction must be a str, got {type(text).__name__}: {text!r}")
  words = text.strip().lower().rstrip(".").split()
  for w in words:
    if w not in VOCABULARY:
      raise ValueError(f"unknown word {w!r} in instruction {text!r}; vocabulary: {list(VOCABULARY)}")
  norm = " ".join(words)
  m = _PLACE_RE.match(norm)
  if m:
    return _goal(text, PLACE, m.group(1), None, None)
  m = _RELATION_RE.match(norm)
  if m:
    return _goal(text, RELATION, m.group(1), m.group(2), m.group(3))
  raise ValueError(f"instruction {text!r} fits neither 'put a <colour> block in the box' nor "
                   f"'put a <colour> block <relation> the <colour> block' with colours {list(COLOURS)} "
                   f"and relations {list(RELATIONS)}")


def _goal(text, kind, colour, relation, ref):
  for c in (colour, ref):
    if c is not None and c not in COLOURS:
      raise ValueError(f"{c!r} in instruction {text!r} is not a colour; colours: {list(COLOURS)}")
  if ref is not None and ref == colour:
    raise ValueError(f"instruction {text!r} relates a {colour} block to itself; "
                     "the two colours must differ")
  return np.array([kind, COLOURS.index(colour),
                   NONE if relation is None else RELATIONS.index(relation),
                   NONE if ref is None else COLOURS.index(ref)], np.int32)


def parse_many(texts):
  """Parses a list of instructions into int32[N, 4]."""
  return np.stack([parse(t) for t in texts]) if texts else np.zeros((0, GOAL_SIZE), np.int32)


@dataclasses.dataclass(frozen=True)
class Split:
  """A seen/novel partition of the instruction set.

  Attributes:
    seed: the seed the split was drawn with (before any re-draws).
    draw: how many re-draws were needed (the accepted draw's index).
    seen: goals of the seen instructions, int32[Ns, 4].
    novel: goals of the novel instructions, int32[Nn, 4].
  """
  seed: int
  draw: int
  seen: np.ndarray
  novel: np.ndarray

  def goals(self, name):
    """The goals of split ``name`` ("seen" or "novel")."""
    if name not in ("seen", "novel"):
      raise ValueError(f"split must be 'seen' or 'novel', got {name!r}")
    return self.seen if name == "seen" else self.novel

  def to_json(self):
    return {"seed": self.seed, "draw": self.draw, "seen_fraction": SEEN_FRACTION,
            "colours": list(COLOURS), "relations": list(RELATIONS),
            "seen": [instruction_text(g) for g in self.seen],
            "novel": [instruction_text(g) for g in self.novel]}


def covers_vocabulary(goals):
  """True when every colour is a target and a reference, and every relation occurs."""
  rel = goals[goals[:, 0] == RELATION]
  return (set(goals[:, 1].tolist()) >= set(range(len(COLOURS)))
          and set(rel[:, 3].tolist()) >= set(range(len(COLOURS)))
          and set(rel[:, 2].tolist()) >= set(range(len(RELATIONS))))


def make_split(seed=DEFAULT_SPLIT_SEED, max_draws=1000):
  """Draws the 70/30 split (stratified by kind) deterministically from ``seed``."""
  goals = all_goals()
  for draw in range(max_draws):
    rng = np.random.default_rng([seed, draw])
    seen_idx, novel_idx = [], []
    for kind in (PLACE, RELATION):
      idx = np.flatnonzero(goals[:, 0] == kind)
      perm = rng.permutation(idx)
      n_seen = int(round(SEEN_FRACTION * len(idx)))
      seen_idx += sorted(perm[:n_seen].tolist())
      novel_idx += sorted(perm[n_seen:].tolist())
    seen = goals[seen_idx]
    if covers_vocabulary(seen):
      return Split(seed=seed, draw=draw, seen=seen, novel=goals[novel_idx])
  raise ValueError(f"no split with full word coverage in {max_draws} draws from seed {seed}")


def save_split(split, path):
  """Writes ``split.json`` atomically."""
  atomic.write_json(path, split.to_json())


def load_split(path):
  """Reads a split written by ``save_split`` and checks it against this grammar."""
  with open(path) as f:
    raw = json.load(f)
  if raw.get("colours") != list(COLOURS) or raw.get("relations") != list(RELATIONS):
    raise ValueError(f"{path}: colours/relations {raw.get('colours')}/{raw.get('relations')} differ "
                     f"from this grammar's {list(COLOURS)}/{list(RELATIONS)}")
  return Split(seed=raw["seed"], draw=raw["draw"], seen=parse_many(raw["seen"]),
               novel=parse_many(raw["novel"]))
