"""The evaluation harness with the scripted oracle as the policy reproduces the demo
generator's oracle: same scenes (episode keys), same frames, same success."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from unipi_jax.data import generate
from unipi_jax.envs import language
from unipi_jax.eval import rollout, runner
from unipi_jax.planning import policy

SEED, B = 3, 4


@pytest.fixture(scope="module")
def env():
  env = generate.make_env("paint_place", "seen", (24, 32), num_blocks=3, num_bowls=2)
  env.renderer  # built outside any trace, shared by the two jitted functions below
  return env


@pytest.fixture(scope="module")
def demos(env):
  goals = rollout.sample_goals(env.split.goals("seen"), B, seed=1)
  idx = np.arange(B, dtype=np.int32)
  fn = generate.make_batch_fn(env, env.config.episode_length)
  return goals, jax.device_get(fn(jax.random.key(SEED), idx, goals))


@pytest.fixture(scope="module")
def harness(env, demos):
  goals, _ = demos
  return rollout.run_batches(runner.oracle_episode_fn(env), goals, batch_size=B, seed=SEED)


def test_oracle_success_matches_generator(demos, harness):
  goals, ref = demos
  np.testing.assert_array_equal(harness.goal, goals)
  np.testing.assert_array_equal(harness.success, ref["success"])
  assert harness.success.mean() == ref["success"].mean()
  assert ref["success"].any()  # the oracle solves scenes, so the comparison is not vacuous


def test_oracle_frames_and_controls_match_generator(demos, harness):
  _, ref = demos
  np.testing.assert_array_equal(harness.frames, ref["frames"][:, ::4])
  np.testing.assert_allclose(harness.controls, ref["actions"], atol=1e-6)
  assert harness.plans.shape[1] == 0


def test_demo_labels_executed_as_plan_actions_reproduce_the_demo(env, demos):
  """A perfect inverse dynamics: the IDM's training labels (a_{t+3} of each 4-step
  window, the main job's action_offset = frame_stride - 1), executed the way the
  policy executes IDM actions, solve the demo's scenes and end on its arm pose."""
  goals, ref = demos
  stride = 4
  labels = jnp.asarray(ref["actions"][:, stride - 1::stride])
  cfg = policy.ExecutionConfig(frame_stride=stride)   # the default, "interpolate"

  @jax.jit
  def replay(keys, goal, labels):
    states = jax.vmap(env.reset)(keys, goal)
    final, _, obs, _ = policy.execute_actions(jax.vmap(env.step), states,
                                              jax.vmap(env.arm_qpos)(states), labels, cfg,
                                              jax.vmap(env.arm_qpos))
    return jax.vmap(env.success)(final), obs

  success, qpos = replay(rollout.episode_keys(SEED, np.arange(B)), jnp.asarray(goals), labels)
  assert ref["success"].all()
  np.testing.assert_array_equal(np.asarray(success), ref["success"])
  np.testing.assert_allclose(np.asarray(qpos), ref["qpos"][:, stride::stride], atol=1e-4)


def test_sample_goals_stratified_and_seeded():
  split = language.make_split(0)
  g = rollout.sample_goals(split.goals("novel"), 9, seed=5, place_fraction=1 / 3)
  assert (g[:, 0] == language.PLACE).sum() == 3 and (g[:, 0] == language.RELATION).sum() == 6
  novel = {tuple(x) for x in split.goals("novel")}
  assert all(tuple(x) in novel for x in g)
  np.testing.assert_array_equal(g, rollout.sample_goals(split.goals("novel"), 9, 5, 1 / 3))
  with pytest.raises(ValueError, match="goals has shape"):
    rollout.sample_goals(np.zeros((0, 4)), 3, 0)
