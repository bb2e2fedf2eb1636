"""CLIPort's twenty kit shapes, built from primitives (CLIPort loads them as meshes).

Every shape is 2 cm tall with a flat top, its footprint 5-7 cm across (at
48x64 each covers well over 16 px), centred on its body origin, and keeps the
rotational symmetry CLIPort assigns it (`SYMMETRY`, radians; 0 = any turn).
Letters are strokes of 1.2 cm wide bars; the triangle, diamond and pentagon
are outlines of bars (a box cannot make a solid triangle), the ring an
octagon of bars, the flower and heart discs, the hexagon three crossed boxes.
Parts are visual (`collide=False`): a kit slot collides through one
invisible proxy box (see `env.kit_slot`).
"""
import numpy as np

from unipi_jax.envs import scene
from unipi_jax.envs.scene import Part

HZ = 0.01      # half height of every shape (m)
W = 0.012      # stroke width (m)

NAMES = ("letter R shape", "letter A shape", "triangle", "square", "plus", "letter T shape",
         "diamond", "pentagon", "rectangle", "flower", "star", "circle", "letter G shape",
         "letter V shape", "letter E shape", "letter L shape", "ring", "hexagon", "heart",
         "letter M shape")
TAU = 2 * np.pi
SYMMETRY = (TAU, TAU, TAU / 3, np.pi / 2, np.pi / 2, TAU, np.pi, TAU / 5, np.pi, np.pi / 2, TAU / 5, 0.0,
            TAU, TAU, TAU, TAU, 0.0, TAU / 6, TAU, TAU)
TRAIN = tuple(range(14))   # CLIPort's train_set
TEST = tuple(range(14, 20))  # CLIPort's test_set


def _seg(p0, p1, w=W, hz=HZ, z=0.0):
  """A bar from p0 to p1 (xy), w wide, with square ends reaching w/2 past both points."""
  p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
  d = p1 - p0
  c = (p0 + p1) / 2
  return Part("box", (float(np.linalg.norm(d) / 2 + w / 2), w / 2, hz), pos=(float(c[0]), float(c[1]), z),
              euler=(0.0, 0.0, float(np.arctan2(d[1], d[0]))), collide=False)


def _poly(points, w=W, hz=HZ, z=0.0):
  return [_seg(points[i], points[(i + 1) % len(points)], w, hz, z) for i in range(len(points))]


def _ngon(n, r, start=np.pi / 2):
  return [(r * np.cos(start + k * TAU / n), r * np.sin(start + k * TAU / n)) for k in range(n)]


def _box(hx, hy, x=0.0, y=0.0, yaw=0.0, hz=HZ, z=0.0):
  return Part("box", (hx, hy, hz), pos=(x, y, z), euler=(0.0, 0.0, yaw), collide=False)


def _disc(r, x=0.0, y=0.0, hz=HZ, z=0.0):
  return Part("cylinder", (r, hz), pos=(x, y, z), collide=False)


def _strokes(segs, hz, z):
  return [_seg(a, b, hz=hz, z=z) for a, b in segs]


def parts(index, hz=HZ, z=0.0, step=0.0004):
  """tuple of Part of shape `index` (centred), `hz` half height, centred at height z.

  Part k's top face lies k * `step` below the first part's (its bottom stays level), so no two
  overlapping parts have coplanar tops and both renderers agree which one a pixel shows.
  """
  s = lambda segs: _strokes(segs, hz, z)
  b = lambda *a, **k: _box(*a, hz=hz, z=z, **k)
  d = lambda *a, **k: _disc(*a, hz=hz, z=z, **k)
  build = {
      0: lambda: s([((-.02, -.03), (-.02, .03)), ((-.02, .03), (.015, .03)), ((.015, .03), (.015, 0)),
                    ((.015, 0), (-.02, 0)), ((-.004, 0), (.02, -.03))]),
      1: lambda: s([((-.022, -.03), (0, .03)), ((0, .03), (.022, -.03)), ((-.011, -.006), (.011, -.006))]),
      2: lambda: _poly(_ngon(3, .034), hz=hz, z=z),
      3: lambda: [b(.025, .025)],
      4: lambda: [b(.032, .009), b(.009, .032)],
      5: lambda: s([((-.026, .03), (.026, .03)), ((0, .03), (0, -.03))]),
      6: lambda: _poly([(.029, 0), (0, .02), (-.029, 0), (0, -.02)], hz=hz, z=z),
      7: lambda: _poly(_ngon(5, .032), hz=hz, z=z),
      8: lambda: [b(.033, .02)],
      9: lambda: [d(.012)] + [d(.013, .018 * np.cos(a), .018 * np.sin(a)) for a in np.arange(4) * np.pi / 2],
      10: lambda: [_seg((0, 0), p, hz=hz, z=z) for p in _ngon(5, .032)],
      11: lambda: [d(.03)],
      12: lambda: s([((-.02, -.03), (-.02, .03)), ((-.02, .03), (.02, .03)), ((-.02, -.03), (.02, -.03)),
                     ((.02, -.03), (.02, 0)), ((.02, 0), (.004, 0))]),
      13: lambda: s([((-.022, .03), (0, -.03)), ((0, -.03), (.022, .03))]),
      14: lambda: s([((-.02, -.03), (-.02, .03)), ((-.02, .03), (.02, .03)), ((-.02, 0), (.015, 0)),
                     ((-.02, -.03), (.02, -.03))]),
      15: lambda: s([((-.015, .03), (-.015, -.03)), ((-.015, -.03), (.02, -.03))]),
      16: lambda: _poly(_ngon(8, .028, start=np.pi / 8), w=.01, hz=hz, z=z),
      17: lambda: [b(.028, .028 * np.tan(np.pi / 6), yaw=a) for a in (0.0, np.pi / 3, 2 * np.pi / 3)],
      18: lambda: [d(.016, -.012, .01), d(.016, .012, .01), b(.02, .02, 0, -.004, yaw=np.pi / 4)],
      19: lambda: s([((-.026, -.03), (-.026, .03)), ((-.026, .03), (0, 0)), ((0, 0), (.026, .03)),
                     ((.026, .03), (.026, -.03))]),
  }
  if index not in build:
    raise ValueError(f"kit shape index {index}: expected 0..{len(NAMES) - 1}")
  ps = scene.centred(tuple(build[index]()))
  return tuple(Part(p.kind, p.size[:-1] + (hz - k * step / 2,), pos=(p.pos[0], p.pos[1], z - k * step / 2),
                    euler=p.euler, collide=False) for k, p in enumerate(ps))
