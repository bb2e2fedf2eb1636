"""Multi-task evaluation: one harness cell per task (the tiny tasks of tests/conftest.py), per-task
success +- s.e. in results.json / report.md, the fresh-scene seeding of a single-task evaluation,
and clear errors for unknown tasks and unregistered suites."""
import json
import os

import numpy as np
import pytest

from experiments import evaluate
from unipi_jax.data import mixed
from unipi_jax.eval import harness, metrics, policies, rollout
from unipi_jax.eval import workdir as workdir_lib


@pytest.fixture(scope="module")
def workdir(tiny_tasks, tmp_path_factory):
  """A workdir whose data/ is a mixed dataset of tiny_turn and tiny_spin at 12x16."""
  wd = str(tmp_path_factory.mktemp("multitask"))
  mixed.generate_mixed("tiny_turn,tiny_spin", 6, os.path.join(wd, "data"), (12, 16), 0,
                       batch_size=3, episodes_per_shard=2, progress=False)  # test_mixed's program
  return wd


@pytest.fixture(scope="module")
def oracle_results(workdir):
  return evaluate.main(["--workdir", workdir, "--policy", "oracle", "--episodes", "3",
                        "--batch", "3", "--tasks", "tiny_turn_test,tiny_spin", "--videos", "1"])


def test_one_cell_per_task_with_stderr(workdir, oracle_results):
  out = os.path.join(workdir, "eval_oracle")
  res = json.load(open(os.path.join(out, harness.RESULTS_FILE)))
  assert list(res["tasks"]) == ["tiny_turn_test", "tiny_spin"]
  # the settings name the tasks (a suite or comma-separated string resolved), not its letters
  assert res["settings"]["tasks"] == ["tiny_turn_test", "tiny_spin"]
  for task in res["tasks"]:
    cell = res["tasks"][task]
    assert cell["success"] == {"successes": 3, "episodes": 3, "mean": 100.0, "stderr": 0.0,
                               "bootstrap_stderr": 0.0}
    assert cell["settings"]["task"] == task and cell["settings"]["resolution"] == "12x16"
    assert set(cell["table"]["all"]) == {"left", "right", "all"}     # the env's GOAL_KINDS
    assert cell["progress"]["all"]["success"]["mean"] == 100.0
    assert os.path.exists(os.path.join(out, task, harness.REPORT_FILE))
  assert res["tasks"]["tiny_turn_test"]["settings"]["split"] == "test"   # its own split
  md = open(os.path.join(out, harness.REPORT_FILE)).read()
  assert "| tiny_turn_test | 100.0 ± 0.0 (n=3) |" in md
  assert oracle_results["videos"]["tiny_spin"][0]["file"] == "tiny_spin/all_00.gif"


def test_same_scenes_as_a_single_task_evaluation(workdir, oracle_results):
  """Task cells draw their instructions and episode keys as a single split does (seed)."""
  env = workdir_lib.task_env(os.path.join(workdir, "data"), "tiny_turn_test")
  assert env.config.height == 12 and env.config.split == "test"
  drawn = rollout.draw_goals(env, None, 3, 0)                  # --seed 0
  got = [e["instruction"] for e in json.load(open(os.path.join(
      workdir, "eval_oracle", "tiny_turn_test", harness.RESULTS_FILE)))["episodes"]["all"]]
  assert got == [env.instruction(g) for g in drawn]
  # stratified by kind (left / right): round(1.5) = 2 of kind 0, 1 of kind 1
  assert sorted(env.goal_kinds(drawn).tolist()) == [0, 0, 1]


def test_per_task_rates_and_markdown_by_hand():
  rates = {"a": metrics.success_rate([True, False, False, True]).to_json(),
           "b": metrics.success_rate([False]).to_json()}
  md = harness.tasks_markdown(rates)
  # p = 0.5, n = 4: sqrt(0.25 / 4) = 0.25 -> 25.0
  assert "| a | 50.0 ± 25.0 (n=4) |" in md and "| b | 0.0 ± 0.0 (n=1) |" in md


def test_bad_task_lists_fail_before_anything_loads(workdir):
  with pytest.raises(ValueError, match=r"not registered environments: \['nope'\]"):
    policies.evaluate_tasks(workdir, tasks="tiny_spin,nope", policy="oracle", episodes=1)
  with pytest.raises(ValueError, match=r"1 of 4 task.*\['nope'\]"):
    evaluate.main(["--workdir", workdir, "--policy", "oracle", "--episodes", "1",
                   "--tasks", "cliport_test,nope"])
  with pytest.raises(ValueError, match="policy='replay'"):
    policies.evaluate_tasks(workdir, tasks="tiny_spin", policy="replay", episodes=1)
  with pytest.raises(ValueError, match="mixed dataset of tasks"):
    workdir_lib.env_from_dataset(os.path.join(workdir, "data"))
  with pytest.raises(ValueError, match="give one"):
    evaluate.main(["--workdir", workdir, "--episodes", "1", "--tasks", "tiny_spin",
                   "--suite", "cliport_test"])
  assert sorted(os.listdir(workdir)) in (["data"], ["data", "eval_oracle"])
  with pytest.raises(ValueError, match=r"goal row 0 = \[2, 1\]"):
    workdir_lib.task_env(os.path.join(workdir, "data"), "tiny_spin").check_goals(
        np.array([[2, 1]], np.int32))


def test_held_out_cliport_tasks_are_evaluated_on_their_test_mode(tmp_path):
  manifest = {"env": "mixed", "config": {}, "arrays": {"frames": {"shape": [81, 24, 32, 3]}},
              "tasks": {"tiny_turn": {"env_config": {}}}}
  (tmp_path / "manifest.json").write_text(json.dumps(manifest))
  env = workdir_lib.task_env(str(tmp_path), "put-block-in-bowl-seen-colors")
  assert (env.config.split, env.config.height, env.config.width) == ("test", 24, 32)


def test_a_test_task_word_outside_the_vocabulary_is_named(tiny_tasks):
  import types
  from unipi_jax.envs import registry
  from unipi_jax.text.tokenizer import Tokenizer
  tok = Tokenizer.train(["turn the arm left by 1 steps", "turn the arm right by 2 steps",
                        "turn the arm left by 3 steps"])
  run = types.SimpleNamespace(tokenizer=tok, config=types.SimpleNamespace(
      text=types.SimpleNamespace(encoder="learned", max_len=16)))
  policies.check_vocabulary(registry.make("tiny_turn", height=12, width=16), {"planner": run})
  with pytest.raises(ValueError, match=r"TurnTestEnv \(planner run\).*word\(s\) \['4'\]"):
    policies.check_vocabulary(registry.make("tiny_turn_test", height=12, width=16),
                              {"planner": run})


def test_concurrent_splits_give_the_sequential_results(workdir, tmp_path):
  """harness.evaluate(concurrent=True) runs the splits in threads: same episodes, same outcomes."""
  env = workdir_lib.task_env(os.path.join(workdir, "data"), "tiny_turn")   # splits train, test
  fn = policies.oracle_episode_fn(env)
  run = lambda name, c: harness.evaluate(fn, env, str(tmp_path / name), episodes=3, batch_size=3,
                                         splits=("train", "test"), max_videos=0, bootstrap=0,
                                         concurrent=c)
  one, both = run("sequential", False), run("concurrent", True)
  assert one["episodes"] == both["episodes"] and one["table"] == both["table"]
  assert [e["instruction"] for e in both["episodes"]["test"]] != [
      e["instruction"] for e in both["episodes"]["train"]]
