"""Orbax checkpoints of a training run, the workdir's config and `--overwrite`.

A workdir holds:

  config.json        the run's config (written atomically at start)
  checkpoints/N/     orbax step N: items "state" (step, params, ema_params,
                     opt_state, rng), "data" (data position, JSON) and
                     "config" (the config as JSON)
  tokenizer.model    the instruction tokenizer (planner / tsr)
  metrics.jsonl, tb/ and samples/   logs (see metrics.py)

Starting in a non-empty workdir resumes it when its config matches (keys in
`RESUMABLE_KEYS`, e.g. the step budget, may differ) and fails otherwise, naming
the keys that differ, unless `overwrite=True`: then the old run is replaced,
but only after the new run's inputs loaded (see loop.train_and_evaluate). A
directory holding anything a run does not write (`RUN_ENTRIES`) is never
deleted. A workdir whose start failed before its first checkpoint is replaced
by the next start. `.lock` (unipi_jax.locks) keeps a second writer out.
"""
import json
import os
import shutil
import sys
import time

import jax
import ml_collections
import orbax.checkpoint as ocp

from unipi_jax import atomic, locks

CONFIG_FILE = "config.json"
META_FILE = "meta.json"   # the shapes the network depends on (`write_meta`)
CHECKPOINT_DIR = "checkpoints"
# Keys that may change between a run and its resumption.
RESUMABLE_KEYS = ("train.num_steps", "train.log_every", "train.checkpoint_every",
                  "train.sample_every", "train.progress_bar", "train.async_checkpoint",
                  "train.tensorboard",
                  "sample.")


def config_to_dict(config):
  """A plain JSON-compatible dict of an ml_collections config."""
  return json.loads(config.to_json_best_effort(sort_keys=True))


def _flatten(d, prefix=""):
  out = {}
  for k, v in d.items():
    if isinstance(v, dict):
      out.update(_flatten(v, f"{prefix}{k}."))
    else:
      out[f"{prefix}{k}"] = v
  return out


def config_differences(old, new):
  """Flattened keys whose values differ between two config dicts (resumable keys skipped)."""
  a, b = _flatten(old), _flatten(new)
  keys = sorted(k for k in set(a) | set(b)
                if a.get(k, "<missing>") != b.get(k, "<missing>")
                and not any(k == r or (r.endswith(".") and k.startswith(r)) for r in RESUMABLE_KEYS))
  return [(k, a.get(k, "<missing>"), b.get(k, "<missing>")) for k in keys]


def write_meta(workdir, inputs):
  """Records the shapes a run's network depends on (frame shape, T, text table shapes)."""
  text = {k: list(v.shape[1:]) for k, v in inputs.train.items() if k.startswith("text")}
  meta = {"frame_shape": list(inputs.frame_shape), "episode_len": inputs.episode_len,
          "action_dim": int(inputs.train["actions"].shape[-1]), "text": text,
          "vocab_size": inputs.tokenizer.vocab_size if inputs.tokenizer is not None else 0}
  if jax.process_index() == 0:
    atomic.write_json(os.path.join(workdir, META_FILE), meta, sort_keys=True)
  return meta


class WorkdirMismatchError(ValueError):
  """The workdir holds a different run (or files that are not a run)."""


# What a training run writes into its workdir (anything else is the user's).
RUN_ENTRIES = (CONFIG_FILE, CHECKPOINT_DIR, "meta.json", "tokenizer.model", "metrics.jsonl",
               "tb", "samples", "damaged_checkpoints", locks.LOCK_FILE)


def _is_ours(name):
  # atomic writes' leftovers (<entry>.tmp-<pid>) and a failed start's .staging-<pid>
  return (name in RUN_ENTRIES or name.split(".tmp-")[0] in RUN_ENTRIES
          or name.startswith(".staging-"))


def has_checkpoint(workdir):
  """True when `workdir`/checkpoints holds at least one step directory."""
  d = os.path.join(workdir, CHECKPOINT_DIR)
  return os.path.isdir(d) and any(n.isdigit() for n in os.listdir(d))


def check_workdir(workdir, config, overwrite=False):
  """What starting `config` in `workdir` does; reads only, changes nothing.

  Returns "fresh" (missing or empty), "resume" (same run, resumable keys aside)
  or "replace" (the workdir's run is discarded once everything else checks:
  with `overwrite`, or when the earlier start failed before any checkpoint).
  Raises WorkdirMismatchError for a different run without `overwrite`, and for
  a non-empty directory holding entries a run does not write (whatever
  `overwrite`; nothing of a user's is deleted).
  """
  new = config_to_dict(config)
  if not os.path.isdir(workdir):
    if os.path.exists(workdir):
      raise WorkdirMismatchError(f"workdir {workdir} exists and is not a directory")
    return "fresh"
  entries = [n for n in os.listdir(workdir) if n != locks.LOCK_FILE]
  if not entries:
    return "fresh"
  foreign = sorted(n for n in entries if not _is_ours(n))
  if foreign:
    raise WorkdirMismatchError(
        f"workdir {workdir} is not empty and is not a training run: it holds {foreign[:5]}"
        f"{' ...' if len(foreign) > 5 else ''}, which a run does not write; pick an empty "
        "or new directory (nothing was deleted)")
  path = os.path.join(workdir, CONFIG_FILE)
  if not has_checkpoint(workdir):
    return "replace"            # a start that failed before its first checkpoint: nothing to keep
  if not os.path.exists(path):
    if overwrite:
      return "replace"
    raise WorkdirMismatchError(f"workdir {workdir} holds checkpoints but no {CONFIG_FILE}; "
                               "use another workdir, or remove this one to start again")
  with open(path) as f:
    diff = config_differences(json.load(f), new)
  if not diff:
    return "resume"
  if overwrite:
    return "replace"
  lines = "\n".join(f"  {k}: {a!r} (workdir) != {b!r} (now)" for k, a, b in diff)
  raise WorkdirMismatchError(f"workdir {workdir} holds a run with a different config:\n{lines}\n"
                             "use another workdir, or remove this one to start again")


def replace_workdir(workdir, staging=None):
  """Deletes the run in `workdir` (only entries a run writes) and moves `staging`'s entries in."""
  if jax.process_index() != 0:
    return
  os.makedirs(workdir, exist_ok=True)
  keep = (locks.LOCK_FILE, os.path.basename(os.path.normpath(staging or "")))
  for name in os.listdir(workdir):
    if name in keep:
      continue
    if not _is_ours(name):
      raise WorkdirMismatchError(f"workdir {workdir} holds {name!r}, which a run does not write")
    p = os.path.join(workdir, name)
    shutil.rmtree(p) if os.path.isdir(p) and not os.path.islink(p) else os.remove(p)
  if staging is not None:
    for name in os.listdir(staging):
      if name != locks.LOCK_FILE:
        os.replace(os.path.join(staging, name), os.path.join(workdir, name))
    shutil.rmtree(staging)


def write_config(workdir, config):
  """Writes `workdir`/config.json (process 0)."""
  if jax.process_index() == 0:
    os.makedirs(workdir, exist_ok=True)
    atomic.write_json(os.path.join(workdir, CONFIG_FILE), config_to_dict(config), sort_keys=True)


def prepare_workdir(workdir, config, overwrite=False):
  """`check_workdir`, then (unless resuming) replaces the old run and writes config.json.

  Returns "fresh" or "resume". (The training loop checks its inputs between
  the check and the replacement; this is the two steps back to back.)
  """
  mode = check_workdir(workdir, config, overwrite)
  if mode == "resume":
    return "resume"
  if mode == "replace":
    replace_workdir(workdir)
  write_config(workdir, config)
  return "fresh"


def make_manager(workdir, config):
  """The orbax CheckpointManager of `workdir`/checkpoints."""
  options = ocp.CheckpointManagerOptions(
      max_to_keep=config.train.max_to_keep, create=True,
      enable_async_checkpointing=config.train.async_checkpoint)
  return ocp.CheckpointManager(os.path.abspath(os.path.join(workdir, CHECKPOINT_DIR)),
                               options=options, item_names=("state", "data", "config"))


def save(manager, state, config, data_position):
  """Saves `state` (see TrainState.to_items), the data position and the config."""
  step = int(jax.device_get(state.step))
  manager.save(step, args=ocp.args.Composite(
      state=ocp.args.StandardSave(state.to_items()),
      data=ocp.args.JsonSave(data_position),
      config=ocp.args.JsonSave(config_to_dict(config))))
  return step


def _abstract(tree, shardings):
  return jax.tree.map(lambda x, s: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=s),
                      tree, shardings)


def restore(manager, abstract_state, shardings, step=None):
  """(state, data_position, config dict) of `step` (default: the latest finalized one)."""
  step = manager.latest_step() if step is None else step
  if step is None:
    raise FileNotFoundError(f"no finalized checkpoint in {manager.directory}")
  target = _abstract(abstract_state.to_items(), shardings.to_items())
  out = manager.restore(step, args=ocp.args.Composite(
      state=ocp.args.StandardRestore(target), data=ocp.args.JsonRestore(),
      config=ocp.args.JsonRestore()))
  return abstract_state.from_items(out["state"]), out["data"], out["config"]


def _one_line(e):
  text = " ".join(str(e).split())
  return f"{type(e).__name__}: {text[:300]}"


def restore_newest_good(manager, abstract_state, shardings):
  """Restores the newest checkpoint that restores; returns (state, position, config, step, skipped).

  `skipped` lists (step, reason) of the newer checkpoints that failed to
  restore (damaged files, missing items); each is reported on stderr. Raises
  ValueError naming every step and its reason when none restores, and
  FileNotFoundError when there is none.
  """
  steps = sorted(manager.all_steps(), reverse=True)
  if not steps:
    raise FileNotFoundError(f"no finalized checkpoint in {manager.directory}")
  skipped = []
  for step in steps:
    try:
      state, position, config = restore(manager, abstract_state, shardings, step)
    except (KeyboardInterrupt, SystemExit):
      raise
    except Exception as e:  # orbax / tensorstore errors of a damaged step have many types
      skipped.append((step, _one_line(e)))
      print(f"[checkpoint] step {step} in {manager.directory} does not restore, skipped: "
            f"{skipped[-1][1]}", file=sys.stderr, flush=True)
      continue
    if skipped:
      print(f"[checkpoint] resuming from step {step}, the newest checkpoint that restores",
            file=sys.stderr, flush=True)
    return state, position, config, step, skipped
  reasons = "; ".join(f"step {s}: {r}" for s, r in skipped)
  raise ValueError(f"no checkpoint in {manager.directory} restores ({reasons})")


def set_aside(workdir, step):
  """Moves the damaged `checkpoints/<step>` to `damaged_checkpoints/<step>-<time>` (kept, not deleted)."""
  src = os.path.join(workdir, CHECKPOINT_DIR, str(step))
  dst_dir = os.path.join(workdir, "damaged_checkpoints")
  dst = os.path.join(dst_dir, f"{step}-{time.strftime('%Y%m%dT%H%M%S')}")
  if jax.process_index() == 0 and os.path.exists(src):
    os.makedirs(dst_dir, exist_ok=True)
    os.replace(src, dst)
  return dst


def read_config(workdir):
  """The ConfigDict a workdir was trained with (from config.json)."""
  path = os.path.join(workdir, CONFIG_FILE)
  if not os.path.exists(path):
    raise FileNotFoundError(f"{path} not found; is {workdir} a training workdir?")
  with open(path) as f:
    return ml_collections.ConfigDict(json.load(f))
