"""A restored tool-tip IDM run evaluates: its config gives the executor's action space,
its outputs decode to (tip, suction probability), and the IK executor runs them."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from experiments.configs import idm as idm_config
from unipi_jax.data import writer
from unipi_jax.envs import robot
from unipi_jax.envs.tasks.paint_place import language
from unipi_jax.eval import agent as agent_lib
from unipi_jax.eval import load_trained
from unipi_jax.eval import rollout
from unipi_jax.planning import policy
from unipi_jax.training import loop


def _dataset(path):
  r = np.random.default_rng(0)
  num, length = 6, 4
  q = np.asarray(robot.HOME_Q, np.float32) + 0.1 * r.normal(size=(num, length, 6))
  suction = (r.random((num, length, 1)) > 0.5).astype(np.float32)
  data = {"frames": r.integers(0, 256, (num, length + 1, 8, 8, 3), dtype=np.uint8),
          "actions": np.concatenate([q, suction], -1).astype(np.float32),
          "instruction": np.array(["put a red block in the box"] * num)}
  writer.write_dataset(str(path), lambda i, n: {k: v[:n] for k, v in data.items()}, env="test",
                       split="train", config={}, episodes=num, episodes_per_shard=num,
                       split_info=language.make_split().to_json(), progress=False)


@pytest.mark.slow
def test_restored_tip_space_idm_runs_through_the_ik_executor(tmp_path):
  _dataset(tmp_path / "data")
  c = idm_config.get_config("tiny")
  c.data.dir, c.data.holdout = str(tmp_path / "data"), 1
  c.mesh.num_devices, c.train.tensorboard, c.train.num_steps = 1, False, 2
  c.idm.action_space = "tip"
  c.model.overrides.head = "spatial_softmax"
  c.idm.augment.shift, c.idm.augment.generated_prob, c.idm.augment.blur_max = 1, 0.5, 1.0
  loop.train_and_evaluate(c, str(tmp_path / "idm"))

  idm = load_trained(str(tmp_path / "idm"), frame_shape=(8, 8, 3))
  assert idm.model.config.action_dim == 4 and idm.model.config.head == "spatial_softmax"
  execution = agent_lib.idm_execution(idm)
  assert execution.action_space == "tip" and execution.frame_stride == c.idm.frame_gap
  apply = rollout.idm_pair_apply(idm.model, execution.action_space)
  frames = jax.random.uniform(jax.random.key(0), (2, 3, 8, 8, 3), minval=-1, maxval=1)
  acts = policy.infer_actions(apply, idm.params, frames[:, 0], frames[:, 1:])
  assert acts.shape == (2, 2, 4)
  assert float(acts[..., 3].min()) >= 0.0 and float(acts[..., 3].max()) <= 1.0   # probabilities
  # a toy env tracking the joint target exactly; the IK executor turns the tips into joints
  home = jnp.broadcast_to(jnp.asarray(robot.HOME_Q), (2, 6))
  _, target, _, controls = policy.execute_actions(
      lambda st, a: a[:, :6], home, home, acts, execution, lambda st: st)
  assert controls.shape == (2, 2 * execution.frame_stride, 7)
  assert bool(jnp.all(jnp.isfinite(controls)))
  np.testing.assert_array_equal(controls[..., 6], np.repeat(np.asarray(acts[..., 3] > 0.5), execution.frame_stride, 1))
  # the joint target reached is the IK solution of the last tip (reachable: near the home tip)
  tips = jax.vmap(lambda q: robot.fk(q)[0])(target)
  err = np.linalg.norm(np.asarray(tips - acts[:, -1, :3]), axis=-1)
  near = np.linalg.norm(np.asarray(acts[:, -1, :3]) - np.asarray(robot.fk_np(np.asarray(robot.HOME_Q))[0]), axis=-1)
  assert np.all(err[near < 0.3] < 5e-3), (err, near)
