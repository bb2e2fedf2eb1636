"""Fixtures shared by the environment tests (a module may define its own `env`)."""
import jax
import pytest

from unipi_jax import envs


@pytest.fixture(scope="module")
def env():
  """The "blocks" env."""
  return envs.make("blocks")


@pytest.fixture(scope="module")
def fns(env):
  """(jit(vmap(reset)), jit(vmap(step))) of `env`."""
  return jax.jit(jax.vmap(env.reset)), jax.jit(jax.vmap(env.step))
