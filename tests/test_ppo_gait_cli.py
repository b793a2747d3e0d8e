"""benchmarks/ppo_gait.py refuses bad population specs before any JAX work."""

import pytest
from script_loader import load_script


@pytest.fixture(scope="module")
def ppo_gait():
    return load_script("benchmarks/ppo_gait.py")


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
