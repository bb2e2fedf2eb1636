"""Named lists of task environments: the CLIPort-style multi-task suite (paper 4.2, Table 2).

  suites.lookup("cliport_train")      -> the 11 training tasks (registry names)
  suites.resolve("cliport_test")      -> the same, ValueError unless all are registered
  suites.resolve("paint_place,foo")   -> a comma-separated list of registered tasks

A suite names environments by their registry names; the tasks register
themselves (`registry.register`), and a suite whose tasks are not registered is
a ValueError naming the missing ones, raised before anything is built.
"""
from unipi_jax.envs import registry

CLIPORT_TRAIN = (
    "put-block-in-bowl-unseen-colors", "packing-unseen-google-objects-seq",
    "assembling-kits-seq-unseen-colors", "stack-block-pyramid-seq-seen-colors",
    "tower-of-hanoi-seq-seen-colors", "assembling-kits-seq-seen-colors",
    "tower-of-hanoi-seq-unseen-colors", "stack-block-pyramid-seq-unseen-colors",
    "packing-seen-google-objects-seq", "packing-boxes-pairs-seen-colors",
    "packing-seen-google-objects-group")
# The three held-out tasks, in the column order of paper Table 2.
CLIPORT_TEST = ("put-block-in-bowl-seen-colors", "packing-unseen-google-objects-group",
                "packing-boxes-pairs-unseen-colors")
# Table 2's column labels of the test tasks.
TASK_LABELS = {"put-block-in-bowl-seen-colors": "Place Bowl",
               "packing-unseen-google-objects-group": "Pack Object",
               "packing-boxes-pairs-unseen-colors": "Pack Pair"}

SUITES = {"cliport_train": CLIPORT_TRAIN, "cliport_test": CLIPORT_TEST}


def lookup(name):
  """The task names of suite `name` (ValueError naming the known suites)."""
  if name not in SUITES:
    raise ValueError(f"unknown suite {name!r}; expected one of {sorted(SUITES)}")
  return SUITES[name]


def check_registered(tasks, where="tasks"):
  """ValueError naming the tasks of `tasks` that are not registered environments."""
  missing = [t for t in tasks if t not in registry.names()]
  if missing:
    raise ValueError(f"{where}: {len(missing)} of {len(tasks)} task(s) are not registered "
                     f"environments: {missing}; registered: {registry.names()}")
  return tuple(tasks)


def resolve(spec):
  """Task names of `spec`: a suite name, or comma-separated task / suite names; every task
  registered and none repeated (ValueError naming the offending value otherwise)."""
  if isinstance(spec, (list, tuple)):
    parts = [str(p).strip() for p in spec]
  else:
    parts = [p.strip() for p in str(spec or "").split(",")]
  parts = [p for p in parts if p]
  if not parts:
    raise ValueError(f"task list {spec!r} is empty; expected task names or one of "
                     f"{sorted(SUITES)}")
  tasks = []
  for p in parts:
    tasks.extend(SUITES[p] if p in SUITES else (p,))
  repeated = sorted({t for t in tasks if tasks.count(t) > 1})
  if repeated:
    raise ValueError(f"task list {spec!r} names {repeated} more than once")
  return check_registered(tasks, where=f"task list {spec!r}")
