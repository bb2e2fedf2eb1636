"""Metrics: buffered on device, fetched every `log_every` steps, written as JSON lines + TensorBoard.

`MetricBuffer.add` keeps each step's metric dict (device scalars, no host sync);
`MetricBuffer.fetch` pulls the whole window in one `device_get`, checks it for
non-finite values (the NaN/Inf guard) and returns per-key means.
"""
import json
import os
import time

import jax
import numpy as np

from unipi_jax import atomic


class NonFiniteError(FloatingPointError):
  """The loss or gradient norm became NaN/Inf; `.step` is the update that produced it."""

  def __init__(self, step, key, last_checkpoint, workdir):
    self.step, self.key, self.last_checkpoint = step, key, last_checkpoint
    kept = (f"the last good checkpoint (step {last_checkpoint}) is kept in {workdir}"
            if last_checkpoint is not None else "no checkpoint had been written yet")
    super().__init__(f"non-finite {key} at step {step} (the update from step {step} to "
                     f"{step + 1}); training stopped, {kept}")


class MetricBuffer:
  """Per-step metric dicts of one logging window.

  Attributes:
    steps: the state step each buffered dict was computed at.
    values: the buffered dicts of device scalars.
  """

  def __init__(self):
    self.steps, self.values = [], []

  def add(self, step, metrics):
    self.steps.append(step)
    self.values.append(metrics)

  def fetch(self, guard_keys=("loss", "grad_norm")):
    """(first non-finite (step, key) or None, {key: window mean}); empties the buffer."""
    if not self.values:
      return None, {}
    host = jax.device_get(self.values)
    steps, self.steps, self.values = self.steps, [], []
    for step, m in zip(steps, host):
      for k in guard_keys:
        if k in m and not np.all(np.isfinite(m[k])):
          return (step, k), {}
    means = {k: float(np.mean([m[k] for m in host])) for k in host[0]}
    return None, means


def drop_rows_after(path, step):
  """Rewrites the JSON-lines file `path` (atomically) without rows whose "step" > `step`.

  A last line cut short by a kill is dropped too. Returns the number of rows dropped.
  """
  with open(path) as f:
    lines = f.read().splitlines()
  keep = []
  for line in lines:
    try:
      row = json.loads(line)
    except json.JSONDecodeError:
      continue
    if int(row.get("step", 0)) <= step:
      keep.append(line)
  if len(keep) != len(lines):
    atomic.write_bytes(path, "".join(k + "\n" for k in keep).encode())
  return len(lines) - len(keep)


class MetricWriter:
  """Writes scalars to `workdir`/metrics.jsonl and (optionally) TensorBoard (`workdir`/tb).

  Each JSON row also carries `wall_time` (seconds since the epoch), so that the
  stage processes of one main job can be put on one timeline.

  Only process 0 writes. With `resume_step`, the rows of steps after it (logged
  by a run that stopped before checkpointing them) are dropped first, so a
  resumed run does not log those steps twice.
  """

  def __init__(self, workdir, enabled=True, tensorboard=True, resume_step=None):
    self.enabled = enabled and jax.process_index() == 0
    self._file = self._tb = None
    if self.enabled:
      os.makedirs(workdir, exist_ok=True)
      path = os.path.join(workdir, "metrics.jsonl")
      if resume_step is not None and os.path.exists(path):
        drop_rows_after(path, resume_step)
      self._file = open(path, "a")
    if self.enabled and tensorboard:
      from tensorboardX import SummaryWriter
      self._tb = SummaryWriter(os.path.join(workdir, "tb"))

  def write(self, step, scalars):
    if not self.enabled:
      return
    row = {"step": int(step), **scalars, "wall_time": round(time.time(), 3)}
    self._file.write(json.dumps(row, sort_keys=True) + "\n")
    self._file.flush()
    if self._tb is not None:
      for k, v in scalars.items():
        self._tb.add_scalar(k, v, int(step))
      self._tb.flush()

  def close(self):
    if self._file is not None:
      self._file.close()
    if self._tb is not None:
      self._tb.close()
