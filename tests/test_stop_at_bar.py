"""Stopping a PPO population at the quality bar: when it checks, what counts as met, and the
check itself (candidates rolled out one by one, stopped ones skipped, the log kept across a
resume). The rollouts are stubbed: what they measure is what this tests against."""

import types

import numpy as np
import pytest

from maroesl_jax.evaluation import judge_rollouts
from maroesl_jax.gait import GaitSpec
from maroesl_jax.pipeline import stop_at_bar
from maroesl_jax.pipeline.config import DesignConfig, LearnConfig, StopAtBar, preset
from maroesl_jax.pipeline.rundir import RunDir

GOOD = dict(fall_rate=0.0, falls=0, gait_match=0.96, gait_class_fraction=1.0, speed_error=0.05)


def test_checks_run_after_the_first_share_every_so_often_and_never_at_the_end():
    bar = StopAtBar(every=100, after=0.4)
    assert [i for i in range(0, 501, 10) if bar.is_check(i, 500, 10)] == [200, 300, 400]
    assert [i for i in range(0, 301, 10) if StopAtBar(every=25, after=0.0).is_check(i, 300, 10)] == [
        10,
        40,
        70,
        100,
        130,
        160,
        190,
        220,
        250,
        280,
    ]
    # The tiny preset's 2-iteration runs are never checked (its fingerprint stays as it is).
    tiny = preset("tiny")
    assert not any(
        tiny.stop_at_bar.is_check(i, tiny.phase1.num_iterations, tiny.phase1.chunk_iters) for i in range(0, 3)
    )
    with pytest.raises(ValueError, match="every >= 1"):
        StopAtBar(every=0)


def test_a_fine_tune_is_first_checked_earlier_than_a_population_from_scratch():
    default = preset("default")
    bar, ft = default.stop_at_bar, default.finetune
    checks = {
        warm: [i for i in range(0, 301, 10) if bar.for_population(warm).is_check(i, 300, ft.chunk_iters)]
        for warm in (False, True)
    }
    assert checks[False] == [120, 220]  # phase 1's share (0.4) of the fine-tune's 300 iterations
    assert checks[True] == [50, 150, 250]  # after_warm 0.15, rounded up to whole chunks
    assert bar.for_population(warm=False) == bar
    with pytest.raises(ValueError, match="after_warm"):
        StopAtBar(after_warm=1.5)


def test_the_bar_is_the_final_evaluations():
    bar = LearnConfig().stop_at_bar
    assert bar.unmet(GOOD) == []
    assert bar.unmet(dict(GOOD, falls=1, fall_rate=0.05)) == ["falls 1"]
    assert bar.unmet(dict(GOOD, gait_match=0.9, speed_error=0.3)) == ["gait match 0.90", "speed error 0.30"]
    assert bar.unmet(dict(GOOD, gait_class_fraction=0.5)) == ["gait class 0.50"]


class _Trainer:
    cfg = types.SimpleNamespace(num_iterations=40, chunk_iters=10)

    def policy(self, state, k):
        return f"policy{k}"


def _run(tmp_path):
    return types.SimpleNamespace(
        rd=RunDir(tmp_path),
        cfg=LearnConfig(),
        eval_env=None,
        demo=types.SimpleNamespace(spec=GaitSpec.for_gait("trot")),
    )


def test_the_population_stops_once_every_candidate_still_training_meets_it(tmp_path, monkeypatch):
    measured = {}  # candidate id -> what its rollout measures at this check
    calls = []

    def fake_evaluate(policies, env, key, spec, *, judge, candidate_ids, cfg, tasks, pad_to):
        # One rollout program for the candidates still training, padded to the largest round (phase 2's 4).
        assert policies == [f"policy{k}" for k in range(len(candidate_ids))] and pad_to == 4
        calls.extend((cid, cfg.render) for cid in candidate_ids)
        return types.SimpleNamespace(candidates=[types.SimpleNamespace(**measured[c]) for c in candidate_ids])

    monkeypatch.setattr(judge_rollouts, "evaluate_policies", fake_evaluate)
    run = _run(tmp_path)
    cands = [types.SimpleNamespace(id="a"), types.SimpleNamespace(id="b"), types.SimpleNamespace(id="c")]
    bar = StopAtBar(every=10, after=0.25)
    on_chunk = stop_at_bar.bar_check(run, _Trainer(), cands, [None] * 3, "phase1/round0", None, bar)
    state = types.SimpleNamespace(alive=np.array([True, True, False]))  # c stopped on NaN

    measured.update(a=GOOD, b=dict(GOOD, gait_match=0.5))
    assert on_chunk(10, {}, state) is False
    assert [c for c, _ in calls] == ["a", "b"] and not any(r for _, r in calls)  # no frames rendered
    measured.update(b=GOOD)
    assert on_chunk(20, {}, state) is True
    assert on_chunk(40, {}, state) is False and len(calls) == 4  # the end: the judge sees it anyway
    log = run.rd.read_json("phase1/round0/bar_checks.json")
    assert [(c["iteration"], c["met"]) for c in log] == [(10, False), (20, True)]
    assert log[0]["misses"] == {"a": [], "b": ["gait match 0.50"]}
    # A resumed run that redoes iteration 20 replaces that check rather than adding a second.
    measured.update(a=dict(GOOD, falls=2, fall_rate=0.1))
    assert on_chunk(20, {}, state) is False
    log = run.rd.read_json("phase1/round0/bar_checks.json")
    assert [(c["iteration"], c["met"]) for c in log] == [(10, False), (20, False)]


def test_the_population_stops_without_laggards_once_another_candidate_meets_it(tmp_path, monkeypatch):
    measured = {}

    def fake_evaluate(policies, env, key, spec, *, judge, candidate_ids, cfg, tasks, pad_to):
        return types.SimpleNamespace(candidates=[types.SimpleNamespace(**measured[c]) for c in candidate_ids])

    monkeypatch.setattr(judge_rollouts, "evaluate_policies", fake_evaluate)
    cands = [types.SimpleNamespace(id=i) for i in "abc"]
    state = types.SimpleNamespace(alive=np.array([True, True, True]))

    def checks(bar, sequence, rel_dir, incumbent=None):
        on_chunk = stop_at_bar.bar_check(
            _run(tmp_path), _Trainer(), cands, [None] * 3, rel_dir, None, bar, incumbent
        )
        out = []
        for it, m in zip((10, 20, 30), sequence):
            measured.update(m)
            out.append(on_chunk(it, {}, state))
        return out

    stuck = [
        dict(a=GOOD, b=GOOD, c=dict(GOOD, gait_match=0.87)),  # the first check: c may still learn
        dict(a=GOOD, b=GOOD, c=dict(GOOD, gait_match=0.875)),  # c gained 0.005 < 0.01: a laggard
    ]
    assert checks(StopAtBar(every=10, after=0.25), stuck, "stuck") == [False, True]
    log = _run(tmp_path).rd.read_json("stuck/bar_checks.json")
    assert [(c["met"], c["stop"], c["laggards"]) for c in log] == [(False, False, []), (False, True, ["c"])]
    assert {k: m["gait_match"] for k, m in log[1]["measured"].items()} == {"a": 0.96, "b": 0.96, "c": 0.875}
    # Without laggard_gain the population waits for c, as it did before.
    assert checks(StopAtBar(every=10, after=0.25, laggard_gain=None), stuck, "wait") == [False, False]
    # Gains are counted against a candidate's best earlier check, not its last: up and down is no
    # gain (the H100 pace of session 23, where b's miss at the second check kept the population on).
    wobbly = [
        dict(a=GOOD, b=GOOD, c=dict(GOOD, gait_match=0.89)),
        dict(a=GOOD, b=dict(GOOD, gait_match=0.92), c=dict(GOOD, gait_match=0.81)),
        dict(a=GOOD, b=GOOD, c=dict(GOOD, gait_match=0.85)),
    ]
    assert checks(StopAtBar(every=10, after=0.25), wobbly, "wobbly") == [False, False, True]
    # A candidate still gaining is waited for; one that newly misses the bar is no laggard yet.
    gaining = [stuck[0], dict(stuck[0], c=dict(GOOD, gait_match=0.9))]
    assert checks(StopAtBar(every=10, after=0.25), gaining, "gaining") == [False, False]
    # Fewer falls, or a smaller speed error, is a gain too, whatever the gait match does.
    falling = [
        dict(a=GOOD, b=GOOD, c=dict(GOOD, falls=5, fall_rate=0.3)),
        dict(a=GOOD, b=GOOD, c=dict(GOOD, falls=1, fall_rate=0.06)),
    ]
    assert checks(StopAtBar(every=10, after=0.25), falling, "falling") == [False, False]
    slow = [
        dict(a=GOOD, b=GOOD, c=dict(GOOD, speed_error=0.5)),
        dict(a=GOOD, b=GOOD, c=dict(GOOD, speed_error=0.3)),
    ]
    assert checks(StopAtBar(every=10, after=0.25), slow, "slow") == [False, False]
    relapse = [dict(a=GOOD, b=GOOD, c=GOOD), dict(a=GOOD, b=GOOD, c=dict(GOOD, falls=1, fall_rate=0.1))]
    assert checks(StopAtBar(every=10, after=0.25), relapse, "relapse") == [True, False]
    # No candidate meets it: nothing to stop for, however little the others gain.
    none_met = [
        dict(a=dict(GOOD, gait_match=0.8), b=dict(GOOD, gait_match=0.8), c=dict(GOOD, gait_match=0.8))
    ] * 2
    assert checks(StopAtBar(every=10, after=0.25), none_met, "none") == [False, False]
    # Unless a policy outside the population met it (phase 3's fallback, the phase-1 best).
    assert checks(StopAtBar(every=10, after=0.25), none_met, "incumbent", "p1-best") == [False, True]
    with pytest.raises(ValueError, match="laggard_gain"):
        StopAtBar(laggard_gain=-0.1)


def test_phase3_counts_the_phase1_best_as_met_only_if_it_met_the_bar_at_the_last_check(tmp_path, monkeypatch):
    from maroesl_jax.pipeline import phases

    run = _run(tmp_path)
    monkeypatch.setattr(phases, "phase1_best", lambda run, p1: (0, types.SimpleNamespace(id="b")))
    assert phases.phase1_best_at_bar(run, ["judged"]) is None  # no checks (the tiny preset's)
    log = [
        dict(iteration=200, misses={"a": [], "b": []}),
        dict(iteration=300, misses={"a": [], "b": ["falls 1"]}),
    ]
    run.rd.write_json("phase1/round0/bar_checks.json", log)
    assert phases.phase1_best_at_bar(run, ["judged"]) is None  # met it at 200, not at the last check
    run.rd.write_json("phase1/round0/bar_checks.json", log[:1])
    assert phases.phase1_best_at_bar(run, ["judged"]) == "b"
    assert phases.phase1_best_at_bar(run, []) is None  # no phase 1 (an SDS run)
    # Without the final pick the fine-tune is final: nothing to fall back on.
    unguarded = types.SimpleNamespace(rd=run.rd, cfg=LearnConfig(design=DesignConfig(final_guard=False)))
    assert phases.phase1_best_at_bar(unguarded, ["judged"]) is None
