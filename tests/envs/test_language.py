"""Grammar, 70/30 split and parser of the paint-and-place language."""
import numpy as np
import pytest

from unipi_jax.envs.tasks.paint_place import language as L


def test_instruction_set_size_and_round_trip():
  goals = L.all_goals()
  assert len(L.COLOURS) >= 8
  assert goals.shape == (8 + 8 * 4 * 7, 4)  # place per colour; relation per (colour, rel, other colour)
  for g in goals:
    np.testing.assert_array_equal(L.parse(L.instruction_text(g)), g)
  np.testing.assert_array_equal(L.parse("Put a red block left of the cyan block."), [1, 0, 0, 4])
  np.testing.assert_array_equal(L.parse("put a pink block in the box"), [0, 7, -1, -1])
  np.testing.assert_array_equal(L.parse("put a blue block in front of the green block"), [1, 2, 2, 1])
  assert L.instruction_text([0, 6, -1, -1]) == "put an orange block in the box"
  assert L.instruction_text([1, 0, 3, 6]) == "put a red block behind the orange block"
  np.testing.assert_array_equal(L.parse("put an orange block in the box"), [0, 6, -1, -1])


def test_split_is_70_30_per_kind_and_deterministic():
  s = L.make_split(0)
  for kind, n in ((L.PLACE, 8), (L.RELATION, 224)):
    n_seen = int((s.seen[:, 0] == kind).sum())
    n_novel = int((s.novel[:, 0] == kind).sum())
    assert n_seen + n_novel == n and abs(n_seen - 0.7 * n) <= 1
  both = np.concatenate([s.seen, s.novel])
  assert len({tuple(g) for g in both}) == len(L.all_goals())  # a partition
  again = L.make_split(0)
  np.testing.assert_array_equal(again.seen, s.seen)
  np.testing.assert_array_equal(again.novel, s.novel)
  other = L.make_split(1)
  assert {tuple(g) for g in other.seen} != {tuple(g) for g in s.seen}


@pytest.mark.parametrize("seed", range(5))
def test_every_word_is_seen(seed):
  s = L.make_split(seed)
  seen_words = {w for g in s.seen for w in L.instruction_text(g).split()}
  assert seen_words == set(L.VOCABULARY)
  assert L.covers_vocabulary(s.seen)


def test_coverage_check_rejects_missing_reference_colour():
  goals = L.all_goals()
  assert not L.covers_vocabulary(goals[~((goals[:, 0] == L.RELATION) & (goals[:, 3] == 5))])
  assert L.covers_vocabulary(goals)


def test_split_json_round_trip(tmp_path):
  s = L.make_split(3)
  L.save_split(s, str(tmp_path / "split.json"))
  back = L.load_split(str(tmp_path / "split.json"))
  np.testing.assert_array_equal(back.seen, s.seen)
  np.testing.assert_array_equal(back.novel, s.novel)
  assert back.seed == 3


@pytest.mark.parametrize("text,match", [
    ("put a magenta block in the box", "unknown word 'magenta'.*vocabulary: \\['a', 'an', 'behind'"),
    ("place a red block in the box", "unknown word 'place'"),
    ("put a red block in the box box", "fits neither"),
    ("put a red block left of the red block", "relates a red block to itself"),
    ("put a box block in the box", "'box' in instruction .* is not a colour"),
    (3, "must be a str"),
])
def test_parser_errors(text, match):
  with pytest.raises(ValueError, match=match):
    L.parse(text)
