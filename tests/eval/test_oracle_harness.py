"""The evaluation harness with the scripted oracle as the policy reproduces the demo
generator's oracle: same scenes (episode keys), same frames, same success."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from unipi_jax.data import generate
from unipi_jax.envs.tasks.paint_place import language, oracle
from unipi_jax.eval import policies, rollout
from unipi_jax.planning import policy

SEED, B = 3, 4


@pytest.fixture(scope="module")
def env():
  env = generate.make_env("paint_place", "seen", (24, 32), num_blocks=3, num_bowls=2)
  return env


@pytest.fixture(scope="module")
def demos(env):
  goals = rollout.draw_goals(env, "seen", B, seed=1)
  idx = np.arange(B, dtype=np.int32)
  fn = generate.make_batch_fn(env, env.config.episode_length)
  return goals, jax.device_get(fn(jax.random.key(SEED), idx, goals))


@pytest.fixture(scope="module")
def harness(env, demos):
  goals, _ = demos
  return rollout.run_batches(policies.oracle_episode_fn(env), goals, batch_size=B, seed=SEED)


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


def test_idm_on_oracle_video_with_the_demo_labels_reproduces_the_demo(env, demos, harness):
  """The idm_oracle policy with a perfect inverse dynamics: an IDM that returns the
  labels it would be trained on (a_{t+3} of each 4-step frame pair, the main job's
  action_offset = frame_stride - 1) solves the demo's scenes through the policy's
  executor, on the demo's frames; its "plan" is the oracle's own video."""
  goals, ref = demos
  stride = 4
  labels = jnp.asarray(ref["actions"][:, stride - 1::stride])       # [B, 20, 7]
  n = labels.shape[1]
  label_idm = lambda params, prev, nxt: params                       # pairs in (b, t) order
  out = jax.jit(lambda p, goal, keys: rollout.idm_oracle_episodes(
      env, label_idm, p, goal, keys, num_actions=n,
      execution=policy.ExecutionConfig(frame_stride=stride),
      oracle_action=lambda st: oracle.oracle_action(env, st)))(
          labels.reshape(-1, 7), jnp.asarray(goals), rollout.episode_keys(SEED, np.arange(B)))
  out = jax.device_get(out)
  assert ref["success"].all()
  np.testing.assert_array_equal(out.success, ref["success"])
  assert out.plans.shape == (B, 1, n) + ref["frames"].shape[2:]
  np.testing.assert_array_equal(out.plans[:, 0], harness.frames[:, 1:])
  # the executed episode passes through the demo's states at the plan frame times
  diff = np.abs(out.frames.astype(int) - ref["frames"][:, ::stride]).max(-1)
  assert (diff > 8).mean() < 0.01, (diff > 8).mean()
  np.testing.assert_allclose(out.controls[:, stride - 1::stride], labels, atol=1e-6)


def test_sample_goals_stratified_and_seeded():
  split = language.make_split(0)
  kinds = split.goals("novel")[:, 0]
  g = rollout.sample_goals(split.goals("novel"), 9, 5, kinds, fractions=(1 / 3, 2 / 3))
  assert (g[:, 0] == language.PLACE).sum() == 3 and (g[:, 0] == language.RELATION).sum() == 6
  novel = {tuple(x) for x in split.goals("novel")}
  assert all(tuple(x) in novel for x in g)
  np.testing.assert_array_equal(g, rollout.sample_goals(split.goals("novel"), 9, 5, kinds,
                                                        (1 / 3, 2 / 3)))
  with pytest.raises(ValueError, match="goals has shape"):
    rollout.sample_goals(np.zeros((0, 4)), 3, 0, np.zeros(0))


def test_a_split_run_alone_draws_the_scenes_it_has_beside_the_others(env, tmp_path):
  """`splits=("novel",)` evaluates the novel scenes of the seen-and-novel run of the same seed
  (seed + 1000 for novel, `rollout.split_seed`), not the seen ones' seed."""
  from unipi_jax.eval import harness
  calls = []

  def fake(goal, keys):
    calls.append((np.asarray(goal), np.asarray(jax.random.key_data(keys))))
    b = goal.shape[0]
    return rollout.Rollout(success=np.zeros(b, bool), goal=np.asarray(goal),
                           frames=np.zeros((b, 1, 2, 2, 3), np.uint8),
                           plans=np.zeros((b, 0, 0, 2, 2, 3), np.uint8),
                           controls=np.zeros((b, 4, 7), np.float32),
                           progress=np.zeros((b, 0), bool))

  def run(splits):
    calls.clear()
    harness.evaluate(fake, env, str(tmp_path), episodes=3, batch_size=3, seed=5, splits=splits,
                     max_videos=0, bootstrap=0)
    return list(calls)

  both, novel, reversed_ = run(("seen", "novel")), run(("novel",)), run(("novel", "seen"))
  for got in (novel[0], reversed_[0]):
    np.testing.assert_array_equal(got[0], both[1][0])
    np.testing.assert_array_equal(got[1], both[1][1])
  np.testing.assert_array_equal(reversed_[1][1], both[0][1])
  assert rollout.split_seed(5, "novel", 0) == 1005 and rollout.split_seed(5, None, 2) == 2005
  np.testing.assert_array_equal(both[1][1], jax.random.key_data(rollout.episode_keys(1005, np.arange(3))))


@pytest.mark.parametrize("num_plans", [1, 2])
def test_the_gif_shows_the_plan_in_force(env, tmp_path, num_plans):
  """Closed loop (several plans an episode), the GIF's left half is `plan_frames`, the frame each
  action aimed at; open loop it stays the first plan."""
  import imageio.v3 as iio
  from unipi_jax.eval import harness
  n, h, w = 4, 2, 2
  # distinct rollout frames (a GIF writer may merge identical consecutive frames)
  frames = ((np.arange(n + 1, dtype=np.uint8) * 10)[:, None, None, None]
            * np.ones((h, w, 3), np.uint8))

  def fake(goal, keys):
    b = goal.shape[0]
    plans = np.zeros((b, num_plans, n, h, w, 3), np.uint8)
    plans[:, 0] = 40                                              # the first plan: all 40
    plan_frames = np.repeat((np.arange(1, n + 1, dtype=np.uint8) * 50)[None, :, None, None, None],
                            b, 0) * np.ones((1, 1, h, w, 3), np.uint8)
    return rollout.Rollout(success=np.zeros(b, bool), goal=np.asarray(goal),
                           frames=frames[None].repeat(b, 0), plans=plans,
                           controls=np.zeros((b, 4 * n, 7), np.float32),
                           progress=np.zeros((b, 0), bool), plan_frames=plan_frames)

  harness.evaluate(fake, env, str(tmp_path), episodes=2, batch_size=2, seed=0, splits=("seen",),
                   max_videos=1, bootstrap=0)
  gif = iio.imread(str(tmp_path / "seen_00.gif"), index=None)
  left = gif[:, 0, 0, 0]          # the top-left pixel of each frame: [x0, plan...]
  want = [0, 50, 100, 150, 200] if num_plans == 2 else [0, 40, 40, 40, 40]
  np.testing.assert_allclose(left, want, atol=2)
  md = (tmp_path / "report.md").read_text()
  assert ("Plans in force" in md) == (num_plans == 2)
