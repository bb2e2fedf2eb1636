"""Evaluation of a policy on seen and novel instructions: rollouts -> table, JSON, GIFs.

`evaluate(...)` draws `episodes` instructions per split (uniformly from the
split's instruction set, on the host, seeded), runs them in jitted batches
(`rollout.run_batches`; one compile serves every batch and both splits, since
only array values change), and writes into `out_dir`:

  results.json   the table (seen/novel x place/relation, mean +- binomial s.e.
                 and bootstrap s.e.), per-episode outcomes, settings, timings
  report.md      the Markdown table and the GIF gallery
  <split>_NN.gif generated plan (left) beside the executed rollout (right)
"""
from __future__ import annotations

import dataclasses
import os
import time
from typing import Callable, Optional

import jax
import numpy as np

from unipi_jax.envs import language
from unipi_jax.eval import metrics, report, rollout as rollout_lib

RESULTS_FILE, REPORT_FILE = "results.json", "report.md"


def run_split(episode_fn: Callable, goals: np.ndarray, *, episodes: int, batch_size: int,
              seed: int, encode: Callable = lambda g: {}):
  """(Rollout of `episodes` episodes on instructions drawn from `goals`, seconds)."""
  drawn = rollout_lib.sample_goals(goals, episodes, seed)
  t0 = time.perf_counter()
  out = rollout_lib.run_batches(episode_fn, drawn, batch_size, seed, encode,
                                progress=_print_progress)
  return out, time.perf_counter() - t0


def _print_progress(done, total, seconds):
  print(f"[eval] {done}/{total} episodes ({seconds:.0f} s, the first batch includes compilation)",
        flush=True)


def _gif_entries(out_dir, split, out, max_videos):
  if max_videos <= 0:
    return []
  frames = out.frames
  plans = out.plans[:, 0] if out.plans.shape[1] else None  # the oracle makes no plan
  texts = [language.instruction_text(g) for g in out.goal]
  return report.write_plan_gifs(out_dir, split, frames[:, 0], plans, frames, texts,
                                out.success, max_videos=max_videos)


def evaluate(episode_fn: Callable, split: language.Split, out_dir: str, *, episodes: int,
             batch_size: int, seed: int = 0, encode: Callable = lambda g: {},
             splits=("seen", "novel"), settings: Optional[dict] = None, max_videos: int = 4,
             bootstrap: int = 1000, title: str = "UniPi evaluation",
             stages=None) -> dict:
  """Runs every split, writes results.json, report.md and GIFs; returns the results dict.

  Args:
    episode_fn: jitted `(goal [B, 4], keys [B], **encode(goal)) -> Rollout`.
    split: the seen/novel instruction split.
    out_dir: where to write.
    episodes, batch_size: episodes per split and scenes per jitted batch.
    seed: seeds the instruction draw (split-specific offsets) and the rollouts.
    encode: host function goal [B, 4] -> extra keyword arrays (instruction tokens).
    splits: which splits to run.
    settings: recorded in the JSON and the report.
    max_videos: GIFs per split.
    bootstrap: bootstrap resamples (0: off).
    stages: names of the env's progress flags (`env.PROGRESS_STAGES`) for the
      failure breakdown of `Rollout.progress` (table per split); none: no breakdown.
  """
  if episodes < 1:
    raise ValueError(f"episodes={episodes}; expected >= 1")
  os.makedirs(out_dir, exist_ok=True)
  outcomes, kinds, per_episode, videos, seconds, progress = {}, {}, {}, {}, {}, {}
  has_plans = True
  for i, name in enumerate(splits):
    out, dt = run_split(episode_fn, rollout_lib.split_goals(split, name), episodes=episodes,
                        batch_size=batch_size, seed=seed + 1000 * i, encode=encode)
    outcomes[name], kinds[name] = out.success, rollout_lib.instruction_kind(out.goal)
    per_episode[name] = [{"instruction": language.instruction_text(g), "success": bool(s)}
                         for g, s in zip(out.goal, out.success)]
    videos[name] = _gif_entries(out_dir, name, out, max_videos)
    has_plans = has_plans and out.plans.shape[1] > 0
    seconds[name] = dt
    if out.progress.shape[1]:
      progress[name] = out.progress
  table = metrics.results_table(outcomes, kinds, bootstrap=bootstrap)
  if progress and stages is None:
    stages = [f"stage_{i}" for i in range(next(iter(progress.values())).shape[1])]
  breakdown = metrics.progress_breakdown(progress, stages) if progress else {}
  settings = dict(settings or {}, episodes_per_split=episodes, batch_size=batch_size, seed=seed,
                  backend=jax.default_backend())
  results = {"table": metrics.table_json(table), "settings": settings, "seconds": seconds,
             "episodes": per_episode, "videos": videos,
             "progress": metrics.breakdown_json(breakdown)}
  report.write_json(os.path.join(out_dir, RESULTS_FILE), results)
  timing = "Wall time per split (s, including compilation in the first): " + ", ".join(
      f"{k} {v:.1f}" for k, v in seconds.items())
  table_md = metrics.table_markdown(table)
  if breakdown:
    table_md += "\n" + metrics.breakdown_markdown(breakdown)
  md = report.report_markdown(title, table_md, settings, videos, timing,
                              **({} if has_plans else {"gallery": "Executed rollouts"}))
  report.atomic_write_bytes(os.path.join(out_dir, REPORT_FILE), md.encode())
  results["markdown_table"] = metrics.table_markdown(table)
  results["breakdown_markdown"] = metrics.breakdown_markdown(breakdown)
  results["out_dir"] = out_dir
  return results


# ---- a UniPi workdir: data/, planner/, tsr/, idm/ -> eval/ -------------------

DATA, PLANNER, TSR, IDM = "data", "planner", "tsr", "idm"


def env_from_dataset(data_dir: str):
  """The environment a dataset was generated with (name and config from its manifest)."""
  from unipi_jax.data import store
  from unipi_jax.envs import registry
  manifest = store.read_json(os.path.join(data_dir, store.MANIFEST))
  cfg = manifest["config"]["env_config"]
  cfg = {k: tuple(v) if isinstance(v, list) else v for k, v in cfg.items()}
  return registry.make(manifest["env"], **cfg)


def _build_renderer(env):
  """Builds the env's lazily created renderer outside any trace (its arrays are constants)."""
  getattr(env, "renderer", None)


def oracle_episode_fn(env):
  """jit((goal [B,4], keys [B]) -> Rollout) of the scripted oracle over the full episode (a BoundJit)."""
  from unipi_jax.envs import oracle
  _build_renderer(env)
  length = env.config.episode_length
  stride = next(s for s in (4, 2, 1) if length % s == 0)
  return rollout_lib.BoundJit(jax.jit(lambda goal, keys: rollout_lib.oracle_episodes(
      env, goal, keys, num_steps=length, frame_stride=stride,
      oracle_action=lambda st: oracle.oracle_action(env, st))))


def unipi_episode_fn(env, agent, params, num_actions: int):
  """jit((goal, keys, text, tsr_text) -> Rollout) of the UniPi agent, `params` bound (a BoundJit)."""
  _build_renderer(env)
  fn = jax.jit(lambda p, goal, keys, text, tsr_text: rollout_lib.unipi_episodes(
      env, agent, p, goal, keys, text, tsr_text, num_actions=num_actions))
  return rollout_lib.BoundJit(fn, (params,))


def default_num_actions(env, frame_stride: int) -> int:
  """Plan-level actions covering the episode: ceil(episode_length / frame_stride)."""
  return -(-env.config.episode_length // int(frame_stride))


def token_encoder(coarse, tsr):
  """Host `goal [B, 4] -> {"text": ..., "tsr_text": ...}` with each model's tokenizer."""
  tsr = tsr or coarse
  def encode(goals):
    return {"text": rollout_lib.encode_goals(coarse.tokenizer, goals, coarse.config.text.max_len),
            "tsr_text": rollout_lib.encode_goals(tsr.tokenizer, goals, tsr.config.text.max_len)}
  return encode


def _workdir_paths(workdir, dirs):
  paths = {k: os.path.join(workdir, k) for k in (DATA, PLANNER, TSR, IDM)}
  paths.update(dirs or {})
  return paths


def _unipi(paths, env, *, coarse_sampling, tsr_sampling, execution, num_actions, use_tsr,
           abstract=False):
  """(episode_fn, encode, models, agent, num_actions) of the UniPi agent of `paths`."""
  from unipi_jax.eval import agent as agent_lib
  from unipi_jax.planning import planner as planner_lib
  from unipi_jax.planning import policy as policy_lib
  frame = (env.config.height, env.config.width, 3)
  load = lambda d: agent_lib.load_model(d, frame, abstract=abstract)
  models = {"planner": load(paths[PLANNER]), "tsr": load(paths[TSR]) if use_tsr else None,
            "idm": load(paths[IDM])}
  agent, params = agent_lib.make_agent(
      models["planner"], models["tsr"], models["idm"],
      coarse_sampling=coarse_sampling or planner_lib.SampleConfig(), tsr_sampling=tsr_sampling,
      execution=execution or policy_lib.ExecutionConfig())
  n = num_actions or default_num_actions(env, agent.execution.frame_stride)
  fn = unipi_episode_fn(env, agent, params, n)
  return fn, token_encoder(models["planner"], models["tsr"]), models, agent, n


POLICIES = ("unipi", "oracle", "idm_oracle", "replay")


def _check_policy(policy):
  if policy not in POLICIES:
    raise ValueError(f"policy={policy!r}; expected one of {POLICIES}")


def idm_oracle_episode_fn(env, idm_apply, idm_params, execution, num_actions: int):
  """jit((goal, keys) -> Rollout) of the IDM on the oracle's video, `idm_params` bound (a BoundJit)."""
  from unipi_jax.envs import oracle
  _build_renderer(env)
  if num_actions * execution.frame_stride > env.config.episode_length:
    raise ValueError(f"num_actions={num_actions} x frame_stride={execution.frame_stride} exceeds "
                     f"episode_length={env.config.episode_length}")
  fn = jax.jit(lambda p, goal, keys: rollout_lib.idm_oracle_episodes(
      env, idm_apply, p, goal, keys, num_actions=num_actions, execution=execution,
      oracle_action=lambda st: oracle.oracle_action(env, st)))
  return rollout_lib.BoundJit(fn, (idm_params,))


def _idm_oracle(paths, env, *, execution, num_actions, abstract=False):
  """(episode_fn, idm model, execution, num_actions) of the IDM of `paths` on oracle videos."""
  from unipi_jax.eval import agent as agent_lib
  from unipi_jax.planning import policy as policy_lib
  idm = agent_lib.load_model(paths[IDM], (env.config.height, env.config.width, 3),
                             abstract=abstract)
  if idm.config.kind != "idm":
    raise ValueError(f"{paths[IDM]} is a {idm.config.kind!r} run; expected an inverse dynamics run")
  execution = agent_lib.idm_execution(idm, execution)
  n = num_actions or default_num_actions(env, execution.frame_stride)
  fn = idm_oracle_episode_fn(env, rollout_lib.idm_pair_apply(idm.module, execution.action_space),
                             idm.params, execution, n)
  return fn, idm, execution, n


def evaluate_workdir(workdir: str, *, policy: str = "unipi", episodes: int = 32,
                     batch_size: int = 16, seed: int = 0, out_dir: Optional[str] = None,
                     coarse_sampling=None, tsr_sampling=None, execution=None,
                     num_actions: Optional[int] = None, splits=("seen", "novel"),
                     max_videos: int = 4, dirs: Optional[dict] = None,
                     use_tsr: bool = True) -> dict:
  """Evaluates `policy` on the environment of `workdir`/data.

  Policies: "unipi" (plan, inverse dynamics, act), "oracle" (the scripted
  oracle through the same harness), "idm_oracle" (the inverse dynamics on
  the oracle's own video: UniPi with a perfect planner) and "replay" (the
  demos' plan-level labels through the executor: a perfect planner and IDM;
  see eval.ladder). The models are
  restored from `workdir`/{planner,tsr,idm} (or `dirs` overriding any of
  "data", "planner", "tsr", "idm"). Results go to
  `out_dir` (default `workdir`/eval_<policy>). Returns the results dict.
  """
  from unipi_jax.eval import agent as agent_lib
  _check_policy(policy)
  paths = _workdir_paths(workdir, dirs)
  env = env_from_dataset(paths[DATA])
  out_dir = out_dir or os.path.join(workdir, f"eval_{policy}")
  settings = {"policy": policy, "env": type(env).__name__,
              "episode_length": env.config.episode_length,
              "resolution": f"{env.config.height}x{env.config.width}"}
  stages = getattr(env, "PROGRESS_STAGES", None)
  if policy == "oracle":
    return evaluate(oracle_episode_fn(env), env.split, out_dir, episodes=episodes,
                    batch_size=batch_size, seed=seed, splits=splits, settings=settings,
                    max_videos=max_videos, title="Scripted oracle through the evaluation harness",
                    stages=stages)
  if policy == "replay":
    from unipi_jax.eval import ladder
    _, fn, replay_settings = ladder.replay_setup(
        workdir, dirs=dirs, action_mode=(execution.action_mode if execution else "interpolate"))
    settings.update(replay_settings)
    return evaluate(fn, env.split, out_dir, episodes=episodes, batch_size=batch_size, seed=seed,
                    splits=splits, settings=settings, max_videos=max_videos, stages=stages,
                    title="The demos' plan-level labels replayed through the executor")
  if policy == "idm_oracle":
    fn, idm, execution, n = _idm_oracle(paths, env, execution=execution, num_actions=num_actions)
    settings.update(execution=str(execution), plan_actions=n, train_steps={"idm": idm.step},
                    params={"idm": agent_lib.count_params(idm.params)})
    return evaluate(fn, env.split, out_dir, episodes=episodes, batch_size=batch_size, seed=seed,
                    splits=splits, settings=settings, max_videos=max_videos, stages=stages,
                    title="Inverse dynamics on the oracle's video (a perfect planner)")
  fn, encode, models, agent, n = _unipi(
      paths, env, coarse_sampling=coarse_sampling, tsr_sampling=tsr_sampling,
      execution=execution, num_actions=num_actions, use_tsr=use_tsr)
  used = [(k, m) for k, m in models.items() if m]
  settings.update(
      coarse_sampling=str(agent.coarse), tsr_sampling=str(agent.tsr) if use_tsr else "none",
      execution=str(agent.execution), plan_actions=n, horizon=agent.planner.horizon,
      train_steps={k: m.step for k, m in used},
      params={k: agent_lib.count_params(m.params) for k, m in used})
  return evaluate(fn, env.split, out_dir, episodes=episodes, batch_size=batch_size, seed=seed,
                  encode=encode, splits=splits, settings=settings, max_videos=max_videos,
                  stages=stages, title="UniPi: task completion on seen and novel instructions")


def lower_workdir(workdir: str, *, policy: str = "unipi", episodes: int = 32,
                  batch_size: int = 16, seed: int = 0, coarse_sampling=None,
                  tsr_sampling=None, execution=None, num_actions: Optional[int] = None,
                  splits=("seen", "novel"), dirs: Optional[dict] = None, use_tsr: bool = True,
                  abstract: bool = True):
  """The lowered program `evaluate_workdir` with the same arguments runs (`jax.stages.Lowered`).

  With `abstract` (UniPi), the models' parameters are shapes only: this works as
  soon as the training runs have written their config and tokenizer, before any
  checkpoint exists. `.compile()` on the result fills the persistent compilation
  cache, from which the evaluation then loads its program (see experiments/reproduce).
  """
  _check_policy(policy)
  paths = _workdir_paths(workdir, dirs)
  env = env_from_dataset(paths[DATA])
  if policy == "oracle":
    fn, encode = oracle_episode_fn(env), lambda g: {}
  elif policy == "replay":
    from unipi_jax.eval import ladder
    fn, encode = ladder.replay_setup(workdir, dirs=dirs, action_mode=(
        execution.action_mode if execution else "interpolate"))[1], lambda g: {}
  elif policy == "idm_oracle":
    fn, encode = _idm_oracle(paths, env, execution=execution, num_actions=num_actions,
                             abstract=abstract)[0], lambda g: {}
  else:
    fn, encode, _, _, _ = _unipi(
        paths, env, coarse_sampling=coarse_sampling, tsr_sampling=tsr_sampling,
        execution=execution, num_actions=num_actions, use_tsr=use_tsr, abstract=abstract)
  if episodes < 1:
    raise ValueError(f"episodes={episodes}; expected >= 1")
  drawn = rollout_lib.sample_goals(rollout_lib.split_goals(env.split, splits[0]), episodes, seed)
  return rollout_lib.run_batches(fn, drawn, batch_size, seed, encode, lower_only=True)
