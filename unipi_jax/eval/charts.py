"""Small charts as PNG images, drawn with numpy (no plotting library, no font files).

`line_chart_png` draws success rates against a shared x axis (e.g. training
time), one polyline per series; the Markdown beside the PNG names the series and
gives the numbers, so nothing needs to be read off the picture exactly.
`grouped_bar_chart` draws one group of bars per table row, with `labels` (the rows'
names under their groups, percent ticks and a legend) in PIL's built-in bitmap font.
"""
from __future__ import annotations

from typing import Mapping, Sequence

import numpy as np

from unipi_jax import atomic

# one colour per series, in order (blue, orange, green, red, purple, brown)
COLOURS = ((40, 100, 200), (230, 130, 30), (40, 160, 70), (200, 50, 50), (130, 80, 180),
           (140, 90, 60))


def _line(img, p0, p1, colour, width=2):
  """Draws the segment p0 -> p1 ((x, y) pixel floats) into img, `width` px thick."""
  n = int(max(abs(p1[0] - p0[0]), abs(p1[1] - p0[1]))) + 1
  xs = np.linspace(p0[0], p1[0], n)
  ys = np.linspace(p0[1], p1[1], n)
  h, w = img.shape[:2]
  for dy in range(-(width // 2), width - width // 2):
    for dx in range(-(width // 2), width - width // 2):
      yy = np.clip(np.round(ys).astype(int) + dy, 0, h - 1)
      xx = np.clip(np.round(xs).astype(int) + dx, 0, w - 1)
      img[yy, xx] = colour


def line_chart(x: Sequence[float], series: Mapping[str, Sequence[float]], *, width: int = 360,
               height: int = 200, margin: int = 16, x_max: float | None = None) -> np.ndarray:
  """uint8[H, W, 3]: every series (values in [0, 1]) against x, with a point marker at each x.

  The y axis spans [0, 1] with grey grid lines every 0.25; the x axis spans
  [0, x_max] (default: the largest x), with a grey tick at every x. Series are
  coloured by `COLOURS` in their order.
  """
  x = np.asarray(x, float)
  if x.ndim != 1 or not len(x) or np.any(x < 0):
    raise ValueError(f"x={x.tolist()}; expected a non-empty list of values >= 0")
  for name, ys in series.items():
    if len(ys) != len(x):
      raise ValueError(f"series {name!r} has {len(ys)} values for {len(x)} x positions")
  x_max = float(x_max if x_max is not None else x.max()) or 1.0
  img = np.full((height + 2 * margin, width + 2 * margin, 3), 255, np.uint8)
  px = lambda v: margin + v / x_max * (width - 1)
  py = lambda v: margin + (1.0 - float(np.clip(v, 0.0, 1.0))) * (height - 1)
  for k in range(5):
    img[int(round(py(k / 4))), margin:margin + width] = (210, 210, 210)
  for v in x:
    img[margin:margin + height, int(round(px(v)))] = (230, 230, 230)
  img[margin + height - 1, margin:margin + width] = 0
  img[margin:margin + height, margin] = 0
  for i, ys in enumerate(series.values()):
    colour = COLOURS[i % len(COLOURS)]
    pts = [(px(a), py(b)) for a, b in zip(x, np.nan_to_num(np.asarray(ys, float)))]
    for p0, p1 in zip(pts[:-1], pts[1:]):
      _line(img, p0, p1, colour)
    for cx, cy in pts:
      img[int(round(cy)) - 3:int(round(cy)) + 4, int(round(cx)) - 3:int(round(cx)) + 4] = colour
  return img


def png_bytes(img: np.ndarray) -> bytes:
  import io

  import imageio.v2 as imageio
  out = io.BytesIO()
  imageio.imwrite(out, np.asarray(img, np.uint8), format="png")
  return out.getvalue()


def write_line_chart(path: str, x, series, **kwargs) -> np.ndarray:
  """Writes `line_chart(x, series, **kwargs)` to `path` as a PNG (atomic); returns the image."""
  img = line_chart(x, series, **kwargs)
  atomic.write_bytes(path, png_bytes(img))
  return img


def grouped_bar_chart(groups: Mapping[str, Sequence[float]], *, height: int = 200, bar: int = 10,
                      gap: int = 14, margin: int = 16, labels: bool = False,
                      legend: Sequence[str] = (),
                      marks: Mapping[str, Sequence[float | None]] | None = None) -> np.ndarray:
  """uint8[H, W, 3]: one group of bars per entry (values in [0, 1], None drawn as a grey stub),
  bar i of every group coloured `COLOURS[i]`, groups left to right in order; grey grid lines
  every 0.25. With `labels`, each group's name is written under it (wrapped), the grid lines
  are marked 0-100% on the left, and `legend` names bar i beside a swatch of its colour on top.
  `marks` (the same keys and counts, e.g. the paper's numbers) draws a black tick across bar i
  at its mark, where the mark is not None."""
  sizes = {len(v) for v in groups.values()}
  if len(sizes) != 1 or not groups:
    raise ValueError(f"groups have {sorted(sizes)} bars each; expected one common non-zero count")
  n = sizes.pop()
  if legend and len(legend) != n:
    raise ValueError(f"legend has {len(legend)} names for {n} bars a group")
  marks = marks or {}
  bad = [k for k, v in marks.items() if k not in groups or len(v) != n]
  if bad:
    raise ValueError(f"marks {bad}: expected a key of groups with {n} values each")
  if labels:
    gap = max(gap, 8 * 6 + 6 - n * bar)           # room for about 8 characters under a group
  left = margin + (30 if labels else 0)            # the tick labels
  top = margin + (14 if labels and legend else 0)  # the legend line
  lines = max(len(_wrap(name, gap + n * bar)) for name in groups) if labels else 0
  below = lines * 11 + 4 if labels else 0          # the groups' names, wrapped
  width = left + margin + len(groups) * (n * bar + gap) - gap
  if labels:
    width = max(width, left + margin + sum(23 + 6 * len(name) for name in legend))
  img = np.full((height + top + margin + below, width, 3), 255, np.uint8)
  py = lambda v: top + int(round((1.0 - float(np.clip(v, 0.0, 1.0))) * (height - 1)))
  for k in range(5):
    img[py(k / 4), left:] = (210, 210, 210)
  for g, (name, values) in enumerate(groups.items()):
    x0 = left + g * (n * bar + gap)
    for i, v in enumerate(values):
      xs = slice(x0 + i * bar, x0 + (i + 1) * bar - 1)
      if v is None:
        img[top + height - 4:top + height, xs] = (170, 170, 170)
      else:
        img[py(v):top + height, xs] = COLOURS[i % len(COLOURS)]
      mark = marks.get(name, [None] * n)[i]
      if mark is not None:
        y = py(mark)
        img[max(y - 1, 0):y + 1, x0 + i * bar - 1:x0 + (i + 1) * bar] = 0
  img[top + height - 1, left:] = 0
  if labels:
    img = _label_bars(img, groups, legend, left=left, top=top, height=height, py=py,
                      group_width=n * bar + gap)
  return img


def _wrap(name, group_width):
  """A group's name in lines of PIL's 6-pixel characters that fit under its group (4 at most)."""
  import textwrap
  return textwrap.wrap(str(name).replace("_", " "), max(4, (group_width - 4) // 6))[:4]


def _label_bars(img, groups, legend, *, left, top, height, py, group_width):
  from PIL import Image, ImageDraw, ImageFont
  font = ImageFont.load_default()
  pil = Image.fromarray(img)
  draw = ImageDraw.Draw(pil)
  for k in range(5):
    draw.text((2, py(k / 4) - 5), f"{25 * k}%", fill=(90, 90, 90), font=font)
  for g, name in enumerate(groups):
    for j, line in enumerate(_wrap(name, group_width)):
      draw.text((left + g * group_width, top + height + 3 + 11 * j), line, fill=(0, 0, 0),
                font=font)
  x = left
  for i, name in enumerate(legend):
    draw.rectangle((x, 3, x + 8, 11), fill=COLOURS[i % len(COLOURS)])
    draw.text((x + 11, 2), name, fill=(0, 0, 0), font=font)
    x += 23 + 6 * len(name)
  return np.asarray(pil)


def write_grouped_bar_chart(path: str, groups, **kwargs) -> np.ndarray:
  """Writes `grouped_bar_chart(groups, **kwargs)` to `path` as a PNG (atomic); returns it."""
  img = grouped_bar_chart(groups, **kwargs)
  atomic.write_bytes(path, png_bytes(img))
  return img
