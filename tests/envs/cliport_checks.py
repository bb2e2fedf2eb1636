"""Checks shared by the CLIPort task tests: oracle episodes, renderer parity, pixel sizes."""
import copy

import jax
import numpy as np

from test_render import _parity

LENGTH = 80


def oracle_episodes(env, keys, goals=None):
  """(success bool[B], progress bool[B, P], final states) of oracle episodes, one jit."""
  def one(key, goal):
    s = env.reset(key, goal)

    def body(s, _):
      return env.step(s, env.oracle_action(s)), None
    s, _ = jax.lax.scan(body, s, None, length=LENGTH)
    return env.success(s), env.progress(s), s
  if goals is None:
    goals = env.demo_goals(0, np.arange(len(keys)))
  ok, prog, final = jax.jit(jax.vmap(one))(keys, goals)
  return np.asarray(ok), np.asarray(prog), final


def reset_states(env, n, seed=0):
  """n reset states (numpy pytrees, batched) from one jitted vmapped reset."""
  states = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(seed), n))
  return jax.tree.map(np.asarray, states)


def unbatch(states, k):
  return jax.tree.map(lambda a: a[k], states)


def parity(env, states, n, h=120, w=160):
  """Renderer parity against MuJoCo GL on n of `states` (see test_render._parity); per-type IoU.

  Geoms hidden by alpha 0 go to group 3 in MuJoCo's copy of the model (its segmentation view
  draws transparent geoms), one scene at a time.
  """
  worst = {}
  for k in range(n):
    model = copy.copy(env.mj_model)
    rgba = states.geom_rgba[k]
    model.geom_group[rgba[:, 3] <= 0] = 3
    row = (states.data.qpos[k], states.data.mocap_pos[k], states.data.mocap_quat[k], rgba)
    _, _, w_k = _parity(model, [row], h, w, model.camera(env.scene.camera).name, with_rgb=False)
    for t, v in w_k.items():
      worst[t] = min(worst.get(t, 1.0), v)
  return worst


def object_pixels(env, states):
  """int[B, N] pixels of each block (all its parts) at the env's resolution; -1 for inactive ones."""
  out = jax.jit(jax.vmap(env.render_output))(states)
  seg = np.asarray(out.seg)
  px = np.full(states.block_active.shape, -1, np.int64)
  for i, geoms in enumerate(env.scene.block_geoms):
    n = np.isin(seg, np.asarray(geoms)).sum((1, 2))
    px[:, i] = np.where(states.block_active[:, i], n, -1)
  return px
