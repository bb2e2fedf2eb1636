"""Inverse dynamics: frame pair (x_t, x_{t+gap}) -> plan-level action a_{t+offset}.

A.2 regresses the raw 7-D action (6 joint targets + contact) with MSE from a
mean-pooled feature map (`idm.action_space="joints_raw"`, head "mean_pool": the
variant without a name). The "gpu" and "tiny" variants, and so the main job,
output the tool-tip target + a suction logit (`"tip"`, see
unipi_jax.planning.actions) from a "flatten" head (strided convolutions, then the
whole map into the MLP), on augmented frames.

Adam, lr 1e-4, global-norm clip 1, 10k warm-up steps; trained on a subset of
the episodes (A.2: 20k videos; `idm.num_episodes`).

  CPU smoke (seconds):
    python -m experiments.train --config experiments/configs/idm.py:tiny \
        --workdir /tmp/idm_tiny --config.data.dir=DATA
  one H100:
    python -m experiments.train --config experiments/configs/idm.py:gpu \
        --workdir runs/idm --config.data.dir=DATA
  fine-tuned on demos redrawn by the shipped planner (experiments.denoise_demos), from the
  shipped IDM at its step (pretrained/paint_place/idm/params.json) for 300 more updates:
    python -m experiments.train --config experiments/configs/idm.py:redrawn \
        --workdir runs/idm_redrawn --config.data.dir=REDRAWN
  paper schedule (A.2):
    python -m experiments.train --config experiments/configs/idm.py \
        --workdir runs/idm_paper --config.data.dir=DATA
"""
import json
import os

from experiments.configs import common

PRETRAINED_IDM = os.path.join(os.path.dirname(os.path.dirname(os.path.dirname(
    os.path.abspath(__file__)))), "pretrained", "paint_place", "idm")


def get_config(arg=None):
  variant = common.parse_variant(arg, ("tiny", "gpu", "redrawn"))
  c = common.base_config("idm")
  c.model.name = "paper"
  c.model.overrides = common.idm_overrides()
  c.idm.num_episodes = 20_000
  c.train.batch_size = 256
  c.sample.num_steps = 0
  if variant == "gpu":
    c.model.name = "gpu"
    c.train.batch_size = 256
    c.train.num_steps = 50_000
    c.train.checkpoint_every = 5_000
    c.train.sample_every = 5_000
    c.optim.warmup_steps = 1_000
    c.optim.ema_decay = 0.999
  elif variant == "tiny":
    common.tiny(c)
  elif variant == "redrawn":
    _redrawn(c)
  if variant:
    _tip_flatten(c)
  return c


def _tip_flatten(c):
  """The gpu / tiny (and so the main job's) IDM; the variant without a name keeps A.2.

  Chosen by measurement (BUILD.md, "inverse dynamics: action space and head"): the
  tool-tip target with an IK executor and the "flatten" head. Runs whose
  config.json predates these keys restore as "joints_raw" / "mean_pool".
  Frames are augmented like the planner's: photometric jitter, pixel noise, and
  half the frames blurred + noised ("looks generated"). No shifts: with a fixed
  camera the tip's pixel position is the label (1 px is 1-1.5 cm of table).
  """
  c.idm.action_space = "tip"
  c.model.overrides.head = "flatten"
  c.idm.augment.brightness = 0.1
  c.idm.augment.contrast = 0.1
  c.idm.augment.noise = 0.02
  c.idm.augment.generated_prob = 0.5
  c.idm.augment.blur_max = 1.0
  c.idm.augment.generated_noise = 0.08


def _shipped_step():
  """The shipped IDM's step (its params.json), from which the redrawn variant counts."""
  path = os.path.join(PRETRAINED_IDM, "params.json")
  if not os.path.exists(path):
    raise FileNotFoundError(f"idm.py:redrawn starts from the shipped IDM; {path} is missing")
  with open(path) as f:
    return int(json.load(f)["step"])


def _redrawn(c):
  """The shipped IDM fine-tuned on a `data.denoised` dataset (frames at the plan stride).

  Its geometry is the main job's (pairs 4 steps apart, the action 3 steps in); it starts
  from the shipped parameters at their step, so num_steps counts from there. Batch 16
  (a training step of this 128-channel, full-resolution network costs about 10 GFLOP an
  example, so a 2-core CPU runs 300 updates in minutes, not hours), lr 1e-4 after 50
  warm-up updates, an EMA short enough to follow 300 updates, and 32 redrawn demos held out.
  The gpu run's lr 3e-4 without warm-up (fresh Adam moments on a trained network) moved the
  tool tip further (2.6-2.8 cm against 2.1 on held-out demos) and solved fewer of the same
  stored plans (BUILD.md section 5, "A gentler IDM fine-tune").
  """
  c.model.name = "gpu"
  c.idm.frame_gap = 4
  c.idm.action_offset = 3
  c.train.init_from = PRETRAINED_IDM
  c.train.num_steps = _shipped_step() + 300
  c.train.batch_size = 16
  c.train.checkpoint_every = 100
  c.train.sample_every = 0
  c.train.log_every = 25
  c.optim.lr = 1e-4
  c.optim.warmup_steps = 50
  c.optim.ema_decay = 0.98
  c.data.holdout = 32
