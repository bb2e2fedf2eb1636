"""Which IDM a main-job workdir is evaluated with: its redraw stage's record (stages/redraw.json)."""
import json
import os

from unipi_jax.eval import workdir as workdir_lib


def _record(wd, **fields):
  os.makedirs(os.path.join(wd, "stages"), exist_ok=True)
  record = dict(dict(dir="idm_redrawn", suction_threshold=0.98, from_step=100, steps=400), **fields)
  with open(workdir_lib.stage_record(wd, "redraw"), "w") as f:
    json.dump(record, f)


def test_no_redraw_stage_keeps_what_was_given(tmp_path):
  wd = str(tmp_path)
  assert workdir_lib.redrawn_idm(wd) is None
  assert workdir_lib.idm_for(wd) == (None, None, None)
  assert workdir_lib.idm_for(wd, "x", 0.7) == ("x", 0.7, None)


def test_a_trained_fine_tune_is_the_default_idm_and_threshold(tmp_path):
  wd = str(tmp_path)
  _record(wd)
  fine = os.path.join(wd, "idm_redrawn")                  # under the workdir, wherever it moved
  assert workdir_lib.redrawn_idm(wd)["dir"] == fine
  idm, threshold, note = workdir_lib.idm_for(wd)
  assert (idm, threshold) == (fine, 0.98) and "fine-tuned on redrawn demos" in note
  assert workdir_lib.idm_for(wd, suction_threshold=0.5)[:2] == (fine, 0.5)   # a flag given wins
  assert workdir_lib.idm_for(wd, "other")[:2] == ("other", None)             # another IDM named


def test_a_fine_tune_that_never_trained_is_not_used(tmp_path):
  wd = str(tmp_path)
  _record(wd, steps=0, complete=False)                    # the stage did not start (time budget)
  assert workdir_lib.redrawn_idm(wd) is None and workdir_lib.idm_for(wd) == (None, None, None)


def test_stage_records_live_under_stages():
  assert workdir_lib.stage_record("/w", "redraw") == os.path.join("/w", "stages", "redraw.json")
