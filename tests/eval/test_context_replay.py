"""The baselines' episode path (`rollout.context_episodes`: reset, rolling context, UniPi's
executor, success check) replays the demos' labels exactly as the replay rung does, so a
baseline that predicted the demos' actions would solve what the replay solves: Table 1's
baseline rows fail by their predictions, not by the harness.

The environment is tests/eval/conftest.py's (24x32, 3 blocks, 2 bowls); about 2 minutes on a
2-core CPU (two episode programs)."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from unipi_jax.eval import replay as replay_lib
from unipi_jax.eval import rollout as rollout_lib
from unipi_jax.planning import policy as policy_lib

SCENES = 8
STRIDE, OFFSET = 4, 3   # the IDM's frame gap and action offset of the gpu configs


@pytest.mark.slow
def test_a_baseline_predicting_the_demo_labels_solves_what_the_replay_solves(env):
  execution = policy_lib.ExecutionConfig(frame_stride=STRIDE).validate()
  n = -(-env.config.episode_length // STRIDE)
  goal = jnp.asarray(rollout_lib.draw_goals(env, "seen", SCENES, seed=5))
  keys = rollout_lib.episode_keys(5, np.arange(SCENES))

  def labels_of(goal, keys):      # the replay's labels: the oracle's controls at k * 4 + 3
    def control(st, _):
      a = jax.vmap(env.oracle_action)(st)
      return jax.vmap(env.step)(st, a), a
    _, acts = jax.lax.scan(control, jax.vmap(env.reset)(keys, goal), None, length=n * STRIDE)
    return execution.space.labels(replay_lib.demo_labels(jnp.swapaxes(acts, 0, 1), STRIDE,
                                                          OFFSET, n))

  labels = jax.jit(labels_of)(goal, keys)
  replayed = jax.jit(lambda g, k: replay_lib.replay_episodes(
      env, g, k, num_actions=n, execution=execution, action_offset=OFFSET,
      oracle_action=env.oracle_action, render=False))(goal, keys)
  # the "policy" returns the labels as its one prediction of the episode (the diffuser's
  # open-loop path); its params are the labels
  act = lambda params, frames, joints, text, rng: params
  out = jax.jit(lambda l, g, k: rollout_lib.context_episodes(
      env, act, l, g, k, {}, num_actions=n, context=1, execute_every=n,
      execution=execution))(labels, goal, keys)
  replay_success = np.asarray(replayed.success)
  assert replay_success.mean() >= 0.75, replay_success     # the replay rung's floor region
  np.testing.assert_array_equal(np.asarray(out.success), replay_success)
  np.testing.assert_allclose(np.asarray(out.controls), np.asarray(replayed.controls), atol=1e-6)
  assert out.frames.shape == (SCENES, n + 1, 24, 32, 3)
