"""JAX's persistent compilation cache, turned on by the entry points (CLI, benchmarks, tests).

MJX programs take tens of seconds to compile, and the pipeline builds the same programs again
with new closures (SDS rounds, phase-2 rounds, every evaluation), which jit's in-process cache
does not recognise. The on-disk cache keys on the compiled program itself, so a rebuilt
program, or the same one in a later process, loads in seconds (measured on a 2-core CPU: a
tiny Go2 PPO chunk 28 s -> 5 s).

MAROESL_XLA_CACHE=DIR picks the folder (default ~/.cache/maroesl_jax/xla); MAROESL_XLA_CACHE=off
leaves the cache off.
"""

from __future__ import annotations

import os

ENV_VAR = "MAROESL_XLA_CACHE"
BUILD_THREAD = "maroesl-build"
"""Name prefix of the threads that build envs and programs in the background (XLA inside them):
see cli.console_main."""
MIN_COMPILE_S = 0.5  # programs that compile faster than this are not worth a disk entry


def default_cache_dir() -> str:
    return os.path.join(os.path.expanduser("~"), ".cache", "maroesl_jax", "xla")


def enable_compilation_cache(path: str | None = None) -> str | None:
    """Point JAX's persistent compilation cache at `path` (default: $MAROESL_XLA_CACHE or
    default_cache_dir()). Returns the folder, or None when it is off or cannot be created."""
    import jax

    setting = path or os.environ.get(ENV_VAR) or default_cache_dir()
    if setting.strip().lower() in ("off", "0", "none", "false"):
        return None
    try:
        os.makedirs(setting, exist_ok=True)
    except OSError:  # read-only home, say: compiling without a cache is only slower
        return None
    jax.config.update("jax_compilation_cache_dir", setting)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", MIN_COMPILE_S)
    return setting
