"""The policies of a UniPi workdir, each built by one function of a table, run by the harness.

  evaluate_workdir("runs/quickstart", options_from_config(config.eval), policy="unipi",
                   episodes=32)

Policies (`BUILDERS`):
  unipi       plan (coarse + temporal SR), infer actions with the inverse dynamics, act
  oracle      the scripted oracle through the same harness
  idm_oracle  the inverse dynamics on the oracle's own video (UniPi with a perfect planner)
  replay      the demos' plan-level labels through the executor (`eval.replay`)
  plans       the plans an open-loop unipi evaluation stored (`save_plans`), executed again
              with this workdir's inverse dynamics and executor (`eval.stored_plans`)
  baseline    a Table 1 baseline run (`policy/`: transformer BC / TT or state-based
              diffusion, `eval.baselines`) through the same executor

A builder `(paths, env, options, abstract) -> Policy` restores what its policy
needs from the workdir (`eval.workdir` layout; with `abstract`, parameter shapes
only) and returns the jitted episode function with its host-side encoder and
settings; `evaluate_workdir` hands it to `harness.evaluate`, `lower_workdir`
lowers the same program. `evaluate_tasks` runs one harness cell per task of a
list (a multi-task run, e.g. trained on the cliport_train suite and evaluated on
cliport_test), each task's env built at the run's resolution, and writes the
per-task table.
"""
from __future__ import annotations

import dataclasses
import os
from typing import Callable, Optional

import jax

from unipi_jax.envs import suites
from unipi_jax.eval import agent as agent_lib
from unipi_jax.eval import baselines as baselines_lib
from unipi_jax.eval import harness, replay, stored_plans
from unipi_jax.eval import rollout as rollout_lib
from unipi_jax.eval import workdir as workdir_lib
from unipi_jax.eval import trained as trained_lib
from unipi_jax.eval.trained import Trained, load_trained
from unipi_jax.models import count_params
from unipi_jax.planning.planner import SampleConfig
from unipi_jax.planning.policy import ExecutionConfig


PLANS = "plans"   # the `dirs` key of policy "plans": the folder of stored plans


@dataclasses.dataclass(frozen=True)
class Options:
  """How a policy samples and acts (an `eval` config section, read by `options_from_config`).

  Attributes:
    coarse_sampling: sampling of the coarse planner.
    tsr_sampling: sampling of the temporal SR stage (None: the coarse one).
    execution: the executor (its frame stride and action space come from the IDM run).
    num_actions: plan actions per episode (None: enough to cover the episode).
    use_tsr: plan with the temporal SR model.
    float_plans: the unipi episodes return their plans as the sampler made them (float32),
      for `harness.evaluate(save_plans=True)`.
  """
  coarse_sampling: SampleConfig = SampleConfig()
  tsr_sampling: Optional[SampleConfig] = None
  execution: ExecutionConfig = ExecutionConfig()
  num_actions: Optional[int] = None
  use_tsr: bool = True
  float_plans: bool = False


def options_from_config(e) -> Options:
  """`Options` of an `eval` config section (experiments/configs/common.py `eval_config`).

  `replan_every` 0 is open loop (ExecutionConfig's default: never replan).
  """
  # configs saved before the key existed have the executor's default
  threshold = float(e.get("suction_threshold", ExecutionConfig.suction_threshold))
  execution = ExecutionConfig(action_mode=e.action_mode, suction_threshold=threshold).validate()
  if e.replan_every > 0:
    execution = dataclasses.replace(execution, replan_every=int(e.replan_every))
  # configs saved before the key existed replan from pure noise
  execution = dataclasses.replace(execution, replan_t_start=e.get(
      "replan_t_start", ExecutionConfig.replan_t_start)).validate()
  return Options(coarse_sampling=SampleConfig(e.guidance_weight, e.sampler, e.num_steps),
                 tsr_sampling=SampleConfig(e.tsr_guidance_weight, e.sampler, e.tsr_num_steps),
                 execution=execution, num_actions=int(e.num_actions) or None,
                 use_tsr=bool(e.use_tsr))


@dataclasses.dataclass
class Policy:
  """A built policy: what the harness runs and records.

  Attributes:
    episode_fn: jitted `(goal [B, G], keys [B], **encode(goal)) -> Rollout` (a BoundJit).
    encode: host `goal [B, G] -> extra keyword arrays` (the instruction tokens).
    settings: recorded in results.json and the report.
    title: the report's title.
    models: {name: Trained or None} the policy restored.
    agent: the UniPiAgent (unipi only).
  """
  episode_fn: Callable
  encode: Callable
  settings: dict
  title: str
  models: dict = dataclasses.field(default_factory=dict)
  agent: Optional[rollout_lib.UniPiAgent] = None


def no_text(goals) -> dict:
  """The encoder of a policy that reads no instruction tokens."""
  return {}


def default_num_actions(env, frame_stride: int) -> int:
  """Plan-level actions covering the episode: ceil(episode_length / frame_stride)."""
  return -(-env.config.episode_length // int(frame_stride))


def token_encoder(coarse: Trained, tsr: Optional[Trained], instruction: Callable) -> Callable:
  """Host `goal [B, G] -> {"text": ..., "tsr_text": ...}` with each model's tokenizer
  (`instruction(goal) -> str`, the env's)."""
  tsr = tsr or coarse

  def encode(goals):
    return {"text": rollout_lib.encode_goals(coarse.tokenizer, goals, coarse.config.text.max_len,
                                             instruction),
            "tsr_text": rollout_lib.encode_goals(tsr.tokenizer, goals, tsr.config.text.max_len,
                                                 instruction)}
  return encode


def check_vocabulary(env, models: dict, texts=None) -> None:
  """ValueError naming an instruction of the env's split (or of `texts`) that a text model of
  `models` cannot read (a word outside its vocabulary, or longer than its text.max_len),
  before any compile."""
  if texts is None:
    texts = sorted({env.instruction(g) for g in env.goal_table()})
  for name, m in models.items():
    if m is not None and m.tokenizer is not None and m.config.text.encoder == "learned":
      try:
        trained_lib.check_instructions(m.tokenizer, texts, m.config.text.max_len)
      except ValueError as e:
        raise ValueError(f"{type(env).__name__} ({name} run): {e}") from None


def oracle_episode_fn(env) -> rollout_lib.BoundJit:
  """jit((goal [B,G], keys [B]) -> Rollout) of the scripted oracle over the full episode."""
  length = env.config.episode_length
  stride = next(s for s in (4, 2, 1) if length % s == 0)
  return rollout_lib.BoundJit(jax.jit(lambda goal, keys: rollout_lib.oracle_episodes(
      env, goal, keys, num_steps=length, frame_stride=stride, oracle_action=env.oracle_action)))


def unipi_episode_fn(env, agent, params, num_actions: int,
                     float_plans: bool = False) -> rollout_lib.BoundJit:
  """jit((goal, keys, text, tsr_text) -> Rollout) of the UniPi agent, `params` bound."""
  fn = jax.jit(lambda p, goal, keys, text, tsr_text: rollout_lib.unipi_episodes(
      env, agent, p, goal, keys, text, tsr_text, num_actions=num_actions,
      float_plans=float_plans))
  return rollout_lib.BoundJit(fn, (params,))


def idm_oracle_episode_fn(env, idm_apply, idm_params, execution,
                          num_actions: int) -> rollout_lib.BoundJit:
  """jit((goal, keys) -> Rollout) of the IDM on the oracle's video, `idm_params` bound."""
  if num_actions * execution.frame_stride > env.config.episode_length:
    raise ValueError(f"num_actions={num_actions} x frame_stride={execution.frame_stride} exceeds "
                     f"episode_length={env.config.episode_length}")
  fn = jax.jit(lambda p, goal, keys: rollout_lib.idm_oracle_episodes(
      env, idm_apply, p, goal, keys, num_actions=num_actions, execution=execution,
      oracle_action=env.oracle_action))
  return rollout_lib.BoundJit(fn, (idm_params,))


def _load(path, env, abstract):
  return load_trained(path, frame_shape=(env.config.height, env.config.width, 3),
                      abstract=abstract)


def _runs(models: dict) -> dict:
  used = [(k, m) for k, m in models.items() if m]
  return {"train_steps": {k: m.step for k, m in used},
          "params": {k: count_params(m.params) for k, m in used}}


def build_unipi(paths, env, options: Options, abstract: bool = False) -> Policy:
  """UniPi from the planner, TSR (unless `options.use_tsr` is off) and IDM runs of `paths`."""
  models = {"planner": _load(paths[workdir_lib.PLANNER], env, abstract),
            "tsr": _load(paths[workdir_lib.TSR], env, abstract) if options.use_tsr else None,
            "idm": _load(paths[workdir_lib.IDM], env, abstract)}
  agent, params = agent_lib.make_agent(
      models["planner"], models["tsr"], models["idm"], coarse_sampling=options.coarse_sampling,
      tsr_sampling=options.tsr_sampling, execution=options.execution)
  n = options.num_actions or default_num_actions(env, agent.execution.frame_stride)
  settings = dict(coarse_sampling=str(agent.coarse),
                  tsr_sampling=str(agent.tsr) if options.use_tsr else "none",
                  execution=str(agent.execution), plan_actions=n, horizon=agent.planner.horizon,
                  **_runs(models))
  return Policy(unipi_episode_fn(env, agent, params, n, options.float_plans),
                token_encoder(models["planner"], models["tsr"], env.instruction), settings,
                "UniPi: task completion on seen and novel instructions", models, agent)


def build_oracle(paths, env, options: Options, abstract: bool = False) -> Policy:
  """The scripted oracle (nothing is restored)."""
  return Policy(oracle_episode_fn(env), no_text, {},
                "Scripted oracle through the evaluation harness")


def _load_idm(paths, env, abstract):
  idm = _load(paths[workdir_lib.IDM], env, abstract)
  if idm.config.kind != "idm":
    raise ValueError(f"{paths[workdir_lib.IDM]} is a {idm.config.kind!r} run; expected an "
                     "inverse dynamics run")
  return idm


def build_idm_oracle(paths, env, options: Options, abstract: bool = False) -> Policy:
  """The IDM run of `paths` on the oracle's video."""
  idm = _load_idm(paths, env, abstract)
  execution = agent_lib.idm_execution(idm, options.execution)
  n = options.num_actions or default_num_actions(env, execution.frame_stride)
  fn = idm_oracle_episode_fn(env, rollout_lib.idm_pair_apply(idm.model, execution.action_space),
                             idm.params, execution, n)
  return Policy(fn, no_text, dict(execution=str(execution), plan_actions=n, **_runs({"idm": idm})),
                "Inverse dynamics on the oracle's video (a perfect planner)", {"idm": idm})


def _plans_dir(paths) -> str:
  if not paths.get(PLANS):
    raise ValueError("policy='plans' needs the folder of an evaluation that stored its plans "
                     "(dirs={'plans': DIR}, --plans_dir DIR)")
  return paths[PLANS]


def build_stored_plans(paths, env, options: Options, abstract: bool = False) -> Policy:
  """The IDM run of `paths` executing the plans stored in `paths["plans"]` (open loop)."""
  stored = stored_plans.load(_plans_dir(paths))
  idm = _load_idm(paths, env, abstract)
  execution = agent_lib.idm_execution(idm, options.execution)
  n = options.num_actions or stored["num_actions"]
  if execution.replan_every < n:
    raise ValueError(f"replan_every={execution.replan_every}: policy='plans' executes the "
                     "stored open-loop plans; expected open loop (replan_every 0)")
  fn = stored_plans.episode_fn(env, rollout_lib.idm_pair_apply(idm.model, execution.action_space),
                               idm.params, execution, stored, n)
  return Policy(fn, no_text, dict(execution=str(execution), plan_actions=n,
                                  plans=os.path.abspath(paths[PLANS]), **_runs({"idm": idm})),
                "UniPi's stored plans executed by the inverse dynamics", {"idm": idm})


def build_replay(paths, env, options: Options, abstract: bool = False) -> Policy:
  """The demos' labels replayed open loop (`replay.replay_setup`, rendered for GIFs)."""
  _, fn, settings = replay.replay_setup(paths, action_mode=options.execution.action_mode)
  return Policy(fn, no_text, settings,
                "The demos' plan-level labels replayed through the executor")


def baseline_episode_fn(env, act, params, num_actions: int, context: int, execute_every: int,
                        execution) -> rollout_lib.BoundJit:
  """jit((goal, keys, text) -> Rollout) of a baseline's context policy, `params` bound."""
  fn = jax.jit(lambda p, goal, keys, text: rollout_lib.context_episodes(
      env, act, p, goal, keys, text, num_actions=num_actions, context=context,
      execute_every=execute_every, execution=execution))
  return rollout_lib.BoundJit(fn, (params,))


def build_baseline(paths, env, options: Options, abstract: bool = False) -> Policy:
  """The baseline run in `paths["policy"]` (a `bc` or `diffuser` training run)."""
  trained = _load(paths[workdir_lib.POLICY], env, abstract)
  act, context, every, execution = baselines_lib.baseline_policy(
      trained, options.coarse_sampling, options.execution)
  n = options.num_actions or default_num_actions(env, execution.frame_stride)
  name = trained.config.get("baseline", trained.config.kind)
  settings = dict(baseline=name, execution=str(execution), plan_actions=n, context=context,
                  execute_every=every, **_runs({"policy": trained}))
  if trained.config.kind == "diffuser":
    settings["sampling"] = str(options.coarse_sampling)
  encode = lambda goals: {"text": rollout_lib.encode_goals(trained.tokenizer, goals,
                                                           trained.config.text.max_len,
                                                           env.instruction)}
  return Policy(baseline_episode_fn(env, act, trained.params, n, context, every, execution),
                encode, settings, f"Baseline {name}: task completion on seen and novel instructions",
                {"policy": trained})


BUILDERS = {"unipi": build_unipi, "oracle": build_oracle, "idm_oracle": build_idm_oracle,
            "replay": build_replay, "baseline": build_baseline, "plans": build_stored_plans}
POLICIES = tuple(BUILDERS)


def _builder(policy):
  if policy not in BUILDERS:
    raise ValueError(f"policy={policy!r}; expected one of {POLICIES}")
  return BUILDERS[policy]


def evaluate_workdir(workdir: str, options: Options = Options(), *, policy: str = "unipi",
                     episodes: int = 32, batch_size: int = 16, seed: int = 0,
                     out_dir: Optional[str] = None, splits=("seen", "novel"),
                     max_videos: int = 4, dirs: Optional[dict] = None,
                     concurrent: bool = False, save_plans: bool = False) -> dict:
  """Evaluates `policy` on the environment of `workdir`/data; returns the results dict.

  `concurrent` runs the splits at once in threads (`harness.evaluate`).
  `save_plans` (unipi, open loop) stores every plan in `out_dir`/plans-<split>.npz, which
  policy "plans" with `dirs={"plans": out_dir}` executes again (`eval.stored_plans`).

  The models are restored from `workdir`/{planner,tsr,idm} (or `dirs`
  overriding any of "data", "planner", "tsr", "idm", and "plans"). Results go to `out_dir`
  (default `workdir`/eval_<policy>).
  """
  build = _builder(policy)
  paths = workdir_lib.paths(workdir, dirs)
  env = workdir_lib.env_from_dataset(paths[workdir_lib.DATA])
  if save_plans:
    # an episode has at most episode_length plan actions: replanning no sooner is one plan
    if policy != "unipi" or options.execution.replan_every < env.config.episode_length:
      raise ValueError(f"save_plans with policy={policy!r}, replan_every="
                       f"{options.execution.replan_every}: only open-loop unipi evaluations "
                       "store their plans")
    options = dataclasses.replace(options, float_plans=True)
  if policy == PLANS:
    stored_plans.check_matches(_plans_dir(paths), env, splits, episodes, seed)
  built = build(paths, env, options)
  settings = {"policy": policy, "env": type(env).__name__,
              "episode_length": env.config.episode_length,
              "resolution": f"{env.config.height}x{env.config.width}", **built.settings}
  return harness.evaluate(
      built.episode_fn, env, out_dir or os.path.join(workdir, f"eval_{policy}"),
      episodes=episodes, batch_size=batch_size, seed=seed, encode=built.encode, splits=splits,
      settings=settings, max_videos=max_videos, title=built.title, concurrent=concurrent,
      save_plans=save_plans)


def lower_workdir(workdir: str, options: Options = Options(), *, policy: str = "unipi",
                  episodes: int = 32, batch_size: int = 16, seed: int = 0,
                  splits=("seen", "novel"), dirs: Optional[dict] = None, abstract: bool = True):
  """The lowered program `evaluate_workdir` with the same arguments runs (`jax.stages.Lowered`).

  With `abstract`, the models' parameters are shapes only: this works as soon
  as the training runs have written their config and tokenizer, before any
  checkpoint exists. `.compile()` on the result fills the persistent compilation
  cache, from which the evaluation then loads its program (see experiments/reproduce).
  """
  build = _builder(policy)
  paths = workdir_lib.paths(workdir, dirs)
  env = workdir_lib.env_from_dataset(paths[workdir_lib.DATA])
  built = build(paths, env, options, abstract=abstract)
  if episodes < 1:
    raise ValueError(f"episodes={episodes}; expected >= 1")
  drawn = rollout_lib.draw_goals(env, splits[0], episodes, seed)
  return rollout_lib.run_batches(built.episode_fn, drawn, batch_size, seed, built.encode,
                                 lower_only=True)


def evaluate_tasks(workdir: str, options: Options = Options(), *, tasks, policy: str = "unipi",
                   episodes: int = 32, batch_size: int = 16, seed: int = 0,
                   out_dir: Optional[str] = None, max_videos: int = 4,
                   dirs: Optional[dict] = None) -> dict:
  """Evaluates `policy` of `workdir` on every task of `tasks` (a suite name or a list of
  registered task names); returns the combined results dict.

  One harness cell per task: the task's env is built at the run's resolution
  (`workdir.task_env`: a task the dataset holds keeps its recorded config), the
  policy is built for it (its own compile: each task has its own MJX model), and
  `episodes` instructions of the task's own split run with the same fresh-scene
  seeding as a single-task evaluation (`seed`, episode keys fold_in(key(seed), i)).
  Writes OUT/<task>/{results.json, report.md, GIFs} and OUT/{results.json,
  report.md} with per-task success +- s.e. (OUT default `workdir`/eval_<policy>).
  """
  envs, built = _task_policies(workdir, options, tasks, policy, episodes, dirs, abstract=False)
  out_dir = out_dir or os.path.join(workdir, f"eval_{policy}")
  title = next(iter(built.values())).title.split(":")[0]
  per_task = {}
  for task, env in envs.items():
    print(f"[eval] task {task}", flush=True)
    b = built[task]
    settings = {"policy": policy, "task": task, "env": type(env).__name__,
                "split": env.config.split, "episode_length": env.config.episode_length,
                "resolution": f"{env.config.height}x{env.config.width}", **b.settings}
    per_task[task] = harness.evaluate(
        b.episode_fn, env, os.path.join(out_dir, task), episodes=episodes,
        batch_size=batch_size, seed=seed, encode=b.encode, splits=(None,),
        settings=settings, max_videos=max_videos, title=f"{title}: task completion on {task}")
  results = harness.write_tasks_report(
      per_task, out_dir, title=f"{title}: task completion per task",
      settings={"policy": policy, "tasks": list(envs), "episodes_per_task": episodes,
                "seed": seed})
  results["videos"] = {t: [dict(v, file=f"{t}/{v['file']}") for vs in r["videos"].values()
                           for v in vs] for t, r in per_task.items()}
  return results


def _task_policies(workdir, options, tasks, policy, episodes, dirs, abstract):
  """({task: env}, {task: built policy}) of `evaluate_tasks` and `lower_tasks`, checked."""
  build = _builder(policy)
  if policy in ("replay", PLANS):
    raise ValueError(f"policy={policy!r} replays the demos or stored plans of one task; expected "
                     f"one of {tuple(p for p in POLICIES if p not in ('replay', PLANS))} for a "
                     "task list")
  tasks = suites.resolve(tasks)
  if episodes < 1:
    raise ValueError(f"episodes={episodes}; expected >= 1")
  paths = workdir_lib.paths(workdir, dirs)
  envs = {t: workdir_lib.task_env(paths[workdir_lib.DATA], t) for t in tasks}
  built = {t: build(paths, env, options, abstract=abstract) for t, env in envs.items()}
  for t, env in envs.items():              # every task's words, before the first compile
    check_vocabulary(env, built[t].models)
  return envs, built


def lower_tasks(workdir: str, options: Options = Options(), *, tasks, policy: str = "unipi",
                episodes: int = 32, batch_size: int = 16, seed: int = 0,
                dirs: Optional[dict] = None, abstract: bool = True) -> dict:
  """{task: the lowered program `evaluate_tasks` with the same arguments runs for it}, in the
  order it runs them (`jax.stages.Lowered`, one per task: each task has its own MJX model).

  With `abstract`, the models' parameters are shapes only (as `lower_workdir`): the
  programs lower as soon as the training runs have written their config and tokenizer, and
  `.compile()` on each fills the persistent compilation cache the evaluation loads from.
  """
  envs, built = _task_policies(workdir, options, tasks, policy, episodes, dirs, abstract)
  out = {}
  split_seed = rollout_lib.split_seed(seed, None, 0)   # harness.evaluate's one split (None)
  for task, env in envs.items():
    drawn = rollout_lib.draw_goals(env, None, episodes, split_seed)
    out[task] = rollout_lib.run_batches(built[task].episode_fn, drawn, batch_size, split_seed,
                                        built[task].encode, lower_only=True)
  return out
