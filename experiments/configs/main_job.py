"""The main job (experiments/reproduce.py): data, planner, TSR, IDM and evaluation in one config.

  python -m experiments.reproduce --workdir runs/quickstart                   # "quick", a CPU
  python -m experiments.reproduce --workdir runs/gpu --config gpu             # one GPU
  python -m experiments.reproduce --workdir DIR --config.planner.train.num_steps=500

`--config NAME` is short for `--config=experiments/configs/main_job.py:NAME`;
`--config.KEY=VALUE` overrides any key below (an unknown key is an error). The
planner, tsr and idm sections are whole training configs (those of
experiments/configs/{planner,tsr,idm}.py with the main job's values); the main job
sets their data.dir to DIR/data. `eval` is the section experiments/evaluate.py
fills from its flags (unipi_jax.eval.policies.options_from_config reads both).

Timing convention (paper A.1): plan frames are 4 control steps apart (the TSR
output, 20 frames); the coarse plan takes every 8th step (10 frames); the
inverse dynamics is trained on (x_t, x_{t+4}) -> a_{t+3}, the target the arm
reaches at x_{t+4} (idm.idm.frame_gap, idm.idm.action_offset), and its action
is executed over the 4 control steps (planning.policy).

"quick" is sized for a 2-core CPU (24x32 frames, tiny models, a few hundred
updates): it exercises every stage, its success rates are not meaningful.
"gpu" is the 10-minute run on one accelerator (48x64, "compact" U-Nets, the
three models trained at once in separate processes); "gpu_long" continues it in
the same workdir with more updates; "gpu_more" continues it on a fresh machine
from the shipped weights (pretrained/paint_place). BUILD.md section 5 has the measurements
behind these sizes.

"cliport_quick" (CPU) and "cliport_gpu" (one accelerator) are the multi-task
main jobs of paper Table 2: `env` names the cliport_train suite (one mixed-task
dataset, `unipi_jax.data.mixed`, episodes split evenly over its 11 tasks, every
task at its own defaults and `resolution`), and `eval.tasks` the cliport_test
suite (one harness cell per held-out task; their instructions join the
tokenizer's corpus). `--config.env=a,b --config.eval.tasks=c` runs the same on
other tasks.
"""
import dataclasses

import ml_collections

from experiments.configs import common, idm, planner, tsr
from unipi_jax.envs import registry

FRAME_STRIDE = 4   # control steps between plan frames (A.1)


def _env_config(name):
  """Every field of environment `name` but those the main job sets (split, resolution)."""
  fields = dataclasses.asdict(registry.make_config(name))
  return ml_collections.ConfigDict(
      {k: v for k, v in fields.items() if k not in ("split", "height", "width")})


def _common(variant):
  c = ml_collections.ConfigDict()
  c.env = "paint_place"
  c.env_config = _env_config(c.env)
  c.resolution = "48x64"
  c.data = ml_collections.ConfigDict(dict(episodes=64, batch=64, seed=0, split="seen",
                                          compress=True, xla_flags=""))
  # train planner, TSR and IDM in three processes at once (they share one accelerator:
  # one compiles while another trains; the data stage also runs in a child process);
  # off, every stage runs one after another in this process
  c.parallel_train = False
  # with parallel_train: from the data stage on, one process compiles the models' training
  # programs (the planner's first; on the demos' predicted shapes and instructions), then the
  # evaluation's, into the persistent cache; each training process waits for its own
  c.train_precompile = True
  # with a time budget: seconds kept for the evaluation and report after training stops
  c.eval_reserve_s = 120.0
  # the command's time budget in seconds when --time_budget is not given (0: none), and
  # whether it then evaluates the models where the budget stopped them (--evaluate_paused)
  c.time_budget_s = 0.0
  c.evaluate_paused = False
  c.planner = planner.get_config(variant)
  c.tsr = tsr.get_config(variant)
  c.idm = idm.get_config(variant)
  c.idm.idm.frame_gap = FRAME_STRIDE
  c.idm.idm.action_offset = FRAME_STRIDE - 1
  c.eval = common.eval_config()
  c.redraw = redraw_config()
  return c


def redraw_config():
  """The redraw stage (off while `episodes` is 0): after training, `episodes` fresh demos
  (seed `seed`, which must differ from data.seed: the planner has not seen these scenes) are
  redrawn by the trained planner from the noise levels `t_start` (0 keeps a demo as rendered),
  with the evaluation's sampling, and the trained IDM is fine-tuned on them for `steps`
  updates of batch `batch_size` (lr `lr` after `warmup_steps` warm-up updates, EMA
  `ema_decay`, the last `holdout` demos held out) into DIR/idm_redrawn, which the evaluation
  then uses. The IDM trained on rendered frames misreads the planner's blurred release
  (BUILD.md section 5, "The IDM on the planner's frames"). With --time_budget and
  --evaluate_paused, training stops `reserve_s` seconds earlier to leave this stage its time
  (without --evaluate_paused the stage gets what training leaves, and a later command
  continues it)."""
  return ml_collections.ConfigDict(dict(
      episodes=0, seed=11, t_start="0,0.3,0.5,0.7", batch=16, episodes_per_shard=1024,
      steps=300, batch_size=16, lr=1e-4, warmup_steps=50, ema_decay=0.98, holdout=0,
      reserve_s=0.0))


def _redraw_gpu(c):
  """The redraw stage at the GPU's sizes (gpu_long, gpu_more): 4096 demos, 2000 updates of
  batch 256, suction read at 0.98 (the shipped IDM's threshold)."""
  c.redraw.update(episodes=4096, batch=256, steps=2000, batch_size=256, ema_decay=0.995,
                  holdout=256, reserve_s=240.0)
  c.eval.suction_threshold = 0.98
  return c


def quick_config():
  """2-core CPU: every stage in about 5 minutes once installed."""
  c = _common("tiny")
  c.resolution = "24x32"
  c.data.episodes, c.data.batch = 16, 16
  for kind in ("planner", "tsr"):
    c[kind].train.num_steps, c[kind].train.batch_size = 20, 8
  c.idm.train.num_steps, c.idm.train.batch_size = 100, 32
  c.eval.episodes, c.eval.batch = 4, 4
  return c


def gpu_config():
  """One H100: the 10-minute run (48x64, "compact" planner and temporal SR).

  `python -m experiments.reproduce --workdir DIR --config gpu` stops training
  `eval_reserve_s` before its 560-second budget (`time_budget_s`) and evaluates
  what the models reached. The planner and TSR see a quarter of their clips
  start mid-episode (so replanning is in distribution) and weight the pixels
  that change 5x (the arm and the moved block are a few percent of a frame).
  The TSR (600 updates) and the IDM (4000, its convolutions in bfloat16) stop
  early; the planner, the weakest link, trains at learning rate 4e-4 until the
  budget stops it (5157 updates and 52.5 / 41.0 / 41.0 / 40.0 on an H100, BUILD.md
  section 5, "The 10-minute run reaches its goal").
  Sampling: 8 DDIM steps with guidance 1 (coarse), 4 without guidance
  (temporal SR, conditioned on the coarse plan), 200 fresh scenes per cell,
  open loop.
  """
  c = _common("gpu")
  c.resolution = "48x64"
  c.parallel_train = True
  c.data.episodes, c.data.batch, c.data.compress = 4096, 4096, False
  # the data stage's programs (physics, IK, rendering) have no convolutions or large
  # matmuls worth autotuning; its process compiles with autotuning off
  c.data.xla_flags = "--xla_gpu_autotune_level=0"
  for kind in ("planner", "tsr", "idm"):
    t = c[kind].train
    t.log_every, t.checkpoint_every, t.sample_every, t.progress_bar = 100, 500, 0, False
  # the TSR only interpolates between given frames; it stops early so that the planner
  # (the weakest link, BUILD.md run 4) has the GPU to itself for the rest of the run
  # the planner's budget is more than 10 minutes allow: the time budget stops it
  for kind, steps, batch in (("planner", 8000, 64), ("tsr", 600, 32)):
    k = c[kind]
    k.train.num_steps, k.train.batch_size = steps, batch
    k.model.name = "compact"
    k.optim.warmup_steps = 100
    k.video.random_start, k.video.start_stride = 0.25, 4
    k.diffusion.change_weight = 4.0
  # twice the learning rate of run 5 and of the shipped run: in ten minutes the planner
  # trains about 5000 updates, where success still climbs steeply with updates
  c.planner.optim.lr = 4e-4
  # 4000 updates: the IDM shares the card with the planner while it trains (about 58 updates/s
  # beside it; its training-batch tip error is 1.6-2.0 cm from update 3600 on at 6000 too)
  c.idm.train.num_steps, c.idm.train.checkpoint_every = 4000, 2000
  c.idm.idm.num_episodes = 0
  c.idm.optim.warmup_steps, c.idm.optim.lr = 200, 3e-4
  # the IDM's full-resolution 128-channel convolutions are the run's largest model FLOPs
  # (6000 x 2.56 TFLOP against the planner's 2500 x 5.08 of run 5, BUILD.md section 5):
  # computed in bfloat16 (params, norms and MLP stay float32); float32 off a GPU
  c.idm.model.overrides.dtype = "bfloat16"
  # the evaluation (400 scenes per split at 8 + 4 sampling steps, its programs compiled ahead)
  # took 56 s of its 80-second reserve on an H100
  c.time_budget_s, c.evaluate_paused, c.eval_reserve_s = 560.0, True, 80.0
  # 8 coarse and 4 TSR sampling steps: on the shipped planner they beat 16 and 8 (400 H100
  # scenes per split, sign test p = 0.009; BUILD.md section 5, "The shipped agent at 400
  # scenes per split"), so every gpu main job and table row samples so
  c.eval.episodes, c.eval.batch, c.eval.num_steps, c.eval.tsr_num_steps = 400, 100, 8, 4
  c.eval.tsr_guidance_weight, c.eval.videos = 0.0, 4
  return c


def gpu_long_config():
  """The gpu run continued: same workdir, models and data, more updates.

  In one more command of 10 minutes, `--time_budget 540 --evaluate_paused`
  stops training in time to redraw demos and fine-tune the IDM on them (the
  redraw stage), then to evaluate open and closed loop and to run the
  diagnostic ladder (the report gives the updates each model reached). Without
  --evaluate_paused, commands resume until the budgets below are reached.
  """
  c = gpu_config()
  c.evaluate_paused = False   # commands of time_budget_s resume until the budgets below
  c.planner.train.num_steps = 10000
  c.tsr.train.num_steps = 3000
  c.idm.train.num_steps = 20000
  c.eval_reserve_s = 230.0
  c.eval.closed_replan_every = 5
  c.eval.closed_episodes = 200
  # each replan denoises the previous plan's remainder from noise level 0.5 (BUILD.md,
  # "Warm-started replanning": fresh replans halve success, warm ones match the open loop)
  c.eval.replan_t_start = 0.5
  c.eval.ladder = "replay,idm"
  return _redraw_gpu(c)


def _cliport(c):
  """A main job made multi-task: trains on the cliport_train suite, evaluates on cliport_test."""
  c.env = "cliport_train"
  c.env_config = ml_collections.ConfigDict()
  c.data.split = ""               # each task's own split
  c.eval.tasks = "cliport_test"
  # the data stage compiles the tasks' demo programs in this many processes of their own
  # (0: threads of one process; only the cliport configs carry the key)
  c.data.compile_processes = 0
  # with parallel_train (cliport_gpu), the training programs compile beside the data stage on
  # the mixed dataset as predicted, then the evaluation's, one program per test task
  for kind in ("planner", "tsr"):
    c[kind].text.max_len, c[kind].text.vocab_size = 32, 1024   # object names are long
  return c


def cliport_quick_config():
  """2-core CPU: the quick sizes over the 11 training tasks (2 demos each), 4 scenes per test
  task; compiles one demo and one evaluation program per task."""
  c = _cliport(quick_config())
  c.data.episodes, c.data.batch = 22, 2
  return c


def cliport_gpu_config():
  """One H100: the gpu sizes, 512 demos per training task (5632 at 48x64, every frame), 200
  fresh scenes per test task. The 200k-video dataset of the suite is
  `experiments.generate_data --suite cliport_train` (BUILD.md)."""
  c = _cliport(gpu_config())
  c.evaluate_paused = False          # commands of time_budget_s resume until the budgets
  # 2500 updates (101 s at 25 updates/s on an H200) gave noisy plans whose objects change
  # colour or double mid-video and 11.5 / 5.5 / 2.5% on the test tasks; 6574 gave 25.5 / 14.0 /
  # 8.5 and 7588 24.5 / 14.0 / 8.0 (BUILD.md section 5, "Table 2's UniPi row at 7588 planner
  # updates": three commands on an H200, the first training on past its deadline as it cannot
  # evaluate; `reproduce.run`). 8000 is the gpu run's count
  c.planner.train.num_steps = 8000
  c.data.episodes, c.data.batch = 11 * 512, 512
  # in threads of one process none of the 11 tasks' programs had compiled after 9 minutes on an
  # H200, in 11 processes ten had after 7.5 (both with the renderer unrolled over the packing
  # scenes' geoms, since fixed; BUILD.md section 5)
  c.data.compile_processes = 11
  c.eval.episodes = 200
  # three test tasks of 200 scenes each: 217 s on an H200, their programs loaded from the cache
  c.eval_reserve_s = 240.0
  return c


PRETRAINED = "pretrained/paint_place"


def gpu_more_config():
  """The gpu run continued on a fresh machine from the shipped weights (PRETRAINED).

  A machine's workdir does not outlive it; the exported EMA parameters do. Each
  model starts from its shipped parameters at their step (`train.init_from`,
  fresh optimizer moments) and trains to the budgets below on freshly generated
  demos of the same seed; `--time_budget` stops it in time to evaluate. After training,
  the redraw stage fine-tunes the IDM on fresh demos redrawn by the new planner
  (`--config.redraw.episodes=0` leaves the shipped IDM as it is).
  """
  c = gpu_config()
  for kind in ("planner", "tsr", "idm"):
    c[kind].train.init_from = f"{PRETRAINED}/{kind}"
  c.idm.model.overrides.dtype = None   # the shipped IDM as it was trained (float32)
  c.planner.train.num_steps = 10000
  c.planner.optim.lr = 2e-4          # the shipped run's (the gpu run's is 4e-4)
  # half of the planner's clips start mid-episode (the shipped run: a quarter): the
  # closed loop replans from mid-episode frames, which run 5's planner had seen too little
  # of (BUILD.md, the closed loop on the shipped weights)
  c.planner.video.random_start = 0.5
  # the planner is the weak link (BUILD.md run 5, the ladder: the shipped IDM solves every
  # scene from the oracle's video): it has the accelerator to itself. The TSR and IDM stay
  # at their shipped steps (a run at or past num_steps is kept as it is)
  c.tsr.train.num_steps = 600
  c.idm.train.num_steps = 6000
  # open and closed loop side by side (replanning every 5 plan actions, 200 scenes per split)
  c.eval.closed_replan_every = 5
  c.eval.closed_episodes = 200
  c.eval.replan_t_start = 0.5      # warm-started replans, as gpu_long
  c.eval_reserve_s = 200.0
  return _redraw_gpu(c)


CONFIGS = {"quick": quick_config, "gpu": gpu_config, "gpu_long": gpu_long_config,
           "gpu_more": gpu_more_config,
           "cliport_quick": cliport_quick_config, "cliport_gpu": cliport_gpu_config}


def get_config(arg=None):
  name = (arg or "quick").strip()
  if name not in CONFIGS:
    raise ValueError(f"--config {name!r}; expected one of {sorted(CONFIGS)}")
  return CONFIGS[name]()
