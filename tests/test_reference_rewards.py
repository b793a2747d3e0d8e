"""Built-in templates prefer their own gait's kinematic reference (no training involved)."""

import numpy as np
import pytest

from maroesl_jax.gait import GaitSpec
from maroesl_jax.rewards.reference_rewards import (
    STAND,
    reference_returns,
    reference_reward_states,
    standing_reward_states,
)
from maroesl_jax.rewards import compile_reward, reward_source
from maroesl_jax.rewards.templates import DEFAULT_WEIGHTS

GAITS = ("trot", "pace", "bound", "pronk", "walk")


@pytest.fixture(scope="module")
def template_returns():
    out = {}
    for g in GAITS:
        spec = GaitSpec.for_gait(g)
        out[g] = reference_returns(compile_reward(reward_source(spec), isolate=False), spec)
    return out


def test_reference_states_are_physical():
    spec = GaitSpec.for_gait("trot")
    s = reference_reward_states(spec, seconds=2.0)
    assert s.base_height.shape == (100,)
    np.testing.assert_allclose(np.mean(np.asarray(s.base_lin_vel[:, 0])), spec.forward_speed, rtol=0.02)
    contact = np.asarray(s.foot_contact)
    assert np.all(np.asarray(s.foot_height)[contact] < 1e-6)  # planted feet are on the floor
    assert np.all(np.asarray(s.foot_force)[~contact] == 0.0)
    total = np.asarray(s.foot_force).sum(axis=1).mean()
    np.testing.assert_allclose(
        total, 15.206408 * 9.81, rtol=0.1
    )  # the legs carry the weight (clipped at 0 N)
    assert np.all(np.asarray(s.air_time)[contact & np.asarray(s.last_contact)] == 0.0)
    stand = standing_reward_states(spec)
    assert np.all(np.asarray(stand.foot_contact)) and np.all(np.asarray(stand.base_lin_vel) == 0.0)


@pytest.mark.parametrize("gait", GAITS)
def test_each_template_prefers_its_own_gait(template_returns, gait):
    r = template_returns[gait]
    others = {k: v for k, v in r.items() if k != gait}
    assert r[gait] > max(others.values()), r
    assert r[gait] > r[STAND], r


def test_flight_weights_widen_the_pronk_margin(template_returns):
    spec = GaitSpec.for_gait("pronk")
    old = reference_returns(compile_reward(reward_source(spec, DEFAULT_WEIGHTS), isolate=False), spec)
    new = template_returns["pronk"]
    margin = lambda r: r["pronk"] / max(v for k, v in r.items() if k != "pronk")  # noqa: E731
    assert margin(new) > margin(old) + 0.2, (old, new)


def test_check_reward_cli_flags_a_reward_for_the_wrong_gait(tmp_path, capsys):
    from maroesl_jax.cli import main

    path = tmp_path / "pace.py"
    path.write_text(reward_source(GaitSpec.for_gait("pace")))
    assert main(["check-reward", str(path), "--gait", "pace"]) == 0
    assert main(["check-reward", str(path), "--gait", "trot"]) == 1
    assert "prefers 'pace'" in capsys.readouterr().err


def test_a_custom_pattern_is_its_own_target():
    spec = GaitSpec(name="free", offsets=(0.0, 0.25, 0.5, 0.75), duty=0.6)
    r = reference_returns(compile_reward(reward_source(spec), isolate=False), spec)
    assert set(r) == {"free", "trot", "pace", "bound", "pronk", "walk", STAND}
    assert max(r, key=r.get) == "free", r


def test_designer_note_only_when_another_gait_wins():
    from maroesl_jax.pipeline.candidates import reference_note

    assert reference_note(None) == ""
    assert reference_note(dict(target="trot", prefers="trot", returns={"trot": 2.0, "pace": 1.0})) == ""
    note = reference_note(dict(target="trot", prefers="pace", returns={"trot": 1.0, "pace": 2.0}))
    assert "pace" in note and "1.00/s to the target trot" in note


def test_slow_commands_get_a_tighter_velocity_sigma():
    from maroesl_jax.rewards.templates import TRACKING_SIGMA, lin_tracking_sigma

    assert lin_tracking_sigma(0.6) == lin_tracking_sigma(1.5) == TRACKING_SIGMA  # trot, bound unchanged
    assert lin_tracking_sigma(0.3) == pytest.approx(0.0625)
    assert lin_tracking_sigma(0.0) == lin_tracking_sigma(0.15) > 0.0  # in place: still a finite kernel


def test_pronk_template_charges_running_slow():
    """Pronking at 2/3 of the command used to keep 99 % of the reward (RESULTS.md, issue 4)."""
    spec = GaitSpec.for_gait("pronk")
    source = reward_source(spec)
    flat = source.replace(
        "SIGMA_SPEED = 0.6", "SIGMA_SPEED = 0.001"
    )  # sigma 0.25 at any speed: the old kernel
    assert flat != source
    states = {
        v: reference_reward_states(GaitSpec.for_gait("pronk", forward_speed=v), command=(0.3, 0.0, 0.0))
        for v in (0.3, 0.2)
    }
    lost = {}
    for name, src in (("scaled", source), ("flat", flat)):
        fn = compile_reward(src, isolate=False)
        per_s = {v: float(np.mean(np.asarray(fn(s)[0]))) for v, s in states.items()}
        lost[name] = 1.0 - per_s[0.2] / per_s[0.3]
    assert lost["flat"] < 0.015 and lost["scaled"] > 3 * lost["flat"], lost


def test_velocity_sigma_follows_the_command_not_the_spec():
    """A candidate judged or fine-tuned under another task's command gets that command's sigma."""
    from maroesl_jax.rewards.templates import lin_tracking_sigma

    fn = compile_reward(reward_source(GaitSpec.for_gait("trot")), isolate=False)  # written for 0.6 m/s
    for command in (0.6, 0.3, 0.05):
        states = reference_reward_states(
            GaitSpec.for_gait("trot", forward_speed=0.2), command=(command, 0.0, 0.0)
        )
        err = np.sum(
            (np.asarray(states.command)[:, :2] - np.asarray(states.base_lin_vel)[:, :2]) ** 2, axis=-1
        )
        want = np.exp(-err / lin_tracking_sigma(command)) * 1.0 * np.asarray(states.dt)  # scale 1.0
        np.testing.assert_allclose(np.asarray(fn(states)[1]["tracking_lin_vel"]), want, rtol=1e-5)


def test_pronk_template_is_the_reward_measured_on_the_gpu():
    """RESULTS.md's pronk_tight run (benchmarks/rewards/pronk_tight_tracking.py) is the template."""
    from pathlib import Path

    spec = GaitSpec.for_gait("pronk")
    measured = Path(__file__).resolve().parents[1] / "benchmarks" / "rewards" / "pronk_tight_tracking.py"
    states = reference_reward_states(GaitSpec.for_gait("pronk", forward_speed=0.2), command=(0.3, 0.0, 0.0))
    ours = compile_reward(reward_source(spec), isolate=False)(states)
    theirs = compile_reward(measured.read_text(), isolate=False)(states)
    np.testing.assert_allclose(np.asarray(ours[0]), np.asarray(theirs[0]), rtol=1e-6)
    for name in ours[1]:
        np.testing.assert_allclose(
            np.asarray(ours[1][name]), np.asarray(theirs[1][name]), rtol=1e-6, atol=1e-9
        )
