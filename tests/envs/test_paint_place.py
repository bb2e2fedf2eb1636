"""Success checkers on hand-built block/box arrays (no physics)."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from unipi_jax.envs.tasks.paint_place import language as L
from unipi_jax.envs.tasks.paint_place import success as S

CFG = S.SuccessConfig(box_half=(0.09, 0.07), block_half=0.02, edge_margin=0.005, z_tol=0.01,
                      rel_margin=0.03, rel_lateral=0.03, right=(1.0, 0.0), back=(0.0, 1.0))
BOX = jnp.array([0.5, 0.1, 0.01])  # floor top at z = 0.01
REST = 0.01 + 0.02
RED, CYAN = L.COLOURS.index("red"), L.COLOURS.index("cyan")


def _check(pos, colour, goal, yaw=0.0, resting=None):
  pos = jnp.asarray(pos, jnp.float32)
  resting = jnp.ones(pos.shape[0], bool) if resting is None else jnp.asarray(resting)
  return bool(jax.jit(S.success, static_argnums=6)(pos, jnp.asarray(colour), resting, BOX,
                                                   jnp.float32(yaw), jnp.asarray(goal), CFG))


def test_box_frame_hand_computed():
  local = S.to_box_frame(jnp.array([0.5, 0.2, 0.05]), BOX, jnp.float32(np.pi / 2))
  np.testing.assert_allclose(local, [0.1, 0.0, 0.04], atol=1e-6)


def test_place_true_and_false():
  goal = L.parse("put a red block in the box")
  assert _check([[0.55, 0.12, REST]], [RED], goal)
  assert not _check([[0.55, 0.12, REST]], [CYAN], goal)                  # wrong colour
  assert not _check([[0.55, 0.12, REST]], [-1], goal)                    # unpainted
  assert not _check([[0.5, 0.1 + 0.068, REST]], [RED], goal)             # beyond y interior - margin
  assert not _check([[0.55, 0.12, REST + 0.03]], [RED], goal)            # lifted / stacked
  assert not _check([[0.55, 0.12, REST]], [RED], goal, resting=[False])  # held
  # yawed box: x extent 0.09 now lies along world y
  assert _check([[0.5, 0.1 + 0.08, REST]], [RED], goal, yaw=np.pi / 2)
  assert not _check([[0.5 + 0.08, 0.1, REST]], [RED], goal, yaw=np.pi / 2)


# (relation, displacement of the red block from the cyan block satisfying it)
CASES = [("left of", (-0.05, 0.0)), ("right of", (0.05, 0.01)),
         ("in front of", (0.0, -0.05)), ("behind", (-0.01, 0.05))]


@pytest.mark.parametrize("rel,d", CASES)
def test_relation_true_and_false(rel, d):
  goal = L.parse(f"put a red block {rel} the cyan block")
  ref = np.array([0.5, 0.1, REST])
  a = ref + np.array([d[0], d[1], 0.0])
  assert _check([a, ref], [RED, CYAN], goal)
  assert _check([ref, a], [CYAN, RED], goal)                        # block order does not matter
  mirrored = ref - np.array([d[0], d[1], 0.0])
  assert not _check([mirrored, ref], [RED, CYAN], goal)            # opposite side
  assert not _check([a, ref], [CYAN, RED], goal)                    # colours swapped
  near = ref + 0.5 * np.array([d[0], d[1], 0.0])                    # displacement <= margin 0.03
  assert not _check([near, ref], [RED, CYAN], goal)
  lateral = np.array([d[1], d[0], 0.0]) * 0.9                       # offset across the axis > 0.03
  assert not _check([a + lateral, ref], [RED, CYAN], goal)
  assert not _check([a, ref + [0, 0, 0.05]], [RED, CYAN], goal)     # reference not resting in box


def test_relation_axes_follow_camera():
  cfg = S.SuccessConfig(right=(0.0, -1.0), back=(1.0, 0.0))  # camera looking along +x
  a, b = jnp.array([0.5, 0.0, 0.0]), jnp.array([0.5, 0.06, 0.0])
  assert bool(S.relation_holds(a, b, L.RELATIONS.index("right of"), cfg))
  assert not bool(S.relation_holds(a, b, L.RELATIONS.index("left of"), cfg))
  assert bool(S.relation_holds(b, a, L.RELATIONS.index("left of"), cfg))


# ---- the env's painting, goal setup and success on hand-built states (no physics) ----

from unipi_jax.envs import core, registry, robot  # noqa: E402
from unipi_jax.envs.tasks.paint_place import env as pp  # noqa: E402
from unipi_jax.envs.tasks.paint_place import oracle as pp_oracle  # noqa: E402

BLUE = L.COLOURS.index("blue")


@pytest.fixture(scope="module")
def env():
  return registry.make("paint_place", split="all", height=24, width=32)


def _state(env, block_pos, bowl_pos, bowl_colour, attached=-1, goal=(0, 0, -1, -1),
           block_colour=None, box_pos=(0.5, 0.0, 0.0), box_yaw=0.0):
  s = env.scene
  d = env._data0
  adr = np.asarray(s.block_qpos_adr)[:, None] + np.arange(3)
  qpos = d.qpos.at[adr].set(jnp.asarray(block_pos, jnp.float32))
  mpos = d.mocap_pos.at[np.asarray(s.bowl_mocap)].set(jnp.asarray(bowl_pos, jnp.float32))
  mpos = mpos.at[s.box_mocap].set(jnp.asarray(box_pos, jnp.float32))
  mquat = d.mocap_quat.at[s.box_mocap].set(robot.yaw_quat(jnp.float32(box_yaw)))
  n = len(block_pos)
  colour = jnp.full(n, -1, jnp.int32) if block_colour is None else jnp.asarray(block_colour, jnp.int32)
  task = pp.PaintPlaceTask(goal=jnp.asarray(goal, jnp.int32), block_colour=colour,
                           bowl_colour=jnp.asarray(bowl_colour, jnp.int32), goal_bowl=jnp.int32(0),
                           pick_block=jnp.int32(1), pick_pos=jnp.zeros(3), place_pos=jnp.zeros(3),
                           progress=jnp.zeros(len(pp.PROGRESS_STAGES), bool))
  return core.EnvState(data=d.replace(qpos=qpos, mocap_pos=mpos, mocap_quat=mquat),
                       rng=jax.random.key(0), step=jnp.int32(0), attached=jnp.int32(attached),
                       attach_pos=jnp.zeros(3), attach_quat=jnp.array([1.0, 0, 0, 0]),
                       suction=jnp.bool_(False), geom_rgba=jnp.asarray(env._rgba0),
                       block_active=jnp.ones(n, bool), task=task)


def test_default_camera_axes(env):
  # camera at +x looking back at the arm: image right is +y, "behind" is -x
  np.testing.assert_allclose(env.success_cfg.right, (0.0, 1.0), atol=1e-6)
  np.testing.assert_allclose(env.success_cfg.back, (-1.0, 0.0), atol=1e-6)


def test_resting_block_in_bowl_is_painted(env):
  bowls = [(0.4, -0.2, 0.003), (0.4, 0.0, 0.003), (0.4, 0.2, 0.003)]
  blocks = [(0.4 + 0.05, 0.0, 0.02),    # outside bowl 1's disc (radius 0.045)
            (0.4 + 0.03, 0.0, 0.02),    # resting in bowl 1 -> blue
            (0.4, -0.2, 0.05),          # above bowl 0, not resting
            (0.4, 0.2, 0.02)]           # in bowl 2 but held
  state = _state(env, blocks, bowls, [RED, BLUE, CYAN], attached=3)
  paint = jax.jit(lambda s: env.task_step(s, s, jnp.zeros(7)))
  out = paint(state)
  np.testing.assert_array_equal(out.task.block_colour, [-1, BLUE, -1, -1])
  geom = env.scene.block_geom
  np.testing.assert_allclose(out.geom_rgba[geom[1], :3], L.COLOUR_RGBA[BLUE, :3])
  np.testing.assert_allclose(out.geom_rgba[geom[0], :3], L.WHITE_RGBA[:3])
  np.testing.assert_allclose(out.geom_rgba[env.scene.bowl_geom[2], :3], L.COLOUR_RGBA[CYAN, :3])
  again = paint(out.replace(attached=jnp.int32(-1)))  # released: cyan
  np.testing.assert_array_equal(again.task.block_colour, [-1, BLUE, -1, CYAN])


def test_progress_tells_a_wrong_bowl_from_the_goal_bowl(env):
  # goal: a red block in the box; block 1 released resting in the blue bowl, then in the red
  bowls = [(0.4, -0.2, 0.003), (0.4, 0.0, 0.003), (0.4, 0.2, 0.003)]
  stage = {name: k for k, name in enumerate(pp.PROGRESS_STAGES)}
  step = jax.jit(lambda s: env.task_step(s, s, jnp.zeros(7)))

  def flags(block1_xy):
    blocks = [(0.6, 0.3, 0.02), (*block1_xy, 0.02), (0.7, -0.3, 0.02), (0.7, 0.3, 0.02)]
    out = step(_state(env, blocks, bowls, [RED, BLUE, CYAN], goal=(0, RED, -1, -1)))
    return np.asarray(out.task.progress)

  wrong = flags((0.4, 0.0))     # the blue bowl
  assert wrong[stage["dipped"]] and not wrong[stage["painted"]]
  right = flags((0.4, -0.2))    # the red bowl
  assert right[stage["dipped"]] and right[stage["painted"]]
  neither = flags((0.5, 0.1))   # on the table
  assert not neither[stage["dipped"]] and not neither[stage["painted"]]


def test_choice_goals_name_each_bowl_and_drop_a_relation_to_its_own_reference(env):
  bowls = [(0.4, -0.2, 0.003), (0.4, 0.0, 0.003), (0.4, 0.2, 0.003)]
  blocks = [(0.6, 0.3, 0.02)] * 4
  choices = jax.jit(env.choice_goals)
  place = (L.PLACE, BLUE, -1, -1)
  rows, valid = choices(_state(env, blocks, bowls, [RED, BLUE, CYAN], goal=place), jnp.asarray(place))
  np.testing.assert_array_equal(rows, [[L.PLACE, RED, -1, -1], [L.PLACE, BLUE, -1, -1],
                                       [L.PLACE, CYAN, -1, -1]])
  assert valid.tolist() == [True, True, True]
  # "put a blue block left of the cyan block": painting it cyan would name its own reference
  rel = (L.RELATION, BLUE, 0, CYAN)
  rows, valid = choices(_state(env, blocks, bowls, [RED, BLUE, CYAN], goal=rel), jnp.asarray(rel))
  np.testing.assert_array_equal(rows[:, 1], [RED, BLUE, CYAN])
  np.testing.assert_array_equal(rows[:, 2:], [[0, CYAN]] * 3)
  assert valid.tolist() == [True, True, False]


def test_plan_choice_is_the_bowl_under_the_tip_while_at_the_bowl(env):
  bowls = [(0.4, -0.2, 0.003), (0.4, 0.0, 0.003), (0.4, 0.2, 0.003)]
  state = _state(env, [(0.6, 0.3, 0.02)] * 4, bowls, [RED, BLUE, CYAN])
  steps = np.arange(20) * 4 + 3        # 20 plan actions, each labelling its last control step
  # the labels of control steps 29..43 (lowered into the bowl, let go, taken again) are
  # plan actions 7..10; elsewhere the tip is over bowl 0
  tips = np.tile(np.float32([0.4, -0.2, 0.05]), (20, 1))
  tips[7:11] = [0.41, 0.19, 0.03]       # 1 cm from bowl 2
  choose = jax.jit(lambda s, t: env.plan_choice(s, t, steps))
  assert int(choose(state, jnp.asarray(tips))) == 2
  tips[7:11] = [0.4, 0.01, 0.03]
  assert int(choose(state, jnp.asarray(tips))) == 1
  with pytest.raises(ValueError, match="phases at the bowl"):
    env.plan_choice(state, jnp.asarray(tips[:5]), steps[:5])   # plan ends before the bowl
  with pytest.raises(ValueError, match="not in the oracle's schedule"):
    pp_oracle.phase_steps(("dip",))
  np.testing.assert_array_equal(pp_oracle.phase_steps(("release_paint",)), [36, 37, 38, 39])


@pytest.fixture(scope="module")
def setup_fn(env):
  """jit(vmap over keys) of the goal setup on a fixed hand-built scene, then success checks."""
  bowls = [(0.35, -0.2, 0.003), (0.35, 0.0, 0.003), (0.35, 0.2, 0.003)]
  blocks = [(0.6, -0.25, 0.02), (0.62, 0.25, 0.02), (0.65, 0.0, 0.02), (0.3, 0.28, 0.02)]
  base = _state(env, blocks, bowls, [0, 1, 2], box_pos=(0.5, 0.05, 0.0), box_yaw=0.7)
  rest = env.task_block_layout(base)
  adr1 = np.asarray(env.scene.block_qpos_adr[1]) + np.arange(3)

  def setup(key, goal):
    s = env._setup(key, base, goal, rest)
    placed = s.replace(data=s.data.replace(qpos=s.data.qpos.at[adr1].set(s.task.place_pos)),
                       task=s.task.replace(block_colour=s.task.block_colour.at[1].set(goal[1])))
    return s, env.success(s), env.success(placed)

  return jax.jit(jax.vmap(setup, in_axes=(0, None))), blocks


@pytest.mark.parametrize("text", ["put a red block in the box", "put a red block left of the cyan block",
                                  "put a red block behind the cyan block"])
def test_setup_places_reference_and_a_satisfying_target(setup_fn, env, text):
  fn, blocks = setup_fn
  goal = jnp.asarray(L.parse(text))
  s, before, after = fn(jax.random.split(jax.random.key(3), 32), goal)
  assert not before.any() and after.all()
  bc = np.asarray(s.task.bowl_colour)
  assert all(len(set(r)) == 3 for r in bc)
  np.testing.assert_array_equal(bc[np.arange(32), np.asarray(s.task.goal_bowl)], goal[1])
  relation = int(goal[0]) == L.RELATION
  np.testing.assert_array_equal(s.block_active[:, 0], relation)
  np.testing.assert_array_equal(s.task.block_colour[:, 0], int(goal[3]) if relation else -1)
  np.testing.assert_array_equal(s.task.block_colour[:, 1:], -1)
  alpha = np.asarray(s.geom_rgba[:, env.scene.block_geom[0], 3])
  np.testing.assert_array_equal(alpha, 1.0 if relation else 0.0)  # parked block is invisible
  # the oracle's block is the white block nearest to the goal bowl (bowls on a line at x = 0.35)
  bowl_y = np.asarray([-0.2, 0.0, 0.2])[np.asarray(s.task.goal_bowl)]
  cand = np.asarray(blocks[1:])
  expect = 1 + np.argmin(np.hypot(cand[None, :, 0] - 0.35, cand[None, :, 1] - bowl_y[:, None]), axis=1)
  np.testing.assert_array_equal(s.task.pick_block, expect)
  np.testing.assert_allclose(s.task.pick_pos, np.asarray(blocks)[expect], atol=1e-6)
  if not relation:  # Place: the box centre, inferable from the first frame
    np.testing.assert_allclose(s.task.place_pos[:, :2], np.broadcast_to([0.5, 0.05], (32, 2)), atol=1e-6)


def test_config_errors():
  with pytest.raises(ValueError, match="split='train'"):
    registry.make("paint_place", split="train")
  with pytest.raises(ValueError, match="relation_offset=0.2"):
    registry.make("paint_place", relation_offset=0.2)
  with pytest.raises(ValueError, match="unknown config key"):
    registry.make("paint_place", colours=3)
