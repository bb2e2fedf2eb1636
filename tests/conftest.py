"""Test-wide setup: 8 fake CPU devices (sharding tests) and headless MuJoCo GL.

Both variables must be set before jax or mujoco is imported anywhere.
"""
import os

os.environ.setdefault("XLA_FLAGS", "--xla_force_host_platform_device_count=8")
os.environ.setdefault("JAX_PLATFORMS", "cpu")
os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

import jax  # noqa: E402
import pytest  # noqa: E402

# one persistent compile cache per user (not per checkout), so a fresh clone on a machine that
# ran the tests before reuses its compilations; UNIPI_JAX_TEST_CACHE moves it
jax.config.update("jax_compilation_cache_dir", os.environ.get(
    "UNIPI_JAX_TEST_CACHE", os.path.join(os.path.expanduser("~"), ".cache", "unipi_jax", "jax_test_cache")))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)

# the linear-algebra lowerings the command-line entry points use (experiments.cli.run_main)
from unipi_jax.cpu_linalg import use_xla_linalg_on_cpu  # noqa: E402

use_xla_linalg_on_cpu()


def pytest_collection_modifyitems(config, items):
  has_gpu = any(d.platform == "gpu" for d in jax.devices())
  skip_gpu = pytest.mark.skip(reason="needs a GPU")
  for item in items:
    if "gpu" in item.keywords and not has_gpu:
      item.add_marker(skip_gpu)


# ---- tiny task environments (the task interface without paint_place) -------------

import dataclasses  # noqa: E402

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from unipi_jax.envs import core, registry, robot  # noqa: E402


@dataclasses.dataclass(frozen=True)
class TurnConfig(core.EnvConfig):
  """A one-block scene; the goal turns the arm's base joint.

  Attributes:
    split: "train" (turn by 1..3 steps) or "test" (by 4..5).
    episode_length: control steps per episode.
    step_rad: radians per step of the instruction.
  """
  num_blocks: int = 1
  num_bowls: int = 1
  with_box: bool = False
  split: str = "train"
  episode_length: int = 80
  step_rad: float = 0.1

  def validate(self):
    super().validate()
    if self.split not in ("train", "test"):
      raise ValueError(f"TurnConfig.split={self.split!r}: expected 'train' or 'test'")


class TurnEnv(core.Env):
  """Turn the base joint left or right by n steps: the whole task interface in a few lines.

  goal int32[2] = [direction (0 left, 1 right), steps]; kinds by direction.
  """
  config_cls = TurnConfig
  GOAL_KINDS = ("left", "right")
  PROGRESS_STAGES = ("moved", "success")
  VERB = "turn"
  goal_size = 2

  def goal_table(self, split=None):
    split = self.config.split if split is None else split
    steps = {"train": (1, 2, 3), "test": (4, 5)}[split]
    return np.array([[d, n] for d in (0, 1) for n in steps], np.int32)

  def goal_kinds(self, goals):
    return np.asarray(goals).reshape(-1, 2)[:, 0].astype(np.int32)

  def demo_goals(self, seed, indices):
    table = self.goal_table()
    return np.stack([table[np.random.default_rng([seed, int(i), 1]).integers(len(table))]
                     for i in indices]).astype(np.int32)

  def instruction(self, goal):
    d, n = (int(v) for v in goal)
    return f"{self.VERB} the arm {('left', 'right')[d]} by {n} steps"

  def check_goals(self, goals):
    super().check_goals(goals)
    for i, g in enumerate(np.asarray(goals).reshape(-1, 2).tolist()):
      if g[0] not in (0, 1) or not 1 <= g[1] <= 5:
        raise ValueError(f"goal row {i} = {g}: expected [direction 0|1, steps 1..5]")

  def task_reset(self, rng, state):
    g = self.goal_table()[0]
    return state.replace(task={"goal": jnp.asarray(g, jnp.int32)})

  def reset(self, rng, goal=None):
    state = super().reset(rng)
    return state if goal is None else state.replace(task={"goal": jnp.asarray(goal, jnp.int32)})

  def _target(self, state):
    g = state.task["goal"]
    return (jnp.where(g[0] == 0, 1.0, -1.0) * g[1] * self.config.step_rad
            + jnp.asarray(robot.HOME_Q, jnp.float32)[0])

  def oracle_action(self, state):
    q = jnp.asarray(robot.HOME_Q, jnp.float32).at[0].set(self._target(state))
    return jnp.concatenate([q, jnp.zeros(1)])

  def success(self, state):
    return jnp.abs(self.arm_qpos(state)[0] - self._target(state)) < 0.02

  def progress(self, state):
    moved = jnp.abs(self.arm_qpos(state)[..., 0] - robot.HOME_Q[0]) > 0.05
    return jnp.stack([moved, self.success(state)], axis=-1)

  def check_demo_length(self, length):
    if length < 8:
      raise ValueError(f"episode_length={length}: expected >= 8 control steps")


class SpinEnv(TurnEnv):
  """TurnEnv under another name and verb (a second task of a mixed dataset)."""
  VERB = "spin"


class NodEnv(TurnEnv):
  """TurnEnv with a wider goal, [direction, steps, 7]: tasks of one dataset may differ in
  goal size."""
  VERB = "nod"
  goal_size = 3

  def goal_table(self, split=None):
    t = super().goal_table(split)
    return np.concatenate([t, np.full((len(t), 1), 7, np.int32)], 1)

  def goal_kinds(self, goals):
    return np.asarray(goals).reshape(-1, 3)[:, 0].astype(np.int32)

  def instruction(self, goal):
    return super().instruction(np.asarray(goal)[:2])

  def check_goals(self, goals):
    core.Env.check_goals(self, goals)
    for i, (d, n, k) in enumerate(np.asarray(goals).reshape(-1, 3).tolist()):
      if d not in (0, 1) or not 1 <= n <= 5 or k != 7:
        raise ValueError(f"goal row {i} = {[d, n, k]}: expected [direction 0|1, steps 1..5, 7]")


@dataclasses.dataclass(frozen=True)
class TurnTestConfig(TurnConfig):
  """TurnConfig whose default split is the held-out one (4 or 5 steps)."""
  split: str = "test"


class TurnTestEnv(TurnEnv):
  """TurnEnv on its held-out instructions (a test task: no demos of it are trained on)."""
  config_cls = TurnTestConfig


TINY_TASKS = {"tiny_turn": TurnEnv, "tiny_spin": SpinEnv, "tiny_turn_test": TurnTestEnv,
              "tiny_nod": NodEnv}


@pytest.fixture(scope="module")
def tiny_tasks():
  """Registers TINY_TASKS for the module's tests and unregisters them afterwards."""
  for name, cls in TINY_TASKS.items():
    registry.register(name, cls)
  yield tuple(TINY_TASKS)
  for name in TINY_TASKS:
    registry._REGISTRY.pop(name, None)
