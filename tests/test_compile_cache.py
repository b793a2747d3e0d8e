import jax

from maroesl_jax.compile_cache import enable_compilation_cache


def test_cache_can_be_turned_off_and_pointed_at_a_folder(tmp_path, monkeypatch):
    before = jax.config.jax_compilation_cache_dir
    try:
        monkeypatch.setenv("MAROESL_XLA_CACHE", "off")
        assert enable_compilation_cache() is None
        assert jax.config.jax_compilation_cache_dir == before  # "off" leaves JAX as it was
        target = tmp_path / "xla"
        assert enable_compilation_cache(str(target)) == str(target)
        assert target.is_dir() and jax.config.jax_compilation_cache_dir == str(target)
    finally:
        jax.config.update("jax_compilation_cache_dir", before)


def test_compile_clock_counts_only_the_calling_threads_compiles():
    import threading

    import jax.numpy as jnp
    import numpy as np

    from maroesl_jax.compile_clock import compile_clock

    salt = float(np.random.default_rng().uniform())  # a program this process has not compiled

    def other():
        jax.jit(lambda x: x * salt + 1.0)(jnp.ones(3)).block_until_ready()

    with compile_clock() as clock:
        t = threading.Thread(target=other)
        t.start()
        t.join()
        assert clock.n_compiles == 0, clock
        jax.jit(lambda x: x * salt - 1.0)(jnp.ones(3)).block_until_ready()
    assert clock.n_compiles >= 1 and clock.compile_s > 0, clock
