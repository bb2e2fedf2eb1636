"""Exporting a trained UniPi workdir as shipped weights (the format of `eval.pretrained`).

  python -m experiments.export_pretrained --workdir runs/gpu --out pretrained/paint_place ...
"""
from __future__ import annotations

import os
import shutil
from typing import Optional

import numpy as np

from unipi_jax import atomic
from unipi_jax.data import store
from unipi_jax.eval import pretrained
from unipi_jax.eval.trained import load_trained
from unipi_jax.training import checkpoint, inputs as inputs_lib


def _copy(src, dst):
  os.makedirs(os.path.dirname(dst), exist_ok=True)
  shutil.copyfile(src, dst + ".tmp")
  os.replace(dst + ".tmp", dst)


def export_model(src: str, dst: str, *, dtype: str = "bfloat16", frame_shape=None,
                 max_file_bytes: int = pretrained.MAX_FILE_BYTES) -> dict:
  """Exports the EMA parameters of one training run `src` (e.g. an IDM fine-tune) to `dst`,
  in the layout of a shipped model folder (config, tokenizer, params); {"step", "params", "bytes"}."""
  model = load_trained(src, frame_shape=frame_shape)
  _copy(os.path.join(src, checkpoint.CONFIG_FILE), os.path.join(dst, checkpoint.CONFIG_FILE))
  if os.path.exists(os.path.join(src, inputs_lib.TOKENIZER_FILE)):
    _copy(os.path.join(src, inputs_lib.TOKENIZER_FILE), os.path.join(dst, inputs_lib.TOKENIZER_FILE))
  index = pretrained.write_params(dst, model.params, step=model.step, dtype=dtype,
                                  max_file_bytes=max_file_bytes)
  return {"step": model.step,
          "params": int(sum(np.prod(m["shape"]) for m in index["params"].values())),
          "bytes": sum(f["bytes"] for f in index["files"].values())}


def data_manifest(manifest: dict):
  """(what an exported folder keeps of a dataset's manifest, the frames' (H, W, 3)).

  A single-task dataset keeps its env and env config (`workdir.env_from_dataset`); a mixed
  one (`data.mixed`) each task's env config and the frames' spec, which `workdir.task_env`
  builds the evaluation's tasks from, the training tasks' own configs and any other task's
  defaults at the frames' resolution. Demos and shards stay behind."""
  keep = {"env": manifest["env"], "episodes": manifest.get("episodes"),
          "success_rate": manifest.get("success_rate")}
  if manifest.get("tasks"):
    frames = manifest["arrays"]["frames"]
    h, w = frames["shape"][1:3]
    keep.update(tasks={t: {"env_config": m["env_config"], "episodes": m.get("episodes"),
                           "success_rate": m.get("success_rate")}
                       for t, m in manifest["tasks"].items()},
                arrays={"frames": frames})
    return keep, (int(h), int(w), 3)
  env_cfg = manifest["config"]["env_config"]
  keep["config"] = {"env_config": env_cfg}
  return keep, (int(env_cfg["height"]), int(env_cfg["width"]), 3)


def export_workdir(workdir: str, out: str, *, provenance: dict, results_md: Optional[str] = None,
                   dtype: str = "bfloat16", frame_shape=None,
                   max_file_bytes: int = pretrained.MAX_FILE_BYTES,
                   dirs: Optional[dict] = None) -> dict:
  """Exports the EMA parameters of `workdir`/{planner,tsr,idm} (or the runs `dirs` names in
  their place, e.g. {"idm": the redraw stage's fine-tune}) and its data manifest to `out`.

  Returns {model: {"step", "params", "bytes"}} plus the total bytes written.
  """
  manifest = store.read_json(os.path.join(workdir, "data", store.MANIFEST))
  data, shape = data_manifest(manifest)
  if frame_shape is None:
    frame_shape = shape
  summary, total = {}, 0
  os.makedirs(out, exist_ok=True)
  atomic.write_json(os.path.join(out, "data", store.MANIFEST), data, sort_keys=True)
  for kind in pretrained.MODELS:
    src = (dirs or {}).get(kind) or os.path.join(workdir, kind)
    summary[kind] = export_model(src, os.path.join(out, kind),
                                 dtype=dtype, frame_shape=frame_shape,
                                 max_file_bytes=max_file_bytes)
    total += summary[kind]["bytes"]
  summary["total_bytes"] = total
  atomic.write_json(os.path.join(out, pretrained.PROVENANCE_FILE),
                    dict(provenance, models=summary), sort_keys=True)
  if results_md is not None:
    atomic.write_bytes(os.path.join(out, pretrained.RESULTS_FILE), results_md.encode())
  return summary
