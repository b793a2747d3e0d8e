"""Shared, session-scoped compiled programs: MJX compiles take 10-40 s on a CPU."""

import os
import tempfile

os.environ.setdefault("JAX_PLATFORMS", "cpu")
os.environ.setdefault("MUJOCO_GL", "osmesa")
os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
# Tests rebuild the same MJX programs many times (and in subprocesses): share compiles on disk.
os.environ.setdefault("MAROESL_XLA_CACHE", os.path.join(tempfile.gettempdir(), "maroesl_jax_test_xla"))

import jax  # noqa: E402
import pytest  # noqa: E402

from maroesl_jax.compile_cache import enable_compilation_cache  # noqa: E402

enable_compilation_cache()


@pytest.fixture(scope="session")
def go2_env():
    """Feet-only Go2 env with randomization and noise off."""
    from maroesl_jax.env import go2
    from maroesl_jax.env.params import EnvParams, no_randomization

    return go2.make_env(no_randomization(EnvParams()))


@pytest.fixture(scope="session")
def go2_batched(go2_env):
    """(reset_fn(keys), step_fn(state, actions)) jitted and vmapped for the plain env."""
    from maroesl_jax.env import go2

    reset = jax.jit(jax.vmap(lambda k: go2.reset(go2_env, k)))
    step = jax.jit(jax.vmap(lambda s, a: go2.step(go2_env, s, a)))
    return reset, step


@pytest.fixture(scope="session")
def go2_env_dr():
    """Feet-only env with all randomization on and short (40-step) episodes."""
    from maroesl_jax.env import go2
    from maroesl_jax.env.params import make_params

    return go2.make_env(make_params(episode_length=40, randomization={"push_interval_s": 0.2}))
