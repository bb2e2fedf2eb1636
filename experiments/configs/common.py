"""Config pieces shared by the planner, temporal super-resolution and IDM configs.

Every key a run reads exists here (so `--config.x.y=...` of an unknown key fails
before anything is compiled); the per-model files set the values.
"""
import ml_collections
from ml_collections import config_dict


def base_config(kind):
  """Defaults of a `kind` run ("planner", "tsr", "idm", or a baseline's "bc" / "diffuser"),
  paper values where A.1/A.2 give them."""
  c = ml_collections.ConfigDict()
  c.kind = kind
  c.seed = 0
  if kind == "bc":   # only in baseline runs (the other kinds' recorded configs stay as they were)
    c.bc = ml_collections.ConfigDict()
    c.bc.observation = "image"    # "image" (frames) or "state" (arm joint angles)
    c.bc.context = 4              # appendix B: 4 observations ...
    c.bc.context_stride = 4       # ... 4 control steps apart
    c.bc.horizon = 1              # actions predicted at once (BC 1, TT 8)
    c.bc.execute_every = 1        # evaluation: actions executed before predicting again

  c.data = ml_collections.ConfigDict()
  c.data.dir = ""                 # dataset written by experiments/generate_data.py
  c.data.verify = True            # check shard checksums when opening
  c.data.holdout = 8              # last episodes kept out of training (eval loss, samples)
  c.data.device_resident = True   # whole dataset on device, batches gathered inside the step

  c.video = ml_collections.ConfigDict()
  c.video.num_frames = 10         # frames after the first one
  c.video.stride = 8              # A.1: 10x48x64, skipping every 8 frames
  c.video.lowres_stride = 8       # tsr only: stride of the coarse clip it is conditioned on
  c.video.random_start = 0.0      # fraction of clips starting mid-episode (0: all at frame 0,
                                  # open-loop plans from x0; > 0 for closed-loop replanning)
  c.video.start_stride = 4        # random starts are multiples of this (the plan frame stride)

  c.idm = ml_collections.ConfigDict()
  c.idm.frame_gap = 1             # the pair (x_t, x_{t+gap})
  c.idm.action_offset = 0         # target action a_{t+offset}
  c.idm.num_episodes = 0          # 0: all training episodes; A.2 uses a subset
  c.idm.action_space = "joints_raw"  # unipi_jax.planning.actions.SPACES; "joints_raw" = A.2
  c.idm.suction_weight = 1.0      # weight of the suction cross-entropy ("joints" / "tip")
  c.idm.augment = ml_collections.ConfigDict()   # unipi_jax.training.augment (0 = off)
  c.idm.augment.shift = 0         # pixels, same shift for both frames of a pair
  c.idm.augment.brightness = 0.0  # frames in [-1, 1]
  c.idm.augment.contrast = 0.0
  c.idm.augment.noise = 0.0       # max std of Gaussian pixel noise
  c.idm.augment.generated_prob = 0.0  # per frame: blur + noise ("looks generated")
  c.idm.augment.blur_max = 0.0    # max blur std (pixels)
  c.idm.augment.generated_noise = 0.0  # max noise std of a "generated" frame

  c.text = ml_collections.ConfigDict()
  c.text.encoder = "learned"      # "learned" (trained jointly) or "t5" (frozen, cached)
  c.text.preset = "small"         # unipi_jax.text.encoder.CONFIGS
  c.text.dtype = "float32"
  c.text.vocab_size = 256
  c.text.model_type = "word"
  c.text.max_len = 16
  c.text.t5_dir = ""

  c.model = ml_collections.ConfigDict()
  c.model.name = "gpu"            # unipi_jax.models.configs.{UNET,IDM}_CONFIGS
  c.model.overrides = ml_collections.ConfigDict()

  c.diffusion = ml_collections.ConfigDict()
  c.diffusion.logsnr_min = -20.0  # A.1
  c.diffusion.logsnr_max = 20.0
  c.diffusion.shift = 1.0
  c.diffusion.prediction = "v"
  c.diffusion.weighting = "v"
  c.diffusion.cond_drop = 0.1     # classifier-free guidance dropout
  c.diffusion.change_weight = 0.0  # extra loss weight on pixels that differ from the first frame

  c.optim = ml_collections.ConfigDict()
  c.optim.lr = 1e-4               # A.1, A.2
  c.optim.warmup_steps = 10_000   # A.1, A.2
  c.optim.decay = "constant"
  c.optim.final_lr_fraction = 0.0
  c.optim.grad_clip = 1.0         # A.2: global norm clipped at 1
  c.optim.b1 = 0.9
  c.optim.b2 = 0.999
  c.optim.eps = 1e-8
  c.optim.weight_decay = 0.0
  c.optim.trainable = ""          # regex of parameter names to update ("": all; optim.make_optimizer)
  c.optim.ema_decay = 0.9999
  c.optim.ema_warmup = True       # decay min(ema_decay, (1+step)/(10+step)): see training.state

  c.train = ml_collections.ConfigDict()
  c.train.batch_size = 2048       # A.1
  c.train.num_steps = 2_000_000   # A.1, A.2
  c.train.log_every = 100
  c.train.checkpoint_every = 5_000
  c.train.max_to_keep = 3
  c.train.sample_every = 10_000
  c.train.async_checkpoint = True
  c.train.progress_bar = True
  c.train.tensorboard = True
  # a folder of exported parameters (experiments.export_pretrained, e.g.
  # pretrained/paint_place/planner): a run with no checkpoint starts from them
  # (params and EMA) at their step, with a fresh optimizer state
  c.train.init_from = ""

  c.mesh = ml_collections.ConfigDict()
  c.mesh.num_devices = -1         # -1: every device
  c.mesh.param_sharding = "replicated"   # or "fsdp"
  c.mesh.fsdp_min_size = 2 ** 14

  c.sample = ml_collections.ConfigDict()
  c.sample.num_videos = 4
  c.sample.num_steps = 64
  c.sample.sampler = "ddim"
  c.sample.guidance_weight = 1.0
  return c


def eval_config():
  """The evaluation section (main job and experiments/evaluate.py; read by
  `unipi_jax.eval.policies.options_from_config`)."""
  return ml_collections.ConfigDict(dict(
      episodes=8,                # scenes per split
      batch=8,                   # scenes per jitted batch
      seed=100,
      # guidance weight per stage (coarse planner, temporal SR); the null condition
      # drops the text only
      guidance_weight=1.0, tsr_guidance_weight=1.0,
      sampler="ddim", num_steps=8, tsr_num_steps=4,
      replan_every=0,            # > 0: closed loop, replan after this many plan actions
      # closed loop: < 1 warm-starts each replan from the previous plan's remainder, noised to
      # this level (planning.policy); 1 replans from pure noise
      replan_t_start=1.0,
      action_mode="interpolate",
      # the IDM's suction probability above which suction is on (planning.policy)
      suction_threshold=0.5,
      num_actions=0,             # plan actions per episode (0: cover the episode)
      use_tsr=True,              # plan with temporal super-resolution
      videos=3,                  # plan/rollout GIFs per split
      # with parallel_train: compile the evaluation in a fourth process while the models
      # train (from parameter shapes), so that the eval stage loads it from the cache
      precompile=True,
      # diagnostic ladder rungs run after the evaluation (comma-separated subset of
      # unipi_jax.eval.ladder.RUNGS, "" for none), on ladder_episodes scenes per split
      ladder="", ladder_episodes=256, ladder_batch=64, ladder_planner_episodes=64,
      # > 0: also evaluate closed-loop (replan every this many plan actions) on the same
      # scenes (the first closed_episodes of them when > 0), reported beside the
      # open-loop table (DIR/eval_unipi_closed)
      closed_replan_every=0, closed_episodes=0))


def _placeholders(**types):
  """A ConfigDict of placeholder keys (None until set) of the given types."""
  o = ml_collections.ConfigDict()
  for key, kind in types.items():
    o[key] = config_dict.placeholder(kind)
  return o


def unet_overrides():
  """UNetConfig fields exposed as config keys (None: keep the named config's value)."""
  return _placeholders(frame_condition=str, dtype=str, remat=bool, dropout=float,
                       attention_impl=str, base_channels=int, num_res_blocks=int)


def policy_overrides():
  """PolicyTransformerConfig fields exposed as config keys (None: keep the named config's value)."""
  return _placeholders(width=int, num_layers=int, num_heads=int, conv_features=int, dropout=float,
                       dtype=str)


def idm_overrides():
  """IDMConfig fields exposed as config keys (None: keep the named config's value; head:
  IDMConfig.head)."""
  return _placeholders(features=int, dtype=str, head=str, keypoints=int, downsample=int,
                       flatten_features=int)


def tiny(c, steps=4):
  """CPU variant: a few steps in seconds on the smallest models."""
  c.model.name = "tiny"
  c.text.preset = "tiny"
  c.data.holdout = 2
  c.data.verify = False
  c.train.batch_size = 8
  c.train.num_steps = steps
  c.train.log_every = 2
  c.train.checkpoint_every = 2
  c.train.sample_every = 0
  c.train.async_checkpoint = False
  c.train.progress_bar = False
  c.optim.warmup_steps = 2
  c.optim.lr = 1e-3
  c.optim.ema_decay = 0.9
  c.sample.num_videos = 2
  c.sample.num_steps = 2
  return c


def parse_variant(arg, variants):
  """Splits "tiny" / "gpu" / "" after validating it against `variants`."""
  arg = (arg or "").strip()
  if arg and arg not in variants:
    raise ValueError(f"config variant {arg!r}; expected one of {sorted(variants)} or none")
  return arg
