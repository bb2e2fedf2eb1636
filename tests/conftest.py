"""Test-wide setup: 8 fake CPU devices (sharding tests) and headless MuJoCo GL.

Both variables must be set before jax or mujoco is imported anywhere.
"""
import os

os.environ.setdefault("XLA_FLAGS", "--xla_force_host_platform_device_count=8")
os.environ.setdefault("JAX_PLATFORMS", "cpu")
os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

import jax  # noqa: E402
import pytest  # noqa: E402

# one persistent compile cache per user (not per checkout), so a fresh clone on a machine that
# ran the tests before reuses its compilations; UNIPI_JAX_TEST_CACHE moves it
jax.config.update("jax_compilation_cache_dir", os.environ.get(
    "UNIPI_JAX_TEST_CACHE", os.path.join(os.path.expanduser("~"), ".cache", "unipi_jax", "jax_test_cache")))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)


def pytest_collection_modifyitems(config, items):
  has_gpu = any(d.platform == "gpu" for d in jax.devices())
  skip_gpu = pytest.mark.skip(reason="needs a GPU")
  for item in items:
    if "gpu" in item.keywords and not has_gpu:
      item.add_marker(skip_gpu)
