"""The Table 1 baselines (paper Appendix B), one config per baseline and variant.

  python -m experiments.train --config experiments/configs/baselines.py:image_bc,tiny \
      --workdir /tmp/image_bc --config.data.dir=DATA

`ARG` = BASELINE[,VARIANT]: BASELINE one of `BASELINES`, VARIANT "tiny" (CPU, a few
steps), "gpu" (one H100, about 10 minutes), or none (the appendix's settings).

  state_bc   arm joint states (4, 4 control steps apart) + text -> the next action
  image_bc   frames (4, 4 control steps apart) + text -> the next action
  image_tt   frames + text -> the next 8 actions (4 control steps apart)
  diffuser   first frame + text -> the next 20 actions, diffused by the planner's U-Net
             with every action replicated over the pixels of its "frame"

All of them use UniPi's demonstrations, text encoder ("small" learned encoder),
action space (tool-tip target + suction logit, `planning.actions`) and executor;
training follows the inverse dynamics' settings (A.2: Adam at 1e-4, global-norm
clip 1; batch 256), as the appendix says.
"""
from experiments.configs import common

BASELINES = ("state_bc", "image_bc", "image_tt", "diffuser")


def parse(arg):
  """"BASELINE[,VARIANT]" -> (baseline, variant), checked."""
  parts = [p.strip() for p in (arg or "").split(",")]
  name = parts[0]
  if name not in BASELINES:
    raise ValueError(f"baseline {name!r}; expected one of {BASELINES} (ARG = BASELINE[,VARIANT])")
  variant = common.parse_variant(parts[1] if len(parts) > 1 else "", ("tiny", "gpu"))
  return name, variant


def get_config(arg="image_bc"):
  name, variant = parse(arg)
  kind = "diffuser" if name == "diffuser" else "bc"
  c = common.base_config(kind)
  c.baseline = name
  c.idm.action_space = "tip"
  c.idm.suction_weight = 1.0
  c.text.preset = "small"
  c.train.batch_size = 256
  c.train.sample_every = 0
  c.optim.lr = 1e-4
  c.optim.warmup_steps = 10_000
  if kind == "bc":
    c.bc.observation = "state" if name == "state_bc" else "image"
    c.bc.horizon = 8 if name == "image_tt" else 1
    c.bc.execute_every = c.bc.horizon
    c.model.name = "paper"
    c.model.overrides = common.policy_overrides()
    c.diffusion.cond_drop = 0.0
  else:
    # the planner's first-frame-conditioned U-Net over the 20 plan-level actions
    c.video.num_frames = 20
    c.video.stride = 4
    c.model.name = "paper"
    c.model.overrides = common.unet_overrides()
    c.sample.num_steps = 16
  if variant == "gpu":
    c.model.name = "gpu" if kind == "bc" else "compact"
    c.train.num_steps = 4000 if kind == "bc" else 2500
    c.train.batch_size = 128 if kind == "bc" else 64
    c.train.checkpoint_every = 500
    c.train.progress_bar = False
    c.optim.lr = 3e-4 if kind == "bc" else 2e-4
    c.optim.warmup_steps = 200
    c.optim.ema_decay = 0.999
    c.video.random_start = 0.25 if kind == "diffuser" else 0.0
  elif variant == "tiny":
    common.tiny(c)
    c.train.sample_every = 0
  return c
