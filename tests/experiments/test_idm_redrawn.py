"""The `idm.py:redrawn` fine-tune: starts from the shipped IDM, with its geometry, on a
plan-stride dataset; and the denoise_demos / idm_readout commands refuse bad flags first."""
import json
import os

import pytest

from experiments import denoise_demos, idm_readout
from experiments.configs import idm
from unipi_jax.eval import pretrained


def test_redrawn_config_matches_the_shipped_idm():
  c = idm.get_config("redrawn")
  assert pretrained.is_exported(c.train.init_from)
  with open(os.path.join(c.train.init_from, "config.json")) as f:
    shipped = json.load(f)
  for key in ("frame_gap", "action_offset", "action_space"):
    assert c.idm[key] == shipped["idm"][key], key
  assert c.model.name == shipped["model"]["name"]
  assert c.model.overrides.head == shipped["model"]["overrides"]["head"]
  with open(os.path.join(c.train.init_from, "params.json")) as f:
    step = json.load(f)["step"]
  assert c.train.num_steps == step + 300              # num_steps counts from the shipped step
  assert c.train.checkpoint_every <= c.train.num_steps - step


def test_commands_name_bad_flags_before_loading(tmp_path):
  with pytest.raises(ValueError, match=r"t_starts=\['0.5', '1.5'\]"):
    denoise_demos.main(["--pretrained", "--data", str(tmp_path), "--out", str(tmp_path / "o"),
                        "--t_start", "0.5,1.5"])
  with pytest.raises(ValueError, match="not both"):
    denoise_demos.main(["--data", str(tmp_path), "--out", str(tmp_path / "o")])
  with pytest.raises(ValueError, match=r"--thresholds='0.5,1'"):
    idm_readout.main(["--idm", str(tmp_path), "--data", str(tmp_path), "--thresholds", "0.5,1"])


def test_readout_rows_keep_two_runs_of_the_same_folder_name_apart():
  names = idm_readout.short_names(["pretrained/paint_place/idm", "/tmp/mix/idm", "runs/b"])
  assert names == {"pretrained/paint_place/idm": "paint_place/idm", "/tmp/mix/idm": "mix/idm",
                   "runs/b": "runs/b"}
  assert idm_readout.short_names(["a/x", "b/y"]) == {"a/x": "x", "b/y": "y"}
