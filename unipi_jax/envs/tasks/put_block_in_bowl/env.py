"""CLIPort's put-block-in-bowl, seen and unseen colours.

"put the {pick} blocks in a {place} bowl": every block of the pick colour must
rest in a bowl of the place colour, each block in a different bowl.

Scene (CLIPort: 1-3 bowls of the place colour, 1..n_bowls blocks of the pick
colour, 6 distractors, each a block or a bowl, in colours the instruction does
not name). Here: 1-2 goal bowls and 1..n_bowls goal blocks (4 cm cubes, as in
CLIPort), 3 distractor blocks and 2 distractor bowls whose colours are drawn,
distinct, from the 9 of the 11 Ravens colours the instruction does not name
(as in CLIPort, distractors may take colours of the other split). Bowls are
flat 9 cm discs (CLIPort: 12 cm bowl meshes); unused slots are parked off the
table. Every pose is random each episode.

Where this differs from CLIPort (also in BUILD.md, "The CLIPort suite: where
we differ"): at most two goal blocks and two goal bowls (an episode holds two
pick-and-places in 80 control steps); 5 distractors instead of 6, fixed 3
blocks + 2 bowls instead of a coin flip each; bowls are visual discs (blocks
rest on the table inside them); success asks the block centre within
`pos_eps` = 3 cm of the bowl centre (CLIPort: 5 cm with its larger bowls) and
resting on the table, and no two goal blocks in one bowl.

Oracle rule (from the first frame and the text): the goal block and goal bowl
nearest to each other form the first pick; a second goal block goes to the
other goal bowl. The block is released at the bowl centre.
"""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from unipi_jax.envs.tasks.cliport import base, colours
from unipi_jax.envs.tasks.put_block_in_bowl import language

N_GOAL = 2          # goal block slots 0, 1 and goal bowl slots 0, 1
N_BLOCKS, N_BOWLS = 5, 4


@dataclasses.dataclass(frozen=True)
class PutBlockInBowlConfig(base.CliportConfig):
  """CliportConfig plus the task's fields.

  Attributes:
    colour_set: "seen" or "unseen" (from the task name; see cliport.colours).
    pos_eps: a block is in a bowl when its centre is this close to the bowl centre (m).
  """
  num_blocks: int = N_BLOCKS
  num_bowls: int = N_BOWLS
  colour_set: str = "unseen"
  pos_eps: float = 0.03

  def validate(self):
    super().validate()
    if self.num_blocks != N_BLOCKS or self.num_bowls != N_BOWLS:
      raise ValueError(f"put-block-in-bowl needs num_blocks={N_BLOCKS} and num_bowls={N_BOWLS} "
                       f"(got {self.num_blocks}, {self.num_bowls})")
    if self.objects:
      raise ValueError("put-block-in-bowl uses uniform cubes; expected objects=()")


class PutBlockInBowlEnv(base.CliportEnv):
  """Put the blocks of one colour into bowls of another (see the module docstring)."""
  config_cls = PutBlockInBowlConfig
  goal_size = language.GOAL_SIZE

  def _goal_table(self, split):
    return language.goal_table(self.config.colour_set, split)

  def _goal_doc(self):
    names = sorted({colours.NAMES[i] for i in self._goals.ravel()})
    return f"[pick colour, place colour], two different indices into colours.NAMES of {names}"

  def instruction(self, goal):
    """CLIPort's text of a goal int[2]."""
    return language.instruction(goal)

  def task_setup(self, rng, state, layout, goal):
    s = self.scene
    k_n, k_m, k_col = jax.random.split(rng, 3)
    n_bowls = jax.random.randint(k_m, (), 1, N_GOAL + 1)
    n_blocks = jax.random.randint(k_n, (), 1, n_bowls + 1)
    others = jnp.asarray(np.arange(len(colours.NAMES)), jnp.int32)
    keep = (others != goal[0]) & (others != goal[1])
    others = others[jnp.argsort(~keep)][:len(colours.NAMES) - 2]  # the 9 unnamed colours
    others = jax.random.permutation(k_col, others)
    block_colour = jnp.concatenate([jnp.full(N_GOAL, goal[0]), others[:N_BLOCKS - N_GOAL]])
    bowl_colour = jnp.concatenate([jnp.full(N_GOAL, goal[1]), others[3:3 + N_BOWLS - N_GOAL]])
    active = jnp.arange(N_BLOCKS) >= 0
    active = active.at[1].set(n_blocks > 1)
    bowl_active = jnp.ones(N_BOWLS, bool).at[1].set(n_bowls > 1)
    park = jnp.asarray(s.park_bowl_pos, jnp.float32).reshape(-1, 3)
    layout = dict(layout, bowl_pos=jnp.where(bowl_active[:, None], layout["bowl_pos"], park))
    state = self.apply_layout(state.replace(block_active=active), layout)
    rgba = self.paint_blocks(state.geom_rgba, block_colour)
    bowl_geom = np.asarray(s.bowl_geom, int)
    rgba = rgba.at[bowl_geom, :3].set(self._colour_rgb[bowl_colour])
    rgba = rgba.at[bowl_geom, 3].set(bowl_active.astype(jnp.float32))
    # plan: the nearest (goal block, goal bowl) pair first, then the other block to the other bowl
    blocks, bowls = layout["block_pos"][:N_GOAL], layout["bowl_pos"][:N_GOAL]
    d = jnp.linalg.norm(blocks[:, None, :2] - bowls[None, :, :2], axis=-1)
    d = jnp.where(active[:N_GOAL, None] & bowl_active[None, :N_GOAL], d, jnp.inf)
    first = jnp.argmin(d)
    b0, w0 = first // N_GOAL, first % N_GOAL
    pick = jnp.stack([b0, jnp.where(n_blocks > 1, 1 - b0, -1)]).astype(jnp.int32)
    bowl = jnp.stack([w0, 1 - w0])
    place = jnp.concatenate([bowls[bowl, :2], jnp.full((2, 1), float(self._half[0, 2]))], axis=1)
    task = self.make_task(goal, pick, blocks[jnp.maximum(pick, 0)], place, jnp.zeros(2), block_colour,
                          {"bowl_colour": bowl_colour.astype(jnp.int32), "bowl_active": bowl_active})
    return state.replace(task=task, geom_rgba=rgba)

  # ---- success --------------------------------------------------------------

  def _in_bowls(self, state):
    """bool[N, M]: block i rests on the table with its centre within pos_eps of bowl j."""
    pos = self.block_pos(state)
    bowls = state.data.mocap_pos[np.asarray(self.scene.bowl_mocap)]
    d = jnp.linalg.norm(pos[:, None, :2] - bowls[None, :, :2], axis=-1)
    return (d <= self.config.pos_eps) & self.on_table(state)[:, None]

  def _goal_bowls(self, state):
    t = state.task
    return t.extra["bowl_active"] & (t.extra["bowl_colour"] == t.goal[1])

  def pick_done(self, state):
    """bool[2]: each planned block rests in some bowl of the place colour."""
    t = state.task
    ok = jnp.any(self._in_bowls(state) & self._goal_bowls(state)[None], axis=1)
    return jnp.where(t.pick >= 0, ok[jnp.maximum(t.pick, 0)], True)

  def success(self, state):
    """bool[]: every active block of the pick colour rests in its own bowl of the place colour."""
    t = state.task
    target = state.block_active & (t.colour == t.goal[0])
    inb = self._in_bowls(state) & self._goal_bowls(state)[None] & target[:, None]
    each = jnp.all(jnp.where(target, jnp.any(inb, axis=1), True))
    distinct = jnp.all(jnp.sum(inb, axis=0) <= 1)
    return each & distinct & jnp.any(target)


PutBlockInBowlUnseenColours = base.variant(
    PutBlockInBowlEnv, "PutBlockInBowlUnseenColours",
    "put-block-in-bowl-unseen-colors: train colours in mode 'train', eval colours otherwise",
    colour_set="unseen")
PutBlockInBowlSeenColours = base.variant(
    PutBlockInBowlEnv, "PutBlockInBowlSeenColours",
    "put-block-in-bowl-seen-colors: the train colours in every mode", colour_set="seen")
