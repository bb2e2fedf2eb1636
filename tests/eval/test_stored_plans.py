"""Stored plans (`eval.stored_plans`): an open-loop evaluation stores its plans, and policy "plans"
executes them again. With the same inverse dynamics and executor it reproduces the stored run
(the same controls, to the bit); scenes other than the stored ones, closed-loop runs and a
missing folder are refused before anything compiles.

The planner is a stand-in (its plans are half x0, half its own noise, so they differ by
episode); the IDM is the untrained run of tests/eval/conftest.py. Two compiles, about 2 min
on the 2-core CPU.
"""
import dataclasses
import json
import os

import jax.numpy as jnp
import numpy as np
import pytest

from unipi_jax import diffusion
from unipi_jax.eval import agent as agent_lib
from unipi_jax.eval import harness, policies, rollout, stored_plans
from unipi_jax.eval import workdir as workdir_lib
from unipi_jax.eval.trained import load_trained
from unipi_jax.planning import ExecutionConfig, PlannerModels, SampleConfig

EPISODES, BATCH, SEED = 3, 2, 7


def _encode(goals):
  text = {"text_ids": np.ones((len(goals), 3), np.int32), "text_mask": np.ones((len(goals), 3), bool)}
  return {"text": text, "tsr_text": text}


def _stand_in(idm_run, env, **execution):
  """(the stand-in agent, its params): the untrained IDM run's model and executor (with
  `execution`'s fields replaced) and a planner whose plans are half x0, half its own noise."""
  idm = load_trained(idm_run, frame_shape=(env.config.height, env.config.width, 3))
  cfg = dataclasses.replace(agent_lib.idm_execution(idm, ExecutionConfig()), **execution)
  planner = PlannerModels(
      coarse_apply=lambda p, z, logsnr, cond: 0.5 * cond["first_frame"][:, None] + 0.5 * jnp.tanh(z),
      tsr_apply=None, schedule=diffusion.cosine_schedule(), coarse_frames=20, fine_frames=20,
      frame_stride=cfg.frame_stride, prediction="x0")
  agent = rollout.UniPiAgent(
      planner=planner, idm_apply=rollout.idm_pair_apply(idm.model, cfg.action_space),
      coarse=SampleConfig(0.0, "ddim", 2), tsr=SampleConfig(0.0, "ddim", 2), execution=cfg)
  return agent, {"coarse": {}, "tsr": None, "idm": idm.params}


@pytest.fixture(scope="module")
def stored(workdir, idm_run, env, tmp_path_factory):
  """An open-loop evaluation of the stand-in agent with save_plans: (its folder, its episode
  function, the episodes' goals)."""
  agent, params = _stand_in(idm_run, env)
  fn = policies.unipi_episode_fn(env, agent, params, 20, float_plans=True)
  out = str(tmp_path_factory.mktemp("stored"))
  harness.evaluate(fn, env, out, episodes=EPISODES, batch_size=BATCH, seed=SEED, encode=_encode,
                   splits=("seen",), max_videos=1, bootstrap=0, save_plans=True)
  return out, fn, rollout.draw_goals(env, "seen", EPISODES, SEED)


@pytest.mark.slow
def test_stored_plans_reproduce_the_run(stored, workdir, env):
  out, fn, goals = stored
  first = rollout.run_batches(fn, goals, BATCH, SEED, _encode)
  data = stored_plans.load(out)
  assert data["files"] == [os.path.join(out, "plans-seen.npz")] and data["num_actions"] == 20
  np.testing.assert_array_equal(data["plans"], first.plans[:, 0])      # the float plans, stored
  np.testing.assert_array_equal(data["goal"], goals)
  assert data["plans"].dtype == np.float32 and data["plans"].shape == (EPISODES, 20, 24, 32, 3)

  paths = workdir_lib.paths(workdir, {policies.PLANS: out})
  built = policies.build_stored_plans(paths, env, policies.Options())
  again = rollout.run_batches(built.episode_fn, goals, BATCH, SEED)
  np.testing.assert_array_equal(again.controls, first.controls)        # the same execution
  np.testing.assert_array_equal(again.success, first.success)
  np.testing.assert_array_equal(again.progress, first.progress)
  np.testing.assert_array_equal(again.plans, np.asarray(rollout.to_uint8(first.plans)))

  redo = str(os.path.join(out, "again"))
  res = harness.evaluate(built.episode_fn, env, redo, episodes=EPISODES, batch_size=BATCH,
                         seed=SEED, splits=("seen",), max_videos=1, bootstrap=0)
  with open(os.path.join(out, harness.RESULTS_FILE)) as f:
    assert json.load(f)["episodes"] == res["episodes"]                 # outcome and stages
  assert os.path.exists(os.path.join(redo, "seen_00.gif"))


def test_other_scenes_and_closed_loop_are_refused(stored, workdir, env, tmp_path):
  out, _, _ = stored
  stored_plans.check_matches(out, env, ("seen",), EPISODES, SEED)       # the stored ones pass
  for splits, episodes, seed in ((("seen",), EPISODES, SEED + 1), (("seen",), EPISODES - 1, SEED),
                                 (("novel", "seen"), EPISODES, SEED)):
    with pytest.raises((ValueError, FileNotFoundError), match="plans-(seen|novel).npz"):
      stored_plans.check_matches(out, env, splits, episodes, seed)
  with pytest.raises(ValueError, match=r"plans-seen.npz holds 3 other episodes .*seed 8"):
    policies.evaluate_workdir(workdir, policy="plans", episodes=EPISODES, seed=SEED + 1,
                              splits=("seen",), dirs={policies.PLANS: out})
  with pytest.raises(ValueError, match="needs the folder of an evaluation that stored its plans"):
    policies.evaluate_workdir(workdir, policy="plans", episodes=EPISODES, splits=("seen",))
  with pytest.raises(FileNotFoundError, match="holds no stored plans"):
    stored_plans.load(str(tmp_path))
  closed = policies.Options(execution=dataclasses.replace(ExecutionConfig(), replan_every=5))
  with pytest.raises(ValueError, match="replan_every=5: policy='plans' executes the stored"):
    policies.build_stored_plans(workdir_lib.paths(workdir, {policies.PLANS: out}), env, closed)
  with pytest.raises(ValueError, match="only open-loop unipi evaluations store their plans"):
    policies.evaluate_workdir(workdir, closed, episodes=EPISODES, save_plans=True)
  with pytest.raises(ValueError, match="2 plans an episode"):
    stored_plans.write(str(tmp_path), "seen", np.zeros((1, 4)), np.zeros((1, 2), np.uint32),
                       np.zeros((1, 2, 20, 24, 32, 3)), 20)
  (tmp_path / "plans-seen.npz").write_bytes(b"not an npz")
  with pytest.raises(ValueError, match="plans-seen.npz is not a plan file"):
    stored_plans.load(str(tmp_path))


def test_warm_started_replans_run_through_the_harness_episode(stored, idm_run, env):
  """The closed loop with replan_t_start 0.5 (rollout.warm_replan: the planner's SDEdit of the
  previous plan's remainder) on the stand-in agent: the first plan is the fresh closed loop's,
  the replan differs from a fresh one, and the GIF frames are the executed parts joined."""
  goals = stored[2]
  outs = {}
  for t_start in (1.0, 0.5):
    agent, params = _stand_in(idm_run, env, replan_every=10, replan_t_start=t_start)
    f = policies.unipi_episode_fn(env, agent, params, 20)
    outs[t_start] = rollout.run_batches(f, goals[:BATCH], BATCH, SEED, _encode)
  fresh, warm = outs[1.0], outs[0.5]
  assert warm.plans.shape == fresh.plans.shape == (BATCH, 2, 20, 24, 32, 3)
  np.testing.assert_array_equal(warm.plans[:, 0], fresh.plans[:, 0])    # the first plan: fresh
  assert not np.array_equal(warm.plans[:, 1], fresh.plans[:, 1])
  np.testing.assert_array_equal(
      warm.plan_frames, np.concatenate([warm.plans[:, 0, :10], warm.plans[:, 1, :10]], axis=1))
