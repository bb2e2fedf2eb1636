"""A named object set built from MuJoCo primitives, split seen / unseen like CLIPort's.

CLIPort packs Google Scanned Objects (56 meshes with textures). Those meshes
are not available here, so this module defines `SHAPES`: 24 named objects,
each a few primitive `scene.Part`s with fixed colours (an L block, a mug, a
hammer, a hex nut, ...). Every object is 4 cm tall (`HEIGHT`) with a flat top,
so the suction tip meets each object's top at the same height and one
invisible collision proxy serves all of them (see `variant_slot`); every
footprint spans at least 4 cm in both directions, so at 48x64 each object
covers at least 16 px (tested on rendered scenes).

The split follows CLIPort's for its google objects: a "seen-google-objects"
task draws from all names in every mode; an "unseen-google-objects" task draws
from `UNSEEN_TRAIN` in mode "train" and from the disjoint `UNSEEN_TEST` in
modes "val" and "test" (CLIPort: 37 and 19 of its 56 names; here 16 and 8 of 24).

Only boxes, spheres and capsules may collide in MJX (FACTS.md), and here no
part collides at all: the object's physics is its slot's proxy box.
"""
import dataclasses

import numpy as np

from unipi_jax.envs import scene
from unipi_jax.envs.scene import Part

HEIGHT = 0.04
H = HEIGHT / 2
PROXY_HALF = (0.015, 0.015, H)  # the invisible box every object slot rests and collides on
MODES = ("train", "val", "test")


def _rgba(c):
  return tuple(float(v) / 255.0 for v in c) + (1.0,)


def _box(hx, hy, x=0.0, y=0.0, c=(200, 200, 200), hz=H, z=0.0, yaw=0.0):
  return Part("box", (hx, hy, hz), pos=(x, y, z), euler=(0.0, 0.0, yaw), collide=False, rgba=_rgba(c))


def _cyl(r, x=0.0, y=0.0, c=(200, 200, 200), hz=H, z=0.0):
  return Part("cylinder", (r, hz), pos=(x, y, z), collide=False, rgba=_rgba(c))


def _sphere(r, x=0.0, y=0.0, c=(200, 200, 200), z=0.0):
  return Part("sphere", (r,), pos=(x, y, z - H + r), collide=False, rgba=_rgba(c))


def _capsule_x(r, half_len, x=0.0, y=0.0, c=(200, 200, 200), yaw=0.0, z=None):
  z = r - H if z is None else z
  return Part("capsule", (r, half_len), pos=(x, y, z), euler=(0.0, np.pi / 2, yaw), collide=False,
              rgba=_rgba(c))


def _ellipsoid(rx, ry, c=(200, 200, 200), rz=H):
  return Part("ellipsoid", (rx, ry, rz), collide=False, rgba=_rgba(c))


RED, BLUE, GREEN, YELLOW = (214, 40, 40), (40, 90, 200), (40, 150, 60), (235, 200, 40)
ORANGE, PURPLE, CYAN, PINK = (240, 130, 30), (130, 60, 170), (50, 190, 200), (240, 120, 170)
WHITE, GRAY, BLACK, BROWN = (240, 240, 235), (130, 130, 135), (35, 35, 40), (130, 85, 50)

_PARTS = {
    "wooden block": [_box(0.032, 0.022, c=(190, 140, 80))],
    "red cube": [_box(0.022, 0.022, c=RED)],
    "blue cylinder": [_cyl(0.024, c=BLUE)],
    "yellow egg": [_ellipsoid(0.03, 0.024, c=YELLOW)],
    "green capsule": [_capsule_x(H, 0.018, c=GREEN)],
    "orange l block": [_box(0.012, 0.032, x=-0.02, c=ORANGE), _box(0.02, 0.012, x=0.012, y=-0.02, c=ORANGE)],
    "purple t block": [_box(0.034, 0.012, y=0.02, c=PURPLE), _box(0.012, 0.02, y=-0.012, c=PURPLE)],
    "cyan square frame": [_box(0.03, 0.007, y=0.023, c=CYAN), _box(0.03, 0.007, y=-0.023, c=CYAN),
                          _box(0.007, 0.016, x=0.023, c=CYAN), _box(0.007, 0.016, x=-0.023, c=CYAN)],
    "pink plus": [_box(0.032, 0.011, c=PINK), _box(0.011, 0.032, c=PINK)],
    "white mug": [_cyl(0.022, c=WHITE), _box(0.01, 0.006, x=0.028, c=WHITE, hz=0.012)],
    "gray hammer": [_box(0.036, 0.007, x=-0.006, c=BROWN, hz=0.007, z=-H + 0.007),
                    _box(0.01, 0.024, x=0.03, c=GRAY)],
    "black dumbbell": [_sphere(H, x=-0.024, c=BLACK), _sphere(H, x=0.024, c=BLACK),
                       _capsule_x(0.007, 0.02, c=GRAY, z=0.0)],
    "red mushroom": [_cyl(0.011, c=WHITE, hz=0.012, z=-H + 0.012),
                     Part("ellipsoid", (0.026, 0.026, 0.014), pos=(0.0, 0.0, H - 0.014), collide=False,
                          rgba=_rgba(RED))],
    "blue u block": [_box(0.03, 0.01, y=-0.02, c=BLUE), _box(0.01, 0.014, x=-0.02, y=0.014, c=BLUE),
                     _box(0.01, 0.014, x=0.02, y=0.014, c=BLUE)],
    "green pill box": [_ellipsoid(0.034, 0.024, c=GREEN)],
    "yellow bridge": [_box(0.034, 0.02, z=H - 0.006, hz=0.006, c=YELLOW),
                      _box(0.008, 0.02, x=-0.026, z=-0.006, hz=0.014, c=YELLOW),
                      _box(0.008, 0.02, x=0.026, z=-0.006, hz=0.014, c=YELLOW)],
    "orange barrel": [_cyl(0.023, c=ORANGE), _cyl(0.024, c=BROWN, hz=0.003, z=0.01),
                      _cyl(0.024, c=BROWN, hz=0.003, z=-0.01)],
    "purple z block": [_box(0.016, 0.01, x=-0.016, y=0.016, c=PURPLE), _box(0.01, 0.016, c=PURPLE),
                       _box(0.016, 0.01, x=0.016, y=-0.016, c=PURPLE)],
    "white domino": [_box(0.036, 0.02, c=WHITE, hz=H - 0.001, z=-0.001),
                     _box(0.0015, 0.018, c=BLACK, hz=0.0015, z=H - 0.0015)],
    "gray hex nut": [_box(0.024, 0.0139, yaw=a, c=GRAY) for a in (0.0, np.pi / 3, 2 * np.pi / 3)],
    "pink flower": [_sphere(0.012, c=YELLOW, z=H - 0.012)] + [
        _cyl(0.013, x=0.018 * np.cos(a), y=0.018 * np.sin(a), c=PINK) for a in np.arange(4) * np.pi / 2],
    "cyan arrow": [_box(0.022, 0.008, x=-0.012, c=CYAN), _box(0.017, 0.017, x=0.014, yaw=np.pi / 4, c=CYAN)],
    "brown crate": [_box(0.026, 0.026, c=BROWN, hz=H - 0.001, z=-0.001),
                    _box(0.027, 0.004, c=(90, 55, 30), hz=0.0015, z=H - 0.0015),
                    _box(0.004, 0.027, c=(90, 55, 30), hz=0.0015, z=H - 0.0015)],
    "black sneaker": [_ellipsoid(0.036, 0.02, c=BLACK, rz=0.012),
                      _box(0.036, 0.02, c=WHITE, hz=0.008, z=-H + 0.008),
                      _box(0.012, 0.014, x=-0.02, c=BLACK, hz=0.012, z=0.008)],
}


def _fit(name, parts):
  """Centres the parts' bounding box and checks the object standard (height, footprint)."""
  parts = scene.centred(tuple(parts))
  lo, hi = scene.parts_bbox(parts)
  size = hi - lo
  if abs(size[2] - HEIGHT) > 1e-6 or min(size[:2]) < 0.04 - 1e-6 or max(size[:2]) > 0.09:
    raise AssertionError(f"object {name!r}: bounding box {size.round(4)}; expected height {HEIGHT}, "
                         "footprint 4-9 cm")
  return parts


SHAPES = {name: scene.ObjectShape(name=name, parts=_fit(name, p), mass=0.05) for name, p in _PARTS.items()}
NAMES = tuple(SHAPES)
UNSEEN_TEST = ("orange l block", "cyan square frame", "white mug", "red mushroom", "yellow bridge",
               "purple z block", "pink flower", "black sneaker")
UNSEEN_TRAIN = tuple(n for n in NAMES if n not in UNSEEN_TEST)
OBJECT_SETS = ("seen", "unseen")


def object_names(object_set, mode):
  """Names a task of `object_set` ("seen" / "unseen", from its name) draws from in `mode`."""
  if object_set not in OBJECT_SETS:
    raise ValueError(f"object_set={object_set!r}: expected one of {OBJECT_SETS}")
  if mode not in MODES:
    raise ValueError(f"mode={mode!r}: expected one of {MODES}")
  if object_set == "seen":
    return NAMES
  return UNSEEN_TRAIN if mode == "train" else UNSEEN_TEST


@dataclasses.dataclass(frozen=True)
class VariantSlot:
  """One block slot able to show any of several objects (one at a time).

  The slot's ObjectShape holds the invisible proxy box (`PROXY_HALF`, the only
  colliding part) and then every object's parts, all visual. An episode shows
  object v by giving alpha 1 to parts `ranges[v][0] <= k < ranges[v][1]` of the
  slot and 0 to the rest (`part_alpha`).

  Attributes:
    shape: the slot's scene.ObjectShape.
    names: the objects it can show, in order.
    ranges: (start, stop) part indices of each object within shape.parts.
  """
  shape: scene.ObjectShape
  names: tuple
  ranges: tuple

  def part_alpha(self):
    """float32[len(names), len(shape.parts)]: alpha of every part when showing object v."""
    a = np.zeros((len(self.names), len(self.shape.parts)), np.float32)
    for v, (lo, hi) in enumerate(self.ranges):
      a[v, lo:hi] = 1.0
    return a


def variant_slot(names, mass=0.05):
  """A VariantSlot for objects `names` (all HEIGHT tall, so one proxy rests all of them)."""
  parts = [Part("box", PROXY_HALF, collide=True, visible=False, rgba=(0.5, 0.5, 0.5, 0.0))]
  ranges = []
  for n in names:
    if n not in SHAPES:
      raise ValueError(f"unknown object {n!r}; expected one of {NAMES}")
    ranges.append((len(parts), len(parts) + len(SHAPES[n].parts)))
    parts += list(SHAPES[n].parts)
  shape = scene.ObjectShape(name="slot[" + ",".join(names) + "]", parts=tuple(parts), mass=mass)
  return VariantSlot(shape=shape, names=tuple(names), ranges=tuple(ranges))


def footprint_half(name):
  """(hx, hy) half extents of object `name`'s footprint."""
  e = SHAPES[name].extents
  return e[0], e[1]
