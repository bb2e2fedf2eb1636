"""unipi_jax.eval.charts.grouped_bar_chart: bars, the paper's ticks, labels and bad input."""
import numpy as np
import pytest

from unipi_jax.eval import charts


def test_bars_and_marks_land_where_computed_by_hand():
  img = charts.grouped_bar_chart({"a": [0.5, None], "b": [1.0, 0.0]}, height=200, bar=10, gap=14,
                                 margin=16, marks={"a": [0.25, None], "b": [None, 0.75]})
  # width: 2 margins + 2 groups of 2 bars + one gap; height: the plot and 2 margins
  assert img.shape == (232, 2 * 16 + 2 * 20 + 14, 3)
  py = lambda v: 16 + int(round((1 - v) * 199))
  blue, orange = charts.COLOURS[0], charts.COLOURS[1]
  assert tuple(img[py(0.5) + 1, 18]) == blue and tuple(img[py(0.5) - 1, 18]) == (255, 255, 255)
  assert tuple(img[py(0.25), 18]) == (0, 0, 0)            # the mark across bar 0 of "a"
  assert tuple(img[py(0.25) + 3, 18]) == blue
  assert tuple(img[py(0.0) - 2, 16 + 10 + 2]) == (170, 170, 170)   # None: a grey stub
  xb = 16 + 20 + 14                                        # group "b"
  assert tuple(img[py(1.0) + 1, xb + 2]) == blue
  assert tuple(img[py(0.75), xb + 12]) == (0, 0, 0)       # a mark above a zero bar
  assert tuple(img[py(0.75) + 5, xb + 12]) == (255, 255, 255)
  assert tuple(img[py(0.5), xb + 12]) != orange


def test_labels_add_names_ticks_and_a_legend_around_the_same_bars():
  groups = {"state_bc": [0.1, 0.2], "unipi": [0.5, 0.4]}
  bare = charts.grouped_bar_chart(groups)
  img = charts.grouped_bar_chart(groups, labels=True, legend=["seen", "novel"])
  assert img.shape[0] > bare.shape[0] and img.shape[1] > bare.shape[1]
  ink = lambda region: int((region.min(axis=-1) < 128).sum())
  assert ink(img[:14, 40:]) > 0                 # the legend line on top
  assert ink(img[-40:, 40:]) > 0                # the groups' names under the axis
  assert ink(img[:, :30]) > 0                   # the 0-100% ticks on the left


def test_bad_legend_and_marks_are_named():
  with pytest.raises(ValueError, match="legend has 1 names for 2 bars"):
    charts.grouped_bar_chart({"a": [0.1, 0.2]}, labels=True, legend=["x"])
  with pytest.raises(ValueError, match=r"marks \['b'\]"):
    charts.grouped_bar_chart({"a": [0.1, 0.2]}, marks={"b": [0.1, 0.2]})
  with pytest.raises(ValueError, match=r"marks \['a'\]"):
    charts.grouped_bar_chart({"a": [0.1, 0.2]}, marks={"a": [0.1]})
