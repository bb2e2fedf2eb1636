"""The diagnostic ladder: replay of the demo labels, its sensitivity, the IDM alone, the planner
alone, whether plans follow the instruction, the failure breakdown; unknown rungs and policies fail before any compile.

The environment is the one of tests/eval/test_oracle_harness.py (24x32, 3 blocks, 2 bowls);
the workdir holds only its data manifest (and, for the IDM rung, an untrained IDM run): the
fixtures `env`, `workdir` and `idm_run` of tests/eval/conftest.py.
Times on a shared 2-core CPU (compiles included): replay of 32 scenes ~200 s, two
sensitivity rows ~170 s, the IDM rung ~290 s, the planner probe ~140 s (marked slow).
"""
import json
import os

import imageio.v2 as imageio
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from unipi_jax.data import generate
from unipi_jax.envs import robot
from unipi_jax.envs.tasks.paint_place import oracle
from unipi_jax.eval import harness, ladder, metrics, policies
from unipi_jax.eval import replay as replay_lib
from unipi_jax.planning import actions as actions_lib

SCENES = 32            # the replay runs all of them in one jitted batch
REPLAY_FLOOR = 0.9     # success of the replayed demo labels on SCENES fresh scenes


def test_unknown_rung_or_policy_is_a_value_error_before_any_compile(workdir):
  with pytest.raises(ValueError, match=r"unknown \['idm_only'\].*replay"):
    ladder.check_rungs("replay,idm_only")
  with pytest.raises(ValueError, match="non-empty"):
    ladder.check_rungs("")
  from experiments import ladder as ladder_cli
  with pytest.raises(ValueError, match="bogus"):
    ladder_cli.main(["--workdir", workdir, "--rungs", "bogus"])
  with pytest.raises(ValueError, match="policy='replays'.*replay"):
    policies.evaluate_workdir(workdir, policy="replays")
  assert ladder.check_rungs("replay,sensitivity") == ("replay", "sensitivity")


def test_perturbed_labels_move_the_tip_by_the_bias_and_the_joints_by_the_noise():
  rot = robot.top_down_rot(jnp.float32(oracle.TOOL_YAW))
  home = jnp.asarray(robot.HOME_Q, jnp.float32)
  # two top-down poses over the table, solved like the oracle's
  tips = jnp.asarray([[0.45, 0.05, 0.08], [0.55, -0.10, 0.12]], jnp.float32)
  q = jax.vmap(lambda t: robot.ik(t, rot, home, iterations=40))(tips)
  labels = jnp.concatenate([q, jnp.asarray([[1.0], [0.0]])], -1)[None].repeat(3, 0)  # [3, 2, 7]
  keys = jax.vmap(lambda i: jax.random.fold_in(jax.random.key(0), i))(jnp.arange(3))
  space = actions_lib.get_space("joints_raw")
  fn = jax.jit(lambda l, n, b: replay_lib.perturb_labels(l, keys, n, b, space))
  same = fn(labels, 0.0, 0.0)
  np.testing.assert_array_equal(same, labels)
  biased = fn(labels, 0.0, 0.01)
  tip_of = lambda x: np.asarray(actions_lib.tip_of_joints(x[..., :6]))
  np.testing.assert_allclose(tip_of(biased) - tip_of(labels),
                             np.broadcast_to([0.0, 0.0, 0.01], (3, 2, 3)), atol=5e-4)
  np.testing.assert_array_equal(biased[..., 6], labels[..., 6])   # suction untouched
  noisy = np.asarray(fn(labels, 0.02, 0.0)) - np.asarray(labels)
  assert np.all(noisy[..., 6] == 0)
  assert 0.01 < noisy[..., :6].std() < 0.03 and abs(noisy[..., :6].mean()) < 0.015
  # tip actions: the bias is added to z
  tip = jnp.asarray([[[0.5, 0.0, 0.1, 1.0]]])
  out = replay_lib.perturb_labels(tip, keys[:1], 0.0, 0.005, actions_lib.get_space("tip"))
  np.testing.assert_allclose(out, [[[0.5, 0.0, 0.105, 1.0]]], atol=1e-7)
  with pytest.raises(ValueError, match="joint noise needs a joint action space"):
    replay_lib.perturb_labels(tip, keys[:1], 0.01, 0.0, actions_lib.get_space("tip"))


@pytest.fixture(scope="module")
def replay(workdir):
  return ladder.rung_replay(workdir, episodes=SCENES, batch_size=SCENES, splits=("seen",), seed=3)


@pytest.mark.slow
def test_replay_of_the_demo_labels_solves_the_scenes(workdir, replay, env):
  with open(os.path.join(workdir, "ladder", "replay.json")) as f:
    row = json.load(f)
  assert row["episodes_per_split"] == SCENES and row["settings"]["action_offset"] == 3
  assert row["settings"]["frame_stride"] == 4 and row["settings"]["plan_actions"] == 20
  assert row["success"]["seen"] >= REPLAY_FLOOR, row["success"]
  stages = env.PROGRESS_STAGES
  flags = row["progress"]["seen"]
  assert list(flags) == list(stages)
  assert flags["success"] >= row["success"]["seen"]   # held at some step >= held at the end
  assert flags["grasped"] >= flags["placed"] >= flags["success"] - 1e-9
  assert ladder.report_lines(workdir)[0].startswith("- replay: perfect-label replay success")


@pytest.mark.slow
def test_sensitivity_table_and_png(workdir, replay):
  # two of the six default errors (each is a full replay on the CPU); the program is the
  # replay's (cached: the errors are array arguments)
  ps = (replay_lib.Perturbation(tip_bias_z=0.01), replay_lib.Perturbation(joint_noise=0.02))
  row = ladder.rung_sensitivity(workdir, episodes=SCENES, batch_size=SCENES, splits=("seen",),
                                seed=3, perturbations=ps)
  rows = row["rows"]
  assert [r["perturbation"] for r in rows] == ["tip +10 mm (z)", "joint noise σ 0.02 rad"]
  assert list(rows[1]["progress"]["seen"]) == ["grasped", "dipped", "painted", "regrasped",
                                               "placed", "success"]
  # the flags accumulate: the goal held at some step at least as often as at the end
  assert rows[1]["progress"]["seen"]["success"] >= rows[1]["success"]["seen"]
  md = open(os.path.join(workdir, "ladder", "sensitivity.md")).read()
  assert "| tip +10 mm (z) |" in md and "sensitivity.png" in md
  img = imageio.imread(os.path.join(workdir, "ladder", "sensitivity.png"))
  assert img.shape == (224, 12 + 2 * 40, 3)
  # bar heights encode the rates: count the coloured pixels of each bar's column
  for i, r in enumerate(rows):
    col = img[12:212, 12 + i * 40 + 14]
    filled = int(np.sum(np.any(col != 255, -1) & np.any(col != 200, -1))) - 1   # less the axis
    assert abs(filled - r["success"]["seen"] * 199) <= 1, (i, filled)


def test_bar_chart_heights_by_hand(tmp_path):
  img = ladder.bar_chart_png(["none", "tip +5 mm", "joint noise"], [1.0, 0.5, 0.0],
                             str(tmp_path / "c.png"), height=101, bar=4, gap=2)
  assert img.shape == (105, 2 + 3 * 6, 3)
  bar = lambda i: img[2:103, 2 + i * 6 + 1]
  # a bar of value v is round(v * 100) px tall above the black axis row (the 101st)
  assert (bar(0) == (110, 110, 110)).all(-1).sum() == 100   # full height, grey
  assert (bar(1) == (40, 100, 200)).all(-1).sum() == 50     # half, blue
  assert (bar(2) == (230, 130, 30)).all(-1).sum() == 0      # nothing above the axis
  assert (bar(2)[-1] == 0).all()
  np.testing.assert_array_equal(imageio.imread(str(tmp_path / "c.png")), img)


def test_idm_metrics_by_hand():
  """Tip space: prediction = label tip + 1 cm in x (every frame); suction wrong on one of the
  two switch frames, right everywhere else."""
  rng = np.random.default_rng(0)
  n = 20
  q = np.asarray(robot.HOME_Q, np.float32) + 0.1 * rng.standard_normal((2, n, 6)).astype(np.float32)
  suction = np.zeros((2, n, 1), np.float32)
  suction[:, 4:9] = 1.0                       # on at label 4, off at label 9: 2 switches each
  demo = np.concatenate([q, suction], -1)
  tip = np.asarray(actions_lib.tip_of_joints(jnp.asarray(q)))
  pred = np.concatenate([tip + [0.01, 0.0, 0.0], suction], -1)
  pred[0, 4, 3] = 0.0                         # episode 0 misses the grasp switch
  steps = ladder.label_steps(n, 4, 3)
  m = ladder.idm_metrics(pred, demo, steps, actions_lib.get_space("tip"))
  assert m["tip_error_cm"] == pytest.approx(1.0, abs=1e-3)
  assert m["suction_switches"] == 4 and m["suction_switch_accuracy"] == pytest.approx(0.75)
  assert m["suction_accuracy"] == pytest.approx(1 - 1 / 40)
  # labels at steps 3, 7, ..., 79; the first phase (approach) covers steps [0, its duration)
  assert m["per_phase"]["approach"]["labels"] == 2 * int(np.sum(steps < oracle.PHASES[0][1]))
  assert m["per_phase"]["after_schedule"]["labels"] == 2 * int(np.sum(steps >= oracle.SCHEDULE_LENGTH))
  assert sum(p["labels"] for p in m["per_phase"].values()) == 2 * n


def test_plan_quality_by_hand():
  b, t, h, w = 2, 3, 4, 5
  x0 = np.full((b, h, w, 3), 100, np.uint8)
  ref = np.repeat(x0[:, None], t, 1).copy()
  ref[:, :, 0, :2] = 200                   # the oracle's video changes 2 pixels (10%)
  plans = ref.copy()
  plans[0, :, 0, :2] = 190                 # episode 0: off by 10 levels on them
  plans[1, :, 3, 4] = 0                    # episode 1: exact on them, wrong elsewhere
  mask = np.zeros((b, h, w), bool)
  mask[:, 0, :2] = True                    # the block sits on the changing pixels
  q = ladder.plan_quality(plans, ref, x0, mask)
  assert q["changed_fraction"] == pytest.approx(0.1)
  psnr0 = 10 * np.log10(255 ** 2 / 100.0)
  psnr1 = 10 * np.log10(255 ** 2 / 1e-10)
  assert q["psnr_changed"] == pytest.approx((psnr0 + psnr1) / 2)
  assert q["goal_block_moved"] == 1.0      # both plans' last frames changed the block's pixels
  q = ladder.plan_quality(np.repeat(x0[:, None], t, 1), ref, x0, mask)
  assert q["goal_block_moved"] == 0.0
  with pytest.raises(ValueError, match="expected"):
    ladder.plan_quality(plans[:, :2], ref, x0, mask)


def test_progress_breakdown_table():
  flags = {"seen": np.array([[1, 1, 0], [1, 0, 0], [0, 0, 0], [1, 1, 1]], bool)}
  b = metrics.progress_breakdown(flags, ("grasped", "painted", "success"))
  assert b["seen"]["grasped"].mean == 75.0 and b["seen"]["painted"].mean == 50.0
  assert b["seen"]["success"].mean == 25.0
  md = metrics.breakdown_markdown(b)
  assert "| split | grasped | painted | success |" in md and "| seen | 75.0 | 50.0 | 25.0 |" in md
  assert metrics.breakdown_json(b)["seen"]["painted"]["successes"] == 2
  with pytest.raises(ValueError, match="progress shape"):
    metrics.progress_breakdown(flags, ("grasped",))


@pytest.mark.slow
def test_idm_rung_on_an_untrained_run(workdir, idm_run):
  row = ladder.rung_idm(workdir, episodes=4, batch_size=4, splits=("seen",), seed=3)
  m = row["metrics"]["seen"]
  # 4 scenes x 20 labels, every label in exactly one phase (or after the schedule)
  assert sum(p["labels"] for p in m["per_phase"].values()) == 4 * 20
  assert set(m["per_phase"]) <= set(n for n, *_ in oracle.PHASES) | {"after_schedule"}
  assert m["tip_error_cm"] > 0 and np.isfinite(m["tip_error_cm"])
  assert m["suction_switches"] == 4 * 4      # grasp, paint release, regrasp, release per scene
  assert 0.0 <= m["suction_switch_accuracy"] <= 1.0
  assert 0.0 <= row["idm_oracle_success"]["seen"] <= 1.0
  with open(os.path.join(workdir, "ladder", "idm.json")) as f:
    assert json.load(f)["line"].startswith("IDM alone")
  with open(os.path.join(workdir, "ladder", "idm_oracle", harness.RESULTS_FILE)) as f:
    res = json.load(f)
  assert list(res["progress"]["seen"]) == list(generate.make_env(
      "paint_place", "seen", (24, 32), num_blocks=3, num_bowls=2).PROGRESS_STAGES)


@pytest.mark.slow
def test_planner_probe_with_a_frozen_stand_in(env):
  """A planner that predicts x0 for every frame (x0-prediction, no guidance): its plans never
  move the oracle's block, the block's pixels are found in the segmentation, and the plan
  matches the oracle's video only where the oracle's video does not change."""
  from unipi_jax import diffusion
  from unipi_jax.eval import rollout
  from unipi_jax.planning import ExecutionConfig, PlannerModels, SampleConfig
  frozen = lambda params, z, logsnr, cond: jnp.broadcast_to(cond["first_frame"][:, None], z.shape)
  models = PlannerModels(coarse_apply=frozen, tsr_apply=None, schedule=diffusion.cosine_schedule(),
                         coarse_frames=20, fine_frames=20, frame_stride=4, prediction="x0")
  agent = rollout.UniPiAgent(planner=models, idm_apply=None, coarse=SampleConfig(0.0, "ddim", 1),
                             tsr=SampleConfig(0.0, "ddim", 1), execution=ExecutionConfig())
  b = 4
  goals = rollout.draw_goals(env, "seen", b, seed=3)
  text = {"text_ids": jnp.ones((b, 3), jnp.int32), "text_mask": jnp.ones((b, 3), bool)}
  fn = jax.jit(lambda goal, keys: ladder.planner_probe(
      env, agent, {"coarse": {}}, goal, keys, text, text,
      oracle_action=lambda st: oracle.oracle_action(env, st)))
  plans, ref, x0, mask = jax.device_get(fn(jnp.asarray(goals),
                                           rollout.episode_keys(3, np.arange(b))))
  assert plans.shape == ref.shape == (b, 20, 24, 32, 3)
  assert np.abs(plans.astype(int) - x0[:, None]).max() <= 1       # the frozen plan is x0
  assert (mask.sum((1, 2)) >= 4).all()                             # the block is visible
  q = ladder.plan_quality(plans, ref, x0, mask)
  assert q["goal_block_moved"] == 0.0 and 0 < q["changed_fraction"] < 0.5
  assert q["psnr_all"] > q["psnr_changed"]


def test_choice_metrics_by_hand():
  chosen = [[0, 0, 0], [0, 1, 2], [2, 2, 1]]
  valid = [[True, True, True], [True, True, False], [True, True, True]]
  seen = [[True, True, False], [True, True, True], [False, True, True]]
  m = ladder.choice_metrics(chosen, valid, [0, 1, 1], seen)
  assert m["own"] == pytest.approx(2 / 3)                 # scenes 0 and 1 follow their own
  assert m["all"] == pytest.approx(3 / 8)                 # 3 of the 8 valid plans
  assert m["seen_instructions"] == pytest.approx(3 / 6)
  assert m["unseen_instructions"] == 0.0                  # scene 0's k=2, scene 2's k=0
  assert m["ignores_text"] == pytest.approx(1 / 3)        # scene 0 visits bowl 0 whatever it reads
  assert (m["chance"], m["plans"], m["unseen_plans"], m["scenes"]) == (pytest.approx(1 / 3), 8, 2, 3)
  with pytest.raises(ValueError, match="expected"):
    ladder.choice_metrics(chosen, valid, [0, 1], seen)


def test_outcome_by_choice_by_hand():
  stages = ("grasped", "dipped", "success")
  progress = [[1, 1, 1], [1, 0, 0], [1, 1, 0], [0, 0, 0]]
  out = ladder.outcome_by_choice([True, True, False, False], progress, stages)
  assert out == {"followed": {"episodes": 2, "grasped": 2, "dipped": 1, "success": 1},
                 "not_followed": {"episodes": 2, "grasped": 1, "dipped": 1, "success": 0}}
  with pytest.raises(ValueError, match=r"expected \[4, 2\]"):
    ladder.outcome_by_choice([True] * 4, progress, stages[:2])


def test_choice_rung_needs_an_env_that_names_its_alternatives(env):
  ladder.check_choice(env)   # paint_place: its bowls
  with pytest.raises(ValueError, match="object names no alternatives"):
    ladder.check_choice(object())


@pytest.mark.slow
def test_choice_probe_of_a_planner_that_ignores_the_text(env):
  """A frozen planner (every frame x0) and an IDM stand-in that always reads the same tip
  target: every alternative's plan visits the same bowl, the one nearest to that target."""
  from unipi_jax import diffusion
  from unipi_jax.eval import rollout
  from unipi_jax.planning import ExecutionConfig, PlannerModels, SampleConfig
  frozen = lambda params, z, logsnr, cond: jnp.broadcast_to(cond["first_frame"][:, None], z.shape)
  models = PlannerModels(coarse_apply=frozen, tsr_apply=None, schedule=diffusion.cosine_schedule(),
                         coarse_frames=20, fine_frames=20, frame_stride=4, prediction="x0")
  target = jnp.float32([0.45, 0.1, 0.05, 1.0])
  idm = lambda params, prev, nxt: jnp.broadcast_to(target, (prev.shape[0], 4))
  agent = rollout.UniPiAgent(planner=models, idm_apply=idm, coarse=SampleConfig(0.0, "ddim", 1),
                             tsr=SampleConfig(0.0, "ddim", 1),
                             execution=ExecutionConfig(action_space="tip"))
  b = 3
  goals = rollout.draw_goals(env, "seen", b, seed=5)
  keys = rollout.episode_keys(5, np.arange(b))
  k = env.config.num_bowls
  text = {"text_ids": jnp.ones((k, b, 3), jnp.int32), "text_mask": jnp.ones((k, b, 3), bool)}
  steps = ladder.label_steps(20, 4, 3)
  chosen = np.asarray(jax.jit(lambda g, ks: ladder.choice_probe(
      env, agent, {"coarse": {}, "idm": {}}, g, ks, text, text, steps))(jnp.asarray(goals), keys))
  states = jax.vmap(env.reset)(keys, jnp.asarray(goals))
  bowls = np.asarray(states.data.mocap_pos[:, np.asarray(env.scene.bowl_mocap), :2])
  nearest = np.linalg.norm(bowls - np.float32([0.45, 0.1]), axis=-1).argmin(1)
  assert chosen.shape == (k, b)
  np.testing.assert_array_equal(chosen, np.broadcast_to(nearest, (k, b)))


def test_every_evaluation_writes_the_failure_breakdown(tmp_path):
  """harness.evaluate with a fake policy whose episodes stop at known stages."""
  from unipi_jax.envs import registry
  from unipi_jax.eval import rollout
  stages = ("grasped", "painted", "regrasped", "placed", "success")

  def fake(goal, keys):
    b = goal.shape[0]
    reached = np.arange(b) % 6                       # episode i reaches the first i % 6 stages
    progress = np.arange(5)[None] < reached[:, None]
    return rollout.Rollout(success=progress[:, -1], goal=np.asarray(goal),
                           frames=np.zeros((b, 1, 2, 2, 3), np.uint8),
                           plans=np.zeros((b, 0, 0, 2, 2, 3), np.uint8),
                           controls=np.zeros((b, 4, 7), np.float32), progress=progress)

  env = registry.make("paint_place", height=24, width=32, num_blocks=3, num_bowls=2)
  res = harness.evaluate(fake, env, str(tmp_path), episodes=12, batch_size=6,
                        splits=("seen",), max_videos=0, bootstrap=0, stages=stages)
  got = {k: v["mean"] for k, v in res["progress"]["seen"].items()}
  # 12 episodes reach 0..5, 0..5 stages: stage k is reached by those with i % 6 > k
  assert got == pytest.approx({s: 100 * (5 - k) / 6 for k, s in enumerate(stages)})
  with open(tmp_path / harness.RESULTS_FILE) as f:
    assert json.load(f)["progress"]["seen"]["placed"]["successes"] == 4   # i % 6 in {4, 5}
  md = open(tmp_path / harness.REPORT_FILE).read()
  assert "| split | grasped | painted | regrasped | placed | success |" in md
  assert "| seen | 83.3 | 66.7 | 50.0 | 33.3 | 16.7 |" in md


def test_failure_breakdown_per_instruction_kind(tmp_path):
  """Place episodes of a fake policy reach every stage, Relation ones stop after "painted":
  the per-kind rows, the per-episode stages and the report's rows say so."""
  from unipi_jax.envs import registry
  from unipi_jax.eval import rollout
  stages = ("grasped", "painted", "regrasped", "placed", "success")
  env = registry.make("paint_place", height=24, width=32, num_blocks=3, num_bowls=2)

  def fake(goal, keys):
    b = goal.shape[0]
    relation = env.goal_kinds(np.asarray(goal)) == env.GOAL_KINDS.index("relation")
    reached = np.where(relation, 2, 5)
    progress = np.arange(5)[None] < reached[:, None]
    return rollout.Rollout(success=progress[:, -1], goal=np.asarray(goal),
                           frames=np.zeros((b, 1, 2, 2, 3), np.uint8),
                           plans=np.zeros((b, 0, 0, 2, 2, 3), np.uint8),
                           controls=np.zeros((b, 4, 7), np.float32), progress=progress)

  res = harness.evaluate(fake, env, str(tmp_path), episodes=12, batch_size=6,
                        splits=("seen",), max_videos=0, bootstrap=0, stages=stages)
  by_kind = res["progress_by_kind"]["seen"]
  n_place, n_rel = (res["table"]["seen"][k]["episodes"] for k in ("place", "relation"))
  assert n_place + n_rel == 12 and n_place > 0 and n_rel > 0
  assert {s: r["mean"] for s, r in by_kind["place"].items()} == {s: 100.0 for s in stages}
  assert {s: r["mean"] for s, r in by_kind["relation"].items()} == {
      "grasped": 100.0, "painted": 100.0, "regrasped": 0.0, "placed": 0.0, "success": 0.0}
  assert by_kind["relation"]["grasped"]["episodes"] == n_rel
  for e in res["episodes"]["seen"]:
    relation = not e["instruction"].endswith("in the box")
    assert e["reached"] == (["grasped", "painted"] if relation else list(stages))
  md = open(tmp_path / harness.REPORT_FILE).read()
  assert "| seen place | 100.0 | 100.0 | 100.0 | 100.0 | 100.0 |" in md
  assert "| seen relation | 100.0 | 100.0 | 0.0 | 0.0 | 0.0 |" in md
  with open(tmp_path / harness.RESULTS_FILE) as f:
    assert json.load(f)["progress_by_kind"]["seen"]["relation"]["painted"]["successes"] == n_rel


def test_progress_by_kind_checks_shapes():
  flags = {"seen": np.array([[1, 0], [1, 1], [0, 0]], bool)}
  b = metrics.progress_by_kind(flags, {"seen": np.array([0, 1, 1])}, ("a", "b"))
  assert b["seen"]["place"]["a"].mean == 100.0 and b["seen"]["relation"]["a"].mean == 50.0
  assert b["seen"]["relation"]["b"].successes == 1
  empty = metrics.progress_by_kind(flags, {"seen": np.array([0, 0, 0])}, ("a", "b"))
  assert empty["seen"]["relation"]["a"].episodes == 0
  assert metrics.progress_by_kind(flags, {"seen": np.zeros(3)}, ("a", "b"), ("all",)) == {}
  with pytest.raises(ValueError, match="kinds shape"):
    metrics.progress_by_kind(flags, {"seen": np.array([0, 1])}, ("a", "b"))
