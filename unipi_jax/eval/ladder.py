"""The diagnostic ladder: every link of the UniPi chain measured on its own.

Each rung writes one JSON file `<workdir>/ladder/<rung>.json` holding its
figures and a one-line summary (`"line"`) that the main job's report lists.

  replay       Perfect-label replay: the demos' plan-level labels (the inverse
               dynamics' label of each frame pair: the oracle's action of control
               step start + action_offset, pairs every frame_stride steps) executed
               through the policy's executor on fresh oracle scenes. The ceiling of
               any UniPi policy with this executor.
  sensitivity  Replay success under joint noise (Gaussian sigma on the 6 joint
               targets) and a tool-tip bias in z (joint actions: IK of fk(q) + bias,
               top-down at robot.TOOL_YAW; tip actions: added to z). Table + PNG.
  idm          The inverse dynamics alone, on the oracle's video of fresh scenes:
               tool-tip error (cm, forward kinematics) per oracle phase, suction
               accuracy on the frames where suction switches, and the idm_oracle
               policy's success.
  planner      The video planner alone against the oracle's video from the same
               reset: PSNR on the pixels the oracle's video changes, and the
               fraction of plans in which the oracle's block moves.
  choice       Does the plan go where the instruction says? Each scene is planned
               once per alternative the instruction could name (paint_place: each
               of its bowls' colours; the same scene and noise), the inverse
               dynamics reads the tool-tip path off each plan, and the task says
               which alternative the path visits (`env.choice_goals`,
               `env.plan_choice`). The rates per split: the named alternative
               visited for the scene's own instruction, for every alternative, for
               alternatives whose instruction is in the training split or not, and
               how often the choice ignores the instruction. Chance is 1/K.

The failure breakdown (grasped -> dipped -> painted -> regrasped -> placed -> success)
is part of every policy's evaluation (`harness.evaluate`, from `Rollout.progress`).

Replay and sensitivity need only the data manifest (the environment); idm needs
the IDM run, planner the planner (and TSR) runs, choice all three. All rungs draw instructions and
scenes as the evaluation does (`rollout.sample_goals`, `rollout.episode_keys`).
"""
from __future__ import annotations

import dataclasses
import io
import json
import os
import time
from typing import Callable, Optional, Sequence

import imageio.v2 as imageio
import jax
import jax.numpy as jnp
import numpy as np

from unipi_jax import atomic
from unipi_jax.envs.tasks.paint_place import oracle
from unipi_jax.eval import agent as agent_lib
from unipi_jax.eval import policies
from unipi_jax.eval import rollout as rollout_lib
from unipi_jax.eval import workdir as workdir_lib
from unipi_jax.eval.replay import Perturbation, demo_labels, replay_setup, with_perturbation
from unipi_jax.eval.trained import load_trained
from unipi_jax.models.frames import to_float, to_uint8
from unipi_jax.planning import actions as actions_lib
from unipi_jax.planning import planner as planner_lib
from unipi_jax.planning import policy as policy_lib

RUNGS = ("replay", "sensitivity", "idm", "planner", "choice")
LADDER_DIR = "ladder"
CHANGE_THRESHOLD = 16  # uint8 levels: a pixel "changes" when any channel moves by more


def check_rungs(rungs) -> tuple:
  """The rung names as a tuple; ValueError naming an unknown one (before any compile)."""
  if isinstance(rungs, str):
    rungs = tuple(r for r in rungs.split(",") if r)
  rungs = tuple(rungs)
  bad = [r for r in rungs if r not in RUNGS]
  if bad or not rungs:
    raise ValueError(f"rungs={list(rungs)}: unknown {bad}; expected a non-empty subset of {RUNGS}")
  return rungs


SENSITIVITY = (Perturbation(), Perturbation(tip_bias_z=0.005), Perturbation(tip_bias_z=0.01),
               Perturbation(joint_noise=0.005), Perturbation(joint_noise=0.01),
               Perturbation(joint_noise=0.02))


# ---- host-side summaries ------------------------------------------------------

def progress_rates(progress: np.ndarray, stages: Sequence[str]) -> dict:
  """{stage: fraction of episodes that reached it} from bool[N, K] flags (K = len(stages))."""
  progress = np.asarray(progress, bool)
  if progress.ndim != 2 or progress.shape[1] != len(stages):
    raise ValueError(f"progress has shape {progress.shape}; expected [N, {len(stages)}] "
                     f"for stages {tuple(stages)}")
  return {s: float(progress[:, i].mean()) if len(progress) else float("nan")
          for i, s in enumerate(stages)}


def _run(fn, env, name, episodes, batch, seed):
  goals = rollout_lib.draw_goals(env, name, episodes, seed)
  return rollout_lib.run_batches(fn, goals, batch, seed)




def sensitivity_table(rows: list, splits: Sequence[str]) -> str:
  head = "| error | " + " | ".join(splits) + " |"
  lines = [head, "|---|" + "---|" * len(splits)]
  for r in rows:
    cells = [f"{100 * r['success'][s]:.1f}" if r["success"].get(s) is not None else "n/a"
             for s in splits]
    lines.append(f"| {r['perturbation']} | " + " | ".join(cells) + " |")
  return "\n".join(lines)


def bar_chart_png(labels: Sequence[str], values: Sequence[float], path: str, *,
                  height: int = 200, bar: int = 28, gap: int = 12) -> np.ndarray:
  """Writes a bar chart of values in [0, 1] as a PNG (numpy + imageio only); returns the image.

  One bar per value, left to right in order, round(v * (height - 1)) px tall
  above a black axis row, with grey grid lines at 0.25 steps; the
  bar of label i is coloured by its kind (grey: none, blue: tip bias, orange:
  joint noise). Labels are not drawn (no font): the Markdown table beside the
  PNG names the bars in the same order.
  """
  values = np.clip(np.nan_to_num(np.asarray(values, float)), 0.0, 1.0)
  n = len(values)
  width = gap + n * (bar + gap)
  img = np.full((height + 2 * gap, width, 3), 255, np.uint8)
  top = gap
  for k in range(5):   # grid at 0, 0.25, ..., 1
    y = top + int(round((1 - k / 4) * (height - 1)))
    img[y, :] = (200, 200, 200)
  colours = {"none": (110, 110, 110), "tip": (40, 100, 200), "joint": (230, 130, 30)}
  for i, (label, v) in enumerate(zip(labels, values)):
    kind = "tip" if label.startswith("tip") else "joint" if label.startswith("joint") else "none"
    x0 = gap + i * (bar + gap)
    y0 = top + int(round((1 - v) * (height - 1)))
    img[y0:top + height, x0:x0 + bar] = colours[kind]
  img[top + height - 1, :] = 0
  out = io.BytesIO()
  imageio.imwrite(out, img, format="png")
  atomic.write_bytes(path, out.getvalue())
  return img


def write_row(workdir: str, rung: str, row: dict) -> str:
  """Writes `<workdir>/ladder/<rung>.json` (strict JSON, atomic); returns the path."""
  out = os.path.join(workdir, LADDER_DIR)
  os.makedirs(out, exist_ok=True)
  path = os.path.join(out, f"{rung}.json")
  atomic.write_json(path, dict(row, rung=rung), allow_nan=False)
  return path


def report_lines(workdir: str) -> list:
  """The one-line summaries of the rungs written under `<workdir>/ladder`, in RUNGS order."""
  lines = []
  for rung in RUNGS:
    path = os.path.join(workdir, LADDER_DIR, f"{rung}.json")
    if os.path.exists(path):
      with open(path) as f:
        lines.append(f"- {rung}: {json.load(f)['line']}")
  return lines


def report_section(workdir: str) -> Optional[str]:
  """'## Diagnostic ladder' and one line per rung written, or None if there is none."""
  lines = report_lines(workdir)
  return "\n".join(["## Diagnostic ladder", ""] + lines) if lines else None


# ---- rungs on a workdir ---------------------------------------------------------

def _workdir_env(workdir, dirs):
  paths = workdir_lib.paths(workdir, dirs)
  return paths, workdir_lib.env_from_dataset(paths[workdir_lib.DATA])


def rung_replay(workdir: str, *, episodes: int = 256, batch_size: int = 64, seed: int = 0,
                splits=("seen", "novel"), dirs=None, **kw) -> dict:
  """Rung a: success of the replayed demo labels per split, with the failure breakdown."""
  env, fn, settings = replay_setup(workdir_lib.paths(workdir, dirs), render=False, **kw)
  stages = tuple(getattr(env, "PROGRESS_STAGES", ()))
  success, breakdown, t0 = {}, {}, time.perf_counter()
  for i, name in enumerate(splits):
    out = _run(fn, env, name, episodes, batch_size, rollout_lib.split_seed(seed, name, i))
    success[name] = float(out.success.mean())
    if stages:
      breakdown[name] = progress_rates(out.progress, stages)
  cells = ", ".join(f"{k} {100 * v:.1f}%" for k, v in success.items())
  row = {"success": success, "progress": breakdown, "episodes_per_split": episodes,
         "seed": seed, "settings": settings, "seconds": time.perf_counter() - t0,
         "backend": jax.default_backend(),
         "line": f"perfect-label replay success ({episodes} scenes per split): {cells}"}
  write_row(workdir, "replay", row)
  return row


def rung_sensitivity(workdir: str, *, episodes: int = 256, batch_size: int = 64, seed: int = 0,
                     splits=("seen", "novel"), perturbations=SENSITIVITY, dirs=None, **kw) -> dict:
  """Rung b: replay success under each perturbation; table (Markdown) and PNG bar chart."""
  env, fn, settings = replay_setup(workdir_lib.paths(workdir, dirs), render=False, **kw)
  space_is_tip = settings["action_space"] == "tip"
  rows, t0 = [], time.perf_counter()
  for p in perturbations:
    if p.joint_noise and space_is_tip:
      rows.append({"perturbation": p.name, **dataclasses.asdict(p), "success": {},
                   "note": "joint noise does not apply to tip-space actions"})
      continue
    pfn = with_perturbation(fn, p)
    success, breakdown = {}, {}
    for i, name in enumerate(splits):
      out = _run(pfn, env, name, episodes, batch_size, rollout_lib.split_seed(seed, name, i))
      success[name] = float(out.success.mean())
      if out.progress.shape[1]:
        breakdown[name] = progress_rates(out.progress, env.PROGRESS_STAGES)
    rows.append({"perturbation": p.name, **dataclasses.asdict(p), "success": success,
                 "progress": breakdown})
  out_dir = os.path.join(workdir, LADDER_DIR)
  os.makedirs(out_dir, exist_ok=True)
  table = sensitivity_table(rows, splits)
  mean = [np.mean(list(r["success"].values())) if r["success"] else 0.0 for r in rows]
  png = os.path.join(out_dir, "sensitivity.png")
  bar_chart_png([r["perturbation"] for r in rows], mean, png)
  atomic.write_bytes(os.path.join(out_dir, "sensitivity.md"), (
      f"# Replay success (%) under label errors ({episodes} scenes per split)\n\n{table}\n\n"
      f"![replay success per error, mean of the splits, in table order](sensitivity.png)\n"
  ).encode())
  cells = ", ".join(f"{r['perturbation']} {100 * m:.0f}%" for r, m in zip(rows, mean))
  row = {"rows": rows, "table_markdown": table, "png": "sensitivity.png",
         "episodes_per_split": episodes, "seed": seed, "settings": settings,
         "seconds": time.perf_counter() - t0, "backend": jax.default_backend(),
         "line": f"replay under label errors (mean of splits): {cells} (ladder/sensitivity.md)"}
  write_row(workdir, "sensitivity", row)
  return row


# ---- rung c: the inverse dynamics alone ----------------------------------------

def idm_probe(env, idm_apply: Callable, idm_params, goal, keys, *, num_actions: int, execution,
              action_offset: int, oracle_action: Callable):
  """The IDM's outputs on the oracle's video of fresh scenes; pure.

  Returns (predicted targets float[B, N, dim] from the frame pairs (x_{k s},
  x_{(k+1) s}), the demo actions they should match float[B, N, 7] (control step
  k s + action_offset, see `label_steps`)).
  """
  stride = int(execution.frame_stride)
  ref = rollout_lib.oracle_episodes(env, goal, keys, num_steps=num_actions * stride,
                                    frame_stride=stride, oracle_action=oracle_action)
  video = to_float(ref.frames)
  pred = policy_lib.infer_actions(idm_apply, idm_params, video[:, 0], video[:, 1:])
  return pred, demo_labels(ref.controls, stride, action_offset, num_actions)


def label_steps(num_actions: int, frame_stride: int, action_offset: int) -> np.ndarray:
  """int[N]: the control step of each plan-level label (k * stride + offset)."""
  return np.arange(num_actions) * frame_stride + action_offset


def idm_metrics(pred: np.ndarray, demo: np.ndarray, steps: np.ndarray, space) -> dict:
  """Tip error (cm) overall and per oracle phase; suction accuracy overall and on switches.

  pred float[B, N, dim] decoded targets, demo float[B, N, 7], steps int[N]
  (the labels' control steps, for `oracle.phase_at`). A switch frame is a label
  whose suction differs from the previous label's of the same episode.
  """
  err = np.asarray(actions_lib.tip_error_cm(jnp.asarray(pred), jnp.asarray(demo), space))
  correct = np.asarray(actions_lib.suction_correct(jnp.asarray(pred), jnp.asarray(demo)))
  switch = np.asarray(actions_lib.suction_switches(jnp.asarray(demo[..., 6])))
  phase = np.asarray(oracle.phase_at(jnp.asarray(steps))[0])
  beyond = np.asarray(steps) >= oracle.SCHEDULE_LENGTH   # the oracle's no-op padding
  per_phase = {}
  for i, (name, *_rest) in enumerate(oracle.PHASES):
    sel = (phase == i) & ~beyond
    if sel.any():
      per_phase[name] = {"tip_error_cm": float(err[:, sel].mean()), "labels": int(sel.sum() * len(err))}
  if beyond.any():
    per_phase["after_schedule"] = {"tip_error_cm": float(err[:, beyond].mean()),
                                   "labels": int(beyond.sum() * len(err))}
  return {"tip_error_cm": float(err.mean()), "tip_error_cm_median": float(np.median(err)),
          "per_phase": per_phase, "suction_accuracy": float(correct.mean()),
          "suction_switch_accuracy": float(correct[switch].mean()) if switch.any() else None,
          "suction_switches": int(switch.sum())}


def rung_idm(workdir: str, *, episodes: int = 256, batch_size: int = 64, seed: int = 0,
             splits=("seen", "novel"), dirs=None, idm_oracle_episodes: Optional[int] = None) -> dict:
  """Rung c: tip error per phase and suction accuracy on fresh scenes, plus idm_oracle success."""
  paths, env = _workdir_env(workdir, dirs)
  idm = load_trained(paths[workdir_lib.IDM],
                     frame_shape=(env.config.height, env.config.width, 3))
  if idm.config.kind != "idm":
    raise ValueError(f"{paths[workdir_lib.IDM]} is a {idm.config.kind!r} run; expected an inverse "
                     "dynamics run")
  space = actions_lib.space_of_config(idm.config)
  execution = agent_lib.idm_execution(idm)
  n = policies.default_num_actions(env, execution.frame_stride)
  offset = int(idm.config.idm.action_offset)
  idm_apply = rollout_lib.idm_pair_apply(idm.model, execution.action_space)
  fn = rollout_lib.BoundJit(jax.jit(lambda p, goal, keys: idm_probe(
      env, idm_apply, p, goal, keys, num_actions=n, execution=execution, action_offset=offset,
      oracle_action=env.oracle_action)), (idm.params,))
  t0, per_split = time.perf_counter(), {}
  for i, name in enumerate(splits):
    pred, demo = _run(fn, env, name, episodes, batch_size, rollout_lib.split_seed(seed, name, i))
    per_split[name] = idm_metrics(pred, demo, label_steps(n, execution.frame_stride, offset),
                                  space)
  ev = policies.evaluate_workdir(
      workdir, policy="idm_oracle", episodes=idm_oracle_episodes or episodes,
      batch_size=batch_size, seed=seed, splits=tuple(splits), max_videos=0, dirs=dirs,
      out_dir=os.path.join(workdir, LADDER_DIR, "idm_oracle"))
  success = {s: ev["table"][s]["all"]["mean"] / 100.0 if "all" in ev["table"].get(s, {}) else None
             for s in splits}
  cells = ", ".join(f"{s} {m['tip_error_cm']:.2f} cm / switch suction "
                    f"{_pct(m['suction_switch_accuracy'])} / idm_oracle {_pct(success[s])}"
                    for s, m in per_split.items())
  row = {"metrics": per_split, "idm_oracle_success": success, "action_space": space.name,
         "episodes_per_split": episodes, "seed": seed, "idm_step": idm.step,
         "seconds": time.perf_counter() - t0, "backend": jax.default_backend(),
         "line": f"IDM alone (fresh scenes): tip error {cells}"}
  write_row(workdir, "idm", row)
  return row


def _pct(x):
  return "n/a" if x is None else f"{100 * x:.1f}%"


# ---- rung d: the planner alone ----------------------------------------------------

def plan_quality(plans: np.ndarray, oracle_video: np.ndarray, x0: np.ndarray,
                 block_mask: np.ndarray, threshold: int = CHANGE_THRESHOLD) -> dict:
  """Plan-quality figures of uint8 plans [B, T, H, W, 3] against the oracle's video.

  Args:
    plans: the sampled plans (frame i at control step (i + 1) * stride).
    oracle_video: the oracle's frames at the same times, uint8[B, T, H, W, 3].
    x0: the first frames, uint8[B, H, W, 3].
    block_mask: bool[B, H, W], the pixels of the oracle's block in x0.
    threshold: a pixel changes when some channel differs by more than this.

  Returns: "psnr_changed" (dB, over the pixels where the oracle's video differs
  from x0 in some frame, pooled per episode then averaged), "psnr_all" (every
  pixel), "changed_fraction" (of pixels), and "goal_block_moved" (fraction of
  plans whose last frame differs from x0 on more than half of the block's pixels).
  """
  plans, ref = np.asarray(plans, np.float32), np.asarray(oracle_video, np.float32)
  x0f = np.asarray(x0, np.float32)
  if plans.shape != ref.shape or plans.shape[0] != x0f.shape[0]:
    raise ValueError(f"plans {plans.shape}, oracle video {ref.shape}, x0 {x0f.shape}: expected "
                     "[B, T, H, W, 3] twice and [B, H, W, 3]")
  changed = (np.abs(ref - x0f[:, None]).max(-1) > threshold).any(1)        # [B, H, W]
  se = np.square(plans - ref).mean(-1)                                        # [B, T, H, W]

  def psnr(mse):
    return float(np.mean(10 * np.log10(255.0 ** 2 / np.maximum(mse, 1e-10))))

  m = changed[:, None].astype(np.float32)
  mse_changed = (se * m).sum((1, 2, 3)) / np.maximum(m.sum((1, 2, 3)) * plans.shape[1], 1)
  has = changed.any((1, 2))
  moved_px = np.abs(plans[:, -1] - x0f).max(-1) > threshold                 # [B, H, W]
  mask = np.asarray(block_mask, bool)
  frac = (moved_px & mask).sum((1, 2)) / np.maximum(mask.sum((1, 2)), 1)
  return {"psnr_changed": psnr(mse_changed[has]) if has.any() else None,
          "psnr_all": psnr(se.mean((1, 2, 3))), "changed_fraction": float(changed.mean()),
          "goal_block_moved": float(np.mean((frac > 0.5) & (mask.sum((1, 2)) > 0)))}


def block_pixels(env, states) -> jax.Array:
  """bool[B, H, W]: the pixels of the oracle's block (`state.task.pick_block`) in the render."""
  seg = jax.vmap(lambda s: env.render_output(s).seg)(states)
  geoms = jnp.asarray(env.scene.block_geom, jnp.int32)
  if hasattr(states.task, "pick_block"):
    gid = geoms[states.task.pick_block]
    return seg == gid[:, None, None]
  return jnp.isin(seg, geoms)   # any block, where the env names no picked block


def planner_probe(env, agent, params, goal, keys, text, tsr_text, *, oracle_action: Callable):
  """(plans uint8[B, T, H, W, 3], oracle video at the plan times, x0, block mask); pure."""
  stride = agent.planner.frame_stride
  horizon = agent.planner.horizon
  ref = rollout_lib.oracle_episodes(env, goal, keys, num_steps=horizon * stride,
                                    frame_stride=stride, oracle_action=oracle_action)
  states = jax.vmap(env.reset)(keys, goal)
  x0 = ref.frames[:, 0]
  r_plan = jax.random.fold_in(keys[0], 1 << 20)   # as rollout.unipi_episodes
  plan = planner_lib.sample_plan(params["coarse"], params.get("tsr"),
                                 to_float(x0), text, r_plan,
                                 models=agent.planner, coarse=agent.coarse, tsr=agent.tsr,
                                 tsr_text=tsr_text)
  return to_uint8(plan), ref.frames[:, 1:], x0, block_pixels(env, states)


def rung_planner(workdir: str, *, episodes: int = 64, batch_size: int = 16, seed: int = 0,
                 splits=("seen", "novel"), dirs=None, coarse_sampling=None, tsr_sampling=None,
                 use_tsr: bool = True) -> dict:
  """Rung d: plan quality against the oracle's video from the same reset."""
  paths, env = _workdir_env(workdir, dirs)
  built = policies.build_unipi(paths, env, policies.Options(
      coarse_sampling=coarse_sampling or planner_lib.SampleConfig(), tsr_sampling=tsr_sampling,
      use_tsr=use_tsr))
  models, agent, encode = built.models, built.agent, built.encode
  params = {"coarse": models["planner"].params,
            "tsr": models["tsr"].params if models["tsr"] else None}
  fn = rollout_lib.BoundJit(jax.jit(lambda p, goal, keys, text, tsr_text: planner_probe(
      env, agent, p, goal, keys, text, tsr_text, oracle_action=env.oracle_action)), (params,))
  t0, per_split = time.perf_counter(), {}
  for i, name in enumerate(splits):
    s = rollout_lib.split_seed(seed, name, i)
    goals = rollout_lib.draw_goals(env, name, episodes, s)
    plans, ref, x0, mask = rollout_lib.run_batches(fn, goals, batch_size, s, encode)
    per_split[name] = plan_quality(plans, ref, x0, mask)
  cells = ", ".join(f"{s} PSNR(changed) {_db(m['psnr_changed'])}, block moves "
                    f"{100 * m['goal_block_moved']:.0f}%" for s, m in per_split.items())
  row = {"metrics": per_split, "episodes_per_split": episodes, "seed": seed,
         "coarse_sampling": str(agent.coarse), "tsr_sampling": str(agent.tsr) if use_tsr else None,
         "train_steps": {k: m.step for k, m in models.items() if m},
         "seconds": time.perf_counter() - t0, "backend": jax.default_backend(),
         "line": f"planner alone vs the oracle's video: {cells}"}
  write_row(workdir, "planner", row)
  return row


def _db(x):
  return "n/a" if x is None else f"{x:.1f} dB"


# ---- rung e: does the plan follow the instruction? ---------------------------------

def check_choice(env) -> None:
  """ValueError unless the env names the alternatives its instructions choose among."""
  if not (hasattr(env, "choice_goals") and hasattr(env, "plan_choice")):
    raise ValueError(f"{type(env).__name__} names no alternatives its instructions choose among "
                     "(env.choice_goals and env.plan_choice): the choice rung has nothing to "
                     "measure; leave it out of --rungs")


def choice_probe(env, agent, params, goal, keys, alt_text, alt_tsr_text, label_steps):
  """int32[K, B]: the alternative each plan visits, planning every scene once per
  alternative instruction (row k of `env.choice_goals`) from the same first frame with
  the same noise; pure.

  Args:
    goal: int32[B, G], the scenes' own goals (the scene is `env.reset(key, goal)`).
    keys: [B] episode keys.
    alt_text, alt_tsr_text: the alternative instructions' tokens, leading dims [K, B].
    label_steps: host int[T], the control step each plan action labels.
  """
  states = jax.vmap(env.reset)(keys, goal)
  x0 = to_float(jax.vmap(env.render)(states))
  r_plan = jax.random.fold_in(keys[0], 1 << 20)   # as rollout.unipi_episodes

  def one(text, tsr_text):
    plan = planner_lib.sample_plan(params["coarse"], params.get("tsr"), x0, text, r_plan,
                                   models=agent.planner, coarse=agent.coarse, tsr=agent.tsr,
                                   tsr_text=tsr_text)
    acts = policy_lib.infer_actions(agent.idm_apply, params["idm"], x0, plan)
    tips = actions_lib.target_tip(acts, agent.execution.space)
    return jax.vmap(lambda st, t: env.plan_choice(st, t, label_steps))(states, tips)

  return jax.lax.map(lambda tt: one(*tt), (alt_text, alt_tsr_text))


def choice_metrics(chosen, valid, own, seen_instruction) -> dict:
  """Instruction-following rates from bool/int arrays [B, K] (host).

  chosen: the alternative each plan visited; valid: the alternative is a goal of the
  language; own: int[B], the row of each scene's own instruction; seen_instruction:
  the alternative's instruction is in the training split. Rates: "own" (the scene's own
  instruction's plan visits its alternative), "all" (over the valid alternatives),
  "seen_instructions" / "unseen_instructions" (the same, by split; None without any),
  "ignores_text" (scenes whose valid plans all visit one alternative, of those with two
  or more valid), "chance" (1 / K) and the counts.
  """
  chosen, valid = np.asarray(chosen), np.asarray(valid, bool)
  seen = np.asarray(seen_instruction, bool)
  b, k = chosen.shape
  if valid.shape != (b, k) or seen.shape != (b, k) or np.shape(own) != (b,):
    raise ValueError(f"chosen {chosen.shape}, valid {valid.shape}, seen {seen.shape}, own "
                     f"{np.shape(own)}: expected [B, K] three times and [B]")
  hit = chosen == np.arange(k)[None]
  rate = lambda m: float(hit[m].mean()) if m.any() else None
  multi = valid.sum(1) >= 2
  same = np.array([len(set(chosen[i][valid[i]].tolist())) == 1 for i in range(b)])
  return {"own": float(hit[np.arange(b), np.asarray(own)].mean()), "all": rate(valid),
          "seen_instructions": rate(valid & seen), "unseen_instructions": rate(valid & ~seen),
          "ignores_text": float(same[multi].mean()) if multi.any() else None,
          "chance": 1.0 / k, "scenes": int(b), "plans": int(valid.sum()),
          "unseen_plans": int((valid & ~seen).sum())}


def outcome_by_choice(followed, progress, stages: Sequence[str]) -> dict:
  """Episodes split by whether their executed plan visited the alternative their instruction
  names (bool[N] `followed`), with the count reaching each progress stage (bool[N, S]); host."""
  followed, progress = np.asarray(followed, bool), np.asarray(progress, bool)
  if progress.shape != (len(followed), len(stages)):
    raise ValueError(f"progress has shape {progress.shape}; expected [{len(followed)}, "
                     f"{len(stages)}] for stages {tuple(stages)}")
  return {key: {"episodes": int(m.sum()),
                **{st: int(progress[m, j].sum()) for j, st in enumerate(stages)}}
          for key, m in (("followed", followed), ("not_followed", ~followed))}


def executed_choices(env, agent, idm_params, goal, keys, x0, plan, label_steps):
  """int32[B]: the alternative each executed episode's first plan (uint8 [B, T, H, W, 3],
  first frame x0) visits; pure."""
  states = jax.vmap(env.reset)(keys, goal)
  acts = policy_lib.infer_actions(agent.idm_apply, idm_params, to_float(x0), to_float(plan))
  tips = actions_lib.target_tip(acts, agent.execution.space)
  return jax.vmap(lambda st, t: env.plan_choice(st, t, label_steps))(states, tips)


def rung_choice(workdir: str, *, episodes: int = 64, batch_size: int = 16, seed: int = 0,
                splits=("seen", "novel"), dirs=None, coarse_sampling=None, tsr_sampling=None,
                execution=None, execute: bool = True) -> dict:
  """Rung e: whether the plans follow the instruction (`choice_probe`, `choice_metrics`).

  With `execute`, the evaluation's own episodes of the same scenes are also run
  (open loop, `execution`): each is classified by whether its plan visited the named
  alternative, with the progress stages each class reached (`outcome_by_choice`), so
  that the planner's losses and the executor's are told apart.
  """
  paths, env = _workdir_env(workdir, dirs)
  check_choice(env)
  built = policies.build_unipi(paths, env, policies.Options(
      coarse_sampling=coarse_sampling or planner_lib.SampleConfig(), tsr_sampling=tsr_sampling,
      execution=execution or policy_lib.ExecutionConfig()))
  models, agent, encode = built.models, built.agent, built.encode
  params = {"coarse": models["planner"].params, "tsr": models["tsr"].params,
            "idm": models["idm"].params}
  if execute and agent.execution.replan_every < policies.default_num_actions(
      env, agent.execution.frame_stride):
    raise ValueError(f"execution.replan_every={agent.execution.replan_every}: the choice rung "
                     "classifies each episode by its one plan; execute open loop")
  n = policies.default_num_actions(env, agent.execution.frame_stride)
  steps = label_steps(min(n, agent.planner.horizon), agent.execution.frame_stride,
                      int(models["idm"].config.idm.action_offset))
  alternatives = jax.jit(lambda goal, keys: jax.vmap(env.choice_goals)(
      jax.vmap(env.reset)(keys, goal), goal))
  probe = jax.jit(lambda p, goal, keys, text, tsr_text: choice_probe(
      env, agent, p, goal, keys, text, tsr_text, steps))
  visited = jax.jit(lambda p, goal, keys, x0, plan: executed_choices(
      env, agent, p, goal, keys, x0, plan, steps))
  train_split = {tuple(g) for g in env.goal_table("seen").tolist()} if "seen" in splits else None
  t0, per_split = time.perf_counter(), {}
  for i, name in enumerate(splits):
    s = rollout_lib.split_seed(seed, name, i)
    goals = rollout_lib.draw_goals(env, name, episodes, s)
    parts = []
    for j in range(0, episodes, batch_size):
      g = goals[j:j + batch_size]
      g = np.concatenate([g, np.repeat(g[-1:], batch_size - len(g), 0)])
      keys = rollout_lib.episode_keys(s, np.arange(j, j + batch_size))
      alt, valid = jax.device_get(alternatives(jnp.asarray(g), keys))        # [B, K, G], [B, K]
      k = alt.shape[1]
      rows = np.where(valid[..., None], alt, g[:, None]).transpose(1, 0, 2)  # [K, B, G]
      enc = encode(rows.reshape(-1, rows.shape[-1]))
      shaped = jax.tree.map(lambda a, k=k: jnp.asarray(a).reshape((k, batch_size) + a.shape[1:]),
                            enc)
      chosen = np.asarray(probe(params, jnp.asarray(g), keys, shaped["text"], shaped["tsr_text"]))
      own = np.array([int(np.flatnonzero((alt[b] == g[b]).all(1))[0]) for b in range(len(g))])
      seen = np.array([[tuple(r) in train_split if train_split is not None else False
                        for r in alt[b].tolist()] for b in range(len(g))])
      parts.append((chosen.T, valid, own, seen))
    keep = lambda a, parts=parts: np.concatenate([p[a] for p in parts])[:episodes]
    per_split[name] = choice_metrics(keep(0), keep(1), keep(2), keep(3))
    if execute:
      out = rollout_lib.run_batches(built.episode_fn, goals, batch_size, s, encode)
      own_visit = np.concatenate([np.asarray(visited(
          params["idm"], jnp.asarray(out.goal[j:j + batch_size]),
          rollout_lib.episode_keys(s, np.arange(j, j + len(out.goal[j:j + batch_size]))),
          jnp.asarray(out.frames[j:j + batch_size, 0]), jnp.asarray(out.plans[j:j + batch_size, 0])))
          for j in range(0, episodes, batch_size)])
      followed = own_visit == keep(2)
      per_split[name]["executed"] = {
          "own_followed": float(followed.mean()), "success": float(np.mean(out.success)),
          **outcome_by_choice(followed, out.progress, env.PROGRESS_STAGES)}
  def cell(s, m):
    text = (f"{s} own {_pct(m['own'])} / all {_pct(m['all'])} (chance {_pct(m['chance'])}; "
            f"unseen instructions {_pct(m['unseen_instructions'])})")
    if "executed" in m:
      e = m["executed"]
      text += (f", executed: solved {e['followed'].get('success', 0)}/{e['followed']['episodes']}"
               f" that followed, {e['not_followed'].get('success', 0)}/"
               f"{e['not_followed']['episodes']} that did not")
    return text
  cells = ", ".join(cell(s, m) for s, m in per_split.items())
  row = {"metrics": per_split, "choice": getattr(env, "CHOICE", "alternative"),
         "episodes_per_split": episodes, "seed": seed, "coarse_sampling": str(agent.coarse),
         "tsr_sampling": str(agent.tsr), "train_steps": {k: m.step for k, m in models.items() if m},
         "seconds": time.perf_counter() - t0, "backend": jax.default_backend(),
         "line": f"plans visit the {getattr(env, 'CHOICE', 'alternative')} the instruction "
                 f"names: {cells}"}
  write_row(workdir, "choice", row)
  return row


def run_ladder(workdir: str, rungs=RUNGS, *, episodes: int = 256, batch_size: int = 64,
               seed: int = 0, splits=("seen", "novel"), planner_episodes: Optional[int] = None,
               dirs=None, coarse_sampling=None, tsr_sampling=None, execution=None) -> dict:
  """Runs the named rungs on `workdir`; returns {rung: row}. Unknown rungs: ValueError first.
  `execution` (an ExecutionConfig) is the executor of the choice rung's episodes."""
  rungs = check_rungs(rungs)
  if episodes < 1 or batch_size < 1:
    raise ValueError(f"episodes={episodes}, batch_size={batch_size}; expected >= 1 each")
  splits = tuple(splits)
  if "choice" in rungs:   # before any rung runs
    check_choice(_workdir_env(workdir, dirs)[1])
  out = {}
  for rung in rungs:
    common = dict(batch_size=batch_size, seed=seed, splits=splits, dirs=dirs)
    if rung == "replay":
      out[rung] = rung_replay(workdir, episodes=episodes, **common)
    elif rung == "sensitivity":
      out[rung] = rung_sensitivity(workdir, episodes=episodes, **common)
    elif rung == "idm":
      out[rung] = rung_idm(workdir, episodes=episodes, **common)
    elif rung == "choice":
      out[rung] = rung_choice(workdir, episodes=planner_episodes or episodes,
                              coarse_sampling=coarse_sampling, tsr_sampling=tsr_sampling,
                              execution=execution, **common)
    else:
      out[rung] = rung_planner(workdir, episodes=planner_episodes or episodes,
                               coarse_sampling=coarse_sampling, tsr_sampling=tsr_sampling,
                               **common)
    print(f"[ladder] {rung}: {out[rung]['line']}", flush=True)
  return out
