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
