"""Environment registry: `make(name, **overrides)`, `register(name, cls)`, `names()`.

The built-in environments are an explicit table (`BUILTIN`), as in MuJoCo
Playground and Brax; `register` adds a user's own. Each class carries
`config_cls`, a frozen dataclass of defaults; `make` replaces the given fields
and rejects unknown ones before building anything.
"""
import dataclasses

from unipi_jax.envs import core
from unipi_jax.envs.tasks import assembling_kits, stack_block_pyramid, tower_of_hanoi
from unipi_jax.envs.tasks.paint_place import PaintPlaceEnv
from unipi_jax.envs.tasks.packing_boxes_pairs import (PackingBoxesPairsSeenColours,
                                                      PackingBoxesPairsUnseenColours)
from unipi_jax.envs.tasks.packing_objects import (PackingSeenObjectsGroup, PackingSeenObjectsSeq,
                                                  PackingUnseenObjectsGroup, PackingUnseenObjectsSeq)
from unipi_jax.envs.tasks.put_block_in_bowl import PutBlockInBowlSeenColours, PutBlockInBowlUnseenColours

BUILTIN = {
    "blocks": core.Env, "paint_place": PaintPlaceEnv,
    # the CLIPort suite (paper Table 2), under CLIPort's task names
    "put-block-in-bowl-seen-colors": PutBlockInBowlSeenColours,
    "put-block-in-bowl-unseen-colors": PutBlockInBowlUnseenColours,
    "packing-boxes-pairs-seen-colors": PackingBoxesPairsSeenColours,
    "packing-boxes-pairs-unseen-colors": PackingBoxesPairsUnseenColours,
    "packing-seen-google-objects-seq": PackingSeenObjectsSeq,
    "packing-unseen-google-objects-seq": PackingUnseenObjectsSeq,
    "packing-seen-google-objects-group": PackingSeenObjectsGroup,
    "packing-unseen-google-objects-group": PackingUnseenObjectsGroup,
    "stack-block-pyramid-seq-seen-colors": stack_block_pyramid.StackBlockPyramidSeqSeenColors,
    "stack-block-pyramid-seq-unseen-colors": stack_block_pyramid.StackBlockPyramidSeqUnseenColors,
    "towers-of-hanoi-seq-seen-colors": tower_of_hanoi.TowerOfHanoiSeqSeenColors,
    "towers-of-hanoi-seq-unseen-colors": tower_of_hanoi.TowerOfHanoiSeqUnseenColors,
    # the paper's spelling of the same two tasks (its appendix lists "tower-of-hanoi-seq-...")
    "tower-of-hanoi-seq-seen-colors": tower_of_hanoi.TowerOfHanoiSeqSeenColors,
    "tower-of-hanoi-seq-unseen-colors": tower_of_hanoi.TowerOfHanoiSeqUnseenColors,
    "assembling-kits-seq-seen-colors": assembling_kits.AssemblingKitsSeqSeenColors,
    "assembling-kits-seq-unseen-colors": assembling_kits.AssemblingKitsSeqUnseenColors,
}
_REGISTRY = dict(BUILTIN)


def register(name, cls):
  """Registers an Env subclass under name (re-registering the same class is a no-op)."""
  if name in _REGISTRY and _REGISTRY[name] is not cls:
    raise ValueError(f"environment {name!r} is already registered to {_REGISTRY[name].__name__}")
  _REGISTRY[name] = cls
  return cls


def names():
  """Sorted registered environment names."""
  return sorted(_REGISTRY)


def make_config(name, **overrides):
  """The config of environment `name` with overrides applied (validated)."""
  cls = _lookup(name)
  fields = {f.name for f in dataclasses.fields(cls.config_cls)}
  unknown = sorted(set(overrides) - fields)
  if unknown:
    raise ValueError(f"unknown config key(s) {unknown} for environment {name!r}; "
                     f"expected some of {sorted(fields)}")
  config = dataclasses.replace(cls.config_cls(), **overrides)
  config.validate()
  return config


def make(name, **overrides):
  """Builds environment `name` with config overrides, e.g. make("blocks", num_blocks=3)."""
  return _lookup(name)(make_config(name, **overrides))


def _lookup(name):
  if name not in _REGISTRY:
    raise ValueError(f"unknown environment {name!r}; expected one of {sorted(_REGISTRY)}")
  return _REGISTRY[name]


def env_class(name):
  """The Env subclass registered under `name` (ValueError naming the registered ones)."""
  return _lookup(name)
