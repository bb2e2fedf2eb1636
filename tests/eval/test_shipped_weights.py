"""The shipped weights (pretrained/paint_place): they load, and the planner plans from them on a CPU."""
import json
import os
import shutil

import jax
import numpy as np
import pytest

from unipi_jax.eval import agent, load_trained, pretrained
from unipi_jax.eval import workdir as workdir_lib
from unipi_jax.planning import SampleConfig
from unipi_jax.training import batches

SHIPPED = os.path.join(os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))),
                       "pretrained", "paint_place")


def _provenance():
  with open(os.path.join(SHIPPED, pretrained.PROVENANCE_FILE)) as f:
    return json.load(f)


def test_shipped_folder_is_complete_and_small():
  prov = _provenance()
  for key in ("commit", "command", "card", "date", "table", "models"):
    assert prov[key], key
  assert len(prov["commit"]) == 40
  assert 0.0 < prov["eval"].get("suction_threshold", 0.5) < 1.0   # the executor's, as evaluated
  if "idm_fine_tune" in prov:     # an IDM trained after the run: its own provenance
    tune = prov["idm_fine_tune"]
    assert len(tune["commit"]) == 40 and tune["command"] and tune["card"] and tune["date"]
  total = 0
  for kind in pretrained.MODELS:
    folder = os.path.join(SHIPPED, kind)
    assert pretrained.is_exported(folder), folder
    for name in os.listdir(folder):
      size = os.path.getsize(os.path.join(folder, name))
      assert size <= 16 * 2 ** 20, name   # files of at most 16 MiB
      total += size
  assert total <= 48 * 10 ** 6
  assert os.path.exists(os.path.join(SHIPPED, pretrained.RESULTS_FILE))


@pytest.mark.slow
def test_shipped_planner_plans_a_scene_on_the_cpu():
  """The shipped planner keeps the scene: its plan's static pixels stay those of the observation
  (a network of random weights would paint noise), and the arm moves between plan frames."""
  env = workdir_lib.env_from_dataset(os.path.join(SHIPPED, "data"))
  frame_shape = (env.config.height, env.config.width, 3)
  prov = _provenance()
  # the frame shape comes from the shipped data manifest (the form BUILD.md shows)
  models = {k: load_trained(os.path.join(SHIPPED, k)) for k in pretrained.MODELS}
  for kind in pretrained.MODELS:
    assert models[kind].step == prov["models"][kind]["step"]
  goal = np.asarray(env.goal_table("seen")[0])
  state = jax.jit(env.reset)(jax.random.PRNGKey(3), goal)
  first = np.asarray(jax.jit(env.render)(state))
  ev = prov["eval"]   # the sampling the shipped table was measured with
  plan = agent.host_planner(models["planner"], models["tsr"],
                            SampleConfig(num_steps=ev["num_steps"], guidance_weight=ev["guidance_weight"]),
                            SampleConfig(num_steps=ev["tsr_num_steps"],
                                         guidance_weight=ev["tsr_guidance_weight"]),
                            frame_stride=models["idm"].config.idm.frame_gap)
  video = plan(first, env.instruction(goal), seed=0)
  assert video.shape == (models["tsr"].config.video.num_frames,) + frame_shape
  diff = np.abs(video.astype(np.int16) - first.astype(np.int16)).max(-1)   # [T, H, W]
  # measured: median 7/255 (the table and the far objects stay put; 16 with 4 + 2 sampling
  # steps, about 100 for random weights), 16% of one frame's pixels changed by > 60 (the arm)
  assert np.median(diff) <= 10, np.median(diff)
  assert (diff > 60).mean(axis=(1, 2)).max() > 0.01     # something (the arm) moves


def test_corrupt_shipped_file_is_named(tmp_path):
  folder = tmp_path / "idm"
  shutil.copytree(os.path.join(SHIPPED, "idm"), folder)
  name = sorted(f for f in os.listdir(folder) if f.endswith(".npz"))[0]
  data = bytearray((folder / name).read_bytes())
  data[len(data) // 3] ^= 0x55
  (folder / name).write_bytes(bytes(data))
  with pytest.raises(ValueError, match=f"{name} is corrupt"):
    load_trained(str(folder), frame_shape=(48, 64, 3))


def test_ladder_on_shipped_weights_checks_its_arguments(tmp_path):
  from experiments import ladder as ladder_cli
  with pytest.raises(ValueError, match="--workdir DIR .* or --pretrained"):
    ladder_cli.main(["--rungs", "replay"])
  with pytest.raises(ValueError, match="not both"):
    ladder_cli.main(["--workdir", str(tmp_path), "--pretrained", SHIPPED])
  with pytest.raises(FileNotFoundError, match="no planner/params.json"):
    ladder_cli.main(["--pretrained", str(tmp_path)])


def test_gpu_more_networks_take_the_shipped_weights(monkeypatch):
  """The `gpu_more` main job warm-starts each model from the shipped folder: its networks (built
  from the main job's config, not the shipped config.json) have the shipped parameters' shapes."""
  monkeypatch.chdir(os.path.dirname(os.path.dirname(SHIPPED)))   # its paths are the repo root's
  from experiments import reproduce
  from unipi_jax.eval import trained
  from unipi_jax.training import networks
  from unipi_jax.training.optim import make_optimizer
  c = reproduce.load_config("gpu_more")
  for kind in pretrained.MODELS:
    config = trained.portable(reproduce.training_config(c, kind, ""))
    folder = config.train.init_from
    assert os.path.abspath(folder) == os.path.join(SHIPPED, kind)
    tokenizer = trained._tokenizer(folder, config)
    model = networks.build_model(config, tokenizer.vocab_size if tokenizer is not None else 0)
    init = networks.make_init_fn(model, make_optimizer(config),
                                 networks.example_inputs(config, (48, 64, 3), None))
    shapes = jax.eval_shape(init, jax.random.PRNGKey(0))
    _, step = pretrained.read_params(folder, expected=shapes.params)   # raises on any mismatch
    assert step == _provenance()["models"][kind]["step"]
  # the continued planner sees half of its clips start mid-episode (closed loop), the TSR keeps
  # the shipped run's quarter
  assert batches.random_start_fraction(reproduce.training_config(c, "planner", "")) == 0.5
  assert batches.random_start_fraction(reproduce.training_config(c, "tsr", "")) == 0.25
