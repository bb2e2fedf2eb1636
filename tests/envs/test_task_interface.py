"""The task interface (core.Env's task hooks) on paint_place, with hand-computed values, and the
bare scene's defaults; suites name registered tasks or fail naming the missing ones."""
import numpy as np
import pytest

from unipi_jax.envs import core, registry, suites
from unipi_jax.envs.tasks.paint_place import PaintPlaceEnv
from unipi_jax.envs.tasks.paint_place import language as L


@pytest.fixture(scope="module")
def pp():
  return registry.make("paint_place", height=24, width=32, num_blocks=3, num_bowls=2)


def test_goal_table_sizes_and_kinds(pp):
  assert PaintPlaceEnv.GOAL_KINDS == ("place", "relation") and pp.goal_size == 4
  # 8 place + 8 colours x 4 relations x 7 reference colours = 232 goals; 70% of each kind seen:
  # round(5.6) = 6 place + round(156.8) = 157 relation
  assert pp.goal_table("all").shape == (232, 4)
  assert pp.goal_table("seen").shape == (163, 4) and pp.goal_table("novel").shape == (69, 4)
  np.testing.assert_array_equal(pp.goal_table(), pp.goal_table("seen"))   # config.split
  np.testing.assert_array_equal(pp.goal_table("all")[:2], [[0, 0, -1, -1], [0, 1, -1, -1]])
  assert pp.goal_table().dtype == np.int32
  np.testing.assert_array_equal(pp.goal_kinds([[0, 1, -1, -1], [1, 0, 2, 4], [1, 3, 0, 1]]),
                                [0, 1, 1])
  assert pp.goal_kinds(pp.goal_table("novel")).sum() == 67          # 69 - 2 place goals
  with pytest.raises(ValueError, match="paint_place split 'test'"):
    pp.goal_table("test")


def test_instructions(pp):
  assert pp.instruction([1, 0, 2, 4]) == "put a red block in front of the cyan block"
  assert pp.instruction(np.array([0, 6, -1, -1])) == "put an orange block in the box"
  longest = max(len(pp.instruction(g)) for g in pp.goal_table("all"))
  assert longest == len("put an orange block in front of the yellow block") == 48 < 96


def test_demo_goals_by_hand_and_independent_of_batching(pp):
  got = pp.demo_goals(0, np.arange(8))
  rng = np.random.default_rng([0, 0, 1])           # episode 0 of seed 0
  place, rel = L.by_kind(pp.goal_table("seen"))
  pool = place if rng.random() < 0.5 else rel     # place_fraction 0.5
  np.testing.assert_array_equal(got[0], pool[rng.integers(len(pool))])
  np.testing.assert_array_equal(got[0], [0, 0, -1, -1])
  np.testing.assert_array_equal(pp.demo_goals(0, np.arange(5, 8)), got[5:])
  np.testing.assert_array_equal(got, L.sample_demo_goals(L.make_split().seen, 0.5, 0, np.arange(8)))
  novel = {tuple(g) for g in pp.goal_table("novel")}
  assert all(tuple(g) in novel for g in pp.demo_goals(0, np.arange(8), split="novel"))


def test_check_goals_names_the_bad_row(pp):
  pp.check_goals(pp.goal_table("all"))
  pp.check_goals(np.array([1, 0, 2, 4], np.int32))
  with pytest.raises(ValueError, match=r"goals of shape \(2, 3\).*expected int32\[4\] or "
                                       r"int32\[B, 4\]"):
    pp.check_goals(np.zeros((2, 3), np.int32))
  with pytest.raises(ValueError, match=r"dtype float32"):
    pp.check_goals(np.zeros((1, 4), np.float32))
  with pytest.raises(ValueError, match=r"goal row 1 = \[1, 0, 2, 0\] is not a paint_place goal"):
    pp.check_goals([[0, 1, -1, -1], [1, 0, 2, 0]])         # a block related to its own colour
  with pytest.raises(ValueError, match=r"goal row 0 = \[0, 8, -1, -1\]"):
    pp.check_goals([[0, 8, -1, -1]])                      # 8 colours: 0..7


def test_split_info_is_the_split_json(pp):
  info = pp.split_info()
  assert info == L.make_split().to_json() and len(info["seen"]) == 163


def test_bare_scene_defaults():
  assert PaintPlaceEnv.has_demos() and not core.Env.has_demos()
  assert core.Env.GOAL_KINDS == ("all",) and core.Env.PROGRESS_STAGES == ()
  env = registry.make("blocks", height=24, width=32)
  for call in (lambda: env.goal_size, lambda: env.goal_table(), lambda: env.instruction([0]),
               lambda: env.demo_goals(0, [0]), lambda: env.success(None),
               lambda: env.check_goals([[0]])):
    with pytest.raises(ValueError, match="Env has no scripted oracle"):
      call()
  np.testing.assert_array_equal(env.goal_kinds(np.zeros((3, 2))), [0, 0, 0])


def test_suites():
  assert len(suites.SUITES["cliport_train"]) == 11 and len(suites.SUITES["cliport_test"]) == 3
  assert not set(suites.CLIPORT_TRAIN) & set(suites.CLIPORT_TEST)
  assert [suites.TASK_LABELS[t] for t in suites.CLIPORT_TEST] == ["Place Bowl", "Pack Object",
                                                                   "Pack Pair"]
  assert suites.lookup("cliport_test")[0] == "put-block-in-bowl-seen-colors"
  missing = [t for t in suites.CLIPORT_TEST if t not in registry.names()]
  if missing:
    with pytest.raises(ValueError, match=f"not registered environments: .*{missing[0]}"):
      suites.resolve("cliport_test")
  assert suites.resolve("paint_place") == ("paint_place",)
  with pytest.raises(ValueError, match="is empty"):
    suites.resolve(" , ")
