"""The layout of a UniPi workdir: data/ (the dataset), planner/, tsr/ and idm/ (training runs).

A folder of shipped weights (`eval.pretrained`) has the same layout, with
data/ holding only the manifest.
"""
from __future__ import annotations

import os
from typing import Optional

from unipi_jax.data import store
from unipi_jax.envs import registry
from unipi_jax.training import checkpoint

DATA, PLANNER, TSR, IDM = "data", "planner", "tsr", "idm"
POLICY = "policy"   # a baseline row's trained policy (experiments.tables)


def paths(workdir: str, dirs: Optional[dict] = None) -> dict:
  """{"data", "planner", "tsr", "idm", "policy": folder}: under `workdir`, unless `dirs`
  names one."""
  out = {k: os.path.join(workdir, k) for k in (DATA, PLANNER, TSR, IDM, POLICY)}
  out.update(dirs or {})
  return out


STAGES = "stages"   # the main job's stage records: DIR/stages/<stage>.json


def stage_record(workdir: str, stage: str) -> str:
  """The path of the main job's record of stage `stage` ("data", "planner", "redraw", ...)."""
  return os.path.join(workdir, STAGES, f"{stage}.json")


def redrawn_idm(workdir: str) -> Optional[dict]:
  """The IDM that the main job's redraw stage fine-tuned on redrawn demos, as its record
  (DIR/stages/redraw.json: "suction_threshold", "from_step", "steps", ..., and "dir", the
  run's folder under `workdir`), or None when `workdir` has none or it has not trained yet.
  The evaluation and the export of a workdir read it in place of DIR/idm."""
  path = stage_record(workdir, "redraw")
  if not os.path.exists(path):
    return None
  record = store.read_json(path)
  if record.get("steps", 0) <= record.get("from_step", 0):
    return None
  return dict(record, dir=os.path.join(workdir, record["dir"]))


def idm_for(workdir: str, idm_dir: Optional[str] = None,
            suction_threshold: Optional[float] = None) -> tuple:
  """(idm_dir, suction_threshold, note) to evaluate main-job workdir `workdir` with: the ones
  given; else, when its redraw stage fine-tuned an IDM (`redrawn_idm`), that IDM and (unless
  given) its threshold, with a line saying so as `note`; else the given values and note None."""
  redrawn = None if idm_dir is not None else redrawn_idm(workdir)
  if not redrawn:
    return idm_dir, suction_threshold, None
  if suction_threshold is None:
    suction_threshold = redrawn["suction_threshold"]
  note = (f"the IDM of {redrawn['dir']} (fine-tuned on redrawn demos; --idm_dir "
          f"{os.path.join(workdir, IDM)} for the other), suction threshold {suction_threshold}")
  return redrawn["dir"], suction_threshold, note


def _env_config(cfg):
  return {k: tuple(v) if isinstance(v, list) else v for k, v in cfg.items()}


def env_from_dataset(data_dir: str):
  """The environment a dataset was generated with (name and config from its manifest).

  A mixed dataset (`data.mixed`) has several: ValueError naming them (see `task_env`).
  """
  manifest = store.read_json(os.path.join(data_dir, store.MANIFEST))
  if manifest.get("tasks"):
    raise ValueError(f"{data_dir} is a mixed dataset of tasks {list(manifest['tasks'])}; "
                     "expected a single-task dataset here (evaluate a multi-task run with "
                     "--tasks / eval.tasks)")
  return registry.make(manifest["env"], **_env_config(manifest["config"]["env_config"]))


def task_env(data_dir: str, task: str):
  """Environment `task` for a run trained on the dataset `data_dir`: the config the dataset
  recorded for it when it holds the task, else the task's defaults at the dataset's
  resolution (frames' height and width); either way on the task's `EVAL_SPLIT` where it
  names one (CLIPort tasks: their "test" mode)."""
  manifest = store.read_json(os.path.join(data_dir, store.MANIFEST))
  tasks = manifest.get("tasks") or {manifest["env"]: {"env_config": manifest["config"]["env_config"]}}
  if task in tasks:
    fields = _env_config(tasks[task]["env_config"])
  else:
    h, w = manifest["arrays"]["frames"]["shape"][1:3]
    fields = {"height": h, "width": w}
  split = registry.env_class(task).EVAL_SPLIT
  return registry.make(task, **dict(fields, **({"split": split} if split else {})))


def manifest_text(data_dir: str) -> str:
  """The dataset manifest's text (a cache key for programs built from its environment)."""
  with open(os.path.join(data_dir, store.MANIFEST)) as f:
    return f.read()


def idm_config(idm_dir: str):
  """The IDM run's config, or None where the workdir has no IDM run yet."""
  if not os.path.exists(os.path.join(idm_dir, checkpoint.CONFIG_FILE)):
    return None
  return checkpoint.read_config(idm_dir)
