"""The fingerprint files' entries per numerics environment (numerics_env)."""

import numerics_env
import pytest


def test_an_environment_compares_with_its_own_entry_else_with_the_first():
    entries = [dict(numbers=1), dict(environment="a", numbers=2)]
    assert numerics_env.pick(entries, "a")[0]["numbers"] == 2
    want, words = numerics_env.pick(entries, "b")
    assert want["numbers"] == 1 and "'b'" in words and "record" in words
    with pytest.raises(ValueError, match="no entry"):
        numerics_env.pick([], "a")


def test_recording_replaces_the_own_entry_and_a_moved_one_keeps_only_itself():
    entries = [dict(numbers=1), dict(environment="a", numbers=2)]
    again = numerics_env.recorded(entries, dict(environment="a", numbers=3))
    assert [e["numbers"] for e in again] == [1, 3]
    assert numerics_env.recorded(entries, dict(environment="b", numbers=4), moved=True) == [
        dict(environment="b", numbers=4)
    ]


def test_the_environment_names_the_backend_and_the_packages():
    env = numerics_env.environment()
    assert env.startswith("cpu ") and "jax " in env and "numpy " in env
