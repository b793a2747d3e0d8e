"""benchmarks/ppo_gait.py refuses bad population specs before any JAX work."""

import importlib.util
import os

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.fixture(scope="module")
def ppo_gait():
    spec = importlib.util.spec_from_file_location("ppo_gait", os.path.join(ROOT, "benchmarks", "ppo_gait.py"))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.parametrize(
    "argv, fragment",
    [
        (["--gait", "trot,gallopx"], "unknown gait 'gallopx'"),
        (["--gait", "pronk,pronk"], "lists a member twice"),
        (["--gait", "pronk,tight=pronk", "--reward", "loose=x.py"], "LABEL one of ['pronk', 'tight']"),
        (
            ["--gait", "pronk,tight=pronk", "--reward", "tight=/no/such/reward.py"],
            "cannot read /no/such/reward.py",
        ),
    ],
)
def test_bad_population_is_a_usage_error(ppo_gait, capsys, argv, fragment):
    with pytest.raises(SystemExit) as e:
        ppo_gait.main(argv)
    assert e.value.code == 2
    assert fragment in capsys.readouterr().err
