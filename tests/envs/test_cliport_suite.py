"""The CLIPort suite in the registry: every task builds, speaks the task interface and resets."""
import jax
import numpy as np
import pytest

from unipi_jax.envs import registry
from unipi_jax.envs.tasks.cliport import colours as C
from unipi_jax.envs.tasks.cliport import objects as O

TASKS = ("put-block-in-bowl-seen-colors", "put-block-in-bowl-unseen-colors",
         "packing-boxes-pairs-seen-colors", "packing-boxes-pairs-unseen-colors",
         "packing-seen-google-objects-seq", "packing-unseen-google-objects-seq",
         "packing-seen-google-objects-group", "packing-unseen-google-objects-group")


@pytest.mark.parametrize("name", TASKS)
def test_task_interface(name):
  env = registry.make(name)
  assert name in registry.names() and env.config.episode_length == 80 and env.config.split == "train"
  table = env.goal_table()
  assert table.dtype == np.int32 and table.shape[1] == env.goal_size
  assert len(env.goal_table("all")) >= len(table)
  goals = env.demo_goals(0, np.arange(16))
  env.check_goals(goals)
  assert {tuple(g) for g in goals} <= {tuple(g) for g in table}
  assert env.goal_kinds(goals).shape == (16,) and env.GOAL_KINDS == ("all",)
  assert all(len(env.instruction(g)) < 96 for g in env.goal_table("all"))
  assert env.PROGRESS_STAGES == ("grasped", "one_placed", "success")
  env.check_demo_length(80)
  with pytest.raises(ValueError, match="shorter"):
    env.check_demo_length(79)
  test_table = env.goal_table("test")
  if "-seen-" in name:
    np.testing.assert_array_equal(test_table, table)         # seen: the same set in every mode
  else:
    assert not {tuple(g) for g in test_table} <= {tuple(g) for g in table}


@pytest.mark.slow
@pytest.mark.parametrize("name", ["put-block-in-bowl-seen-colors", "packing-boxes-pairs-seen-colors",
                                  "packing-seen-google-objects-seq", "packing-unseen-google-objects-group"])
def test_reset_test_mode(name):
  env = registry.make(name, split="test")
  goal = env.goal_table()[-1]
  st = jax.jit(env.reset)(jax.random.PRNGKey(2), goal)
  np.testing.assert_array_equal(st.task.goal, goal)
  assert (np.asarray(st.task.pick) >= -1).all() and int(st.task.pick[0]) >= 0
  if "google" in name:
    allowed = {O.NAMES.index(n) for n in O.object_names("unseen" if "unseen" in name else "seen", "test")}
    assert set(np.asarray(st.task.extra["shown"]).tolist()) <= allowed
  else:
    assert C.NAMES[int(goal[0])] in C.TRAIN                      # seen colours in test mode


def test_seen_unseen_variants_differ_only_in_their_config_defaults():
  import dataclasses
  from unipi_jax.envs.tasks.cliport import base
  from unipi_jax.envs.tasks.put_block_in_bowl import env as pbb
  seen, unseen = (registry.env_class(f"put-block-in-bowl-{s}-colors") for s in ("seen", "unseen"))
  assert seen.__bases__ == unseen.__bases__ == (pbb.PutBlockInBowlEnv,)
  assert (seen.__name__, seen.__module__) == ("PutBlockInBowlSeenColours", pbb.__name__)
  a, b = seen.config_cls(), unseen.config_cls()
  assert isinstance(a, pbb.PutBlockInBowlConfig) and (a.colour_set, b.colour_set) == ("seen", "unseen")
  assert {k: v for k, v in dataclasses.asdict(a).items() if k != "colour_set"} == {
      k: v for k, v in dataclasses.asdict(b).items() if k != "colour_set"}
  with pytest.raises(dataclasses.FrozenInstanceError):
    a.colour_set = "unseen"
  with pytest.raises(ValueError, match=r"unknown config field\(s\) \['colour'\]"):
    base.variant(pbb.PutBlockInBowlEnv, "Bad", "bad", colour="seen")
  obj = registry.make_config("packing-unseen-google-objects-group")
  assert obj.object_set == "unseen" and type(obj).__name__ == "PackingUnseenObjectsGroupConfig"


@pytest.mark.parametrize("name", ["put-block-in-bowl-seen-colors", "packing-boxes-pairs-unseen-colors",
                                  "assembling-kits-seq-seen-colors", "stack-block-pyramid-seq-seen-colors",
                                  "tower-of-hanoi-seq-unseen-colors"])
def test_colour_tasks_reject_an_unknown_colour_set(name):
  """The suite's base checks every colour task's colour_set, naming the config and the sets."""
  assert registry.make_config(name, colour_set="full").colour_set == "full"
  cls = type(registry.make_config(name)).__name__
  with pytest.raises(ValueError, match=rf"{cls}\.colour_set='grey': expected one of "
                                       r"\('seen', 'unseen', 'full'\)"):
    registry.make_config(name, colour_set="grey")
