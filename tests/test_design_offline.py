"""Offline designer and judge: the default roles, which need no configuration and no network."""

from __future__ import annotations

import dataclasses
import importlib.util
import re
import socket

import numpy as np
import pytest

from maroesl_jax.design import DemoReference, RolloutSummary, context_from_analysis, make_roles
from maroesl_jax.design.offline_designer import OfflineDesigner, OfflineDesignerConfig, spec_from_hint
from maroesl_jax.design.offline_judge import OfflineJudge
from maroesl_jax.design.prompts import default_env_description
from maroesl_jax.env.reward_state import reward_state_doc
from maroesl_jax.gait import GAIT_OFFSETS, GaitSpec
from maroesl_jax.roles import (
    CandidateReward,
    DesignContext,
    Ranking,
    RoundFeedback,
    load_candidates,
    save_candidates,
)

HAVE_GAIT_METRICS = importlib.util.find_spec("maroesl_jax.rewards.gait_metrics") is not None
HAVE_ANALYSIS = importlib.util.find_spec("maroesl_jax.video.analysis") is not None
needs_gait_metrics = pytest.mark.skipif(
    not HAVE_GAIT_METRICS, reason="needs maroesl_jax.rewards.gait_metrics (reward issue)"
)


@pytest.fixture
def no_network(monkeypatch):
    """Any socket connection attempt fails the test: the offline roles must not touch the network."""

    def refuse(self, *args, **kwargs):
        raise AssertionError(f"offline code tried to open a connection to {args}")

    monkeypatch.setattr(socket.socket, "connect", refuse)
    monkeypatch.setattr(socket.socket, "connect_ex", refuse)


def _context(gait="trot", **kw):
    base = dict(
        env_description=default_env_description(),
        reward_state_doc=reward_state_doc(),
        gait_spec=GaitSpec.for_gait(gait),
    )
    base.update(kw)
    return DesignContext(**base)


# --------------------------------------------------------------------------- rollouts
def rollout(
    cid,
    offsets=GAIT_OFFSETS["trot"],
    stride_hz=2.5,
    duty=0.5,
    seconds=6.0,
    dt=0.02,
    falls=0,
    episodes=4,
    speed=0.6,
    height=0.30,
    wobble=0.02,
    still=False,
    seed=0,
) -> RolloutSummary:
    """A synthetic evaluation rollout: contacts from a gait clock (with a little timing noise)."""
    rng = np.random.default_rng(seed)
    t = np.arange(int(seconds / dt)) * dt
    if still:
        contacts = np.ones((t.size, 4), bool)
    else:
        phase = (t[:, None] * stride_hz + np.asarray(offsets) + rng.normal(0, 0.01, (t.size, 4))) % 1.0
        contacts = phase < duty
    return RolloutSummary(
        candidate_id=cid,
        contacts=contacts,
        dt=dt,
        base_height=height + wobble * 0.3 * np.sin(2 * np.pi * stride_hz * t),
        roll=wobble * np.sin(2 * np.pi * stride_hz * t + 1.0),
        pitch=wobble * np.cos(2 * np.pi * stride_hz * t),
        falls=falls,
        episodes=episodes,
        forward_speed=0.0 if still else speed,
    )


# --------------------------------------------------------------------------- designer
def test_no_configuration_gives_offline_roles(no_network):
    designer, judge = make_roles()
    assert isinstance(designer, OfflineDesigner) and isinstance(judge, OfflineJudge)
    cands = designer.propose(_context("pace"), 6)
    assert [c.id for c in cands] == [f"r00-c{i:02d}" for i in range(6)]
    assert len({c.source for c in cands}) == 6  # diverse
    assert all(c.ok and c.origin == "offline" and c.weights for c in cands)
    assert cands[0].spec == GaitSpec.for_gait("pace")
    assert "GAIT_OFFSETS = (0.0, 0.5, 0.0, 0.5)" in cands[0].source
    # the variants move duty, frequency, clearance and weights, and keep the video's foot pattern
    assert {c.spec.offsets for c in cands} == {GAIT_OFFSETS["pace"]}
    assert cands[1].spec.duty < cands[0].spec.duty
    assert cands[2].weights["gait_contact"] > cands[0].weights["gait_contact"]
    assert cands[3].spec.stride_hz > cands[0].spec.stride_hz


def test_offline_candidates_compile():
    from maroesl_jax.rewards.compiler import compile_reward

    cands = OfflineDesigner().propose(_context("bound"), 3)
    for c in cands[::2]:  # two of them: compiling is a few seconds each on this CPU
        fn = compile_reward(c.source)
        assert "gait_contact" in fn.component_names


def test_deterministic_given_seed():
    ctx = _context("trot")
    a = OfflineDesigner(OfflineDesignerConfig(seed=3)).propose(ctx, 14)
    b = OfflineDesigner(OfflineDesignerConfig(seed=3)).propose(ctx, 14)
    c = OfflineDesigner(OfflineDesignerConfig(seed=4)).propose(ctx, 14)
    assert [x.to_dict() for x in a] == [x.to_dict() for x in b]
    assert a[0].source == c[0].source and [x.source for x in a] != [x.source for x in c]
    assert len({x.source for x in a}) == 14  # pairs of changes once the single ones run out


def test_spec_from_task_hint_without_video():
    assert spec_from_hint("make it pronk at 0.4 m/s") == GaitSpec.for_gait("pronk", forward_speed=0.4)
    assert spec_from_hint("walk forward") == GaitSpec.for_gait("walk")
    assert spec_from_hint("go fast") is None
    [c] = OfflineDesigner().propose(_context(gait_spec=None, task_hint="a bounding dog"), 1)
    assert c.spec.name == "bound" and "task hint" in c.rationale


def _feedback(cand, **metrics):
    base = dict(
        stepping=1.0,
        phase_error=0.02,
        duty=0.5,
        duty_target=0.5,
        stride_hz=2.5,
        stride_hz_target=2.5,
        fall_rate=0.0,
        score_stability=90.0,
        height_mean=0.3,
        height_target=0.3,
        forward_speed=0.6,
        speed_target=0.6,
    )
    base.update(metrics)
    return RoundFeedback(cand, score=70.0, feedback="", metrics=base)


def test_next_round_keeps_what_scored_and_moves_what_failed():
    ctx = _context("trot")
    r0 = OfflineDesigner().propose(ctx, 4)
    best = r0[2]
    # nothing failed: candidate 0 is the previous best unchanged
    good = OfflineDesigner().propose(ctx.next_round(_feedback(best)), 3)
    assert good[0].source == best.source and good[0].id == "r01-c00" and "kept" in good[0].rationale
    # falls: stability terms stronger, the foot timing (which scored) untouched
    fell = OfflineDesigner().propose(ctx.next_round(_feedback(best, fall_rate=0.5, score_stability=30.0)), 3)
    assert fell[0].weights["orientation"] < best.weights["orientation"] < 0  # penalty grew
    assert fell[0].weights["gait_contact"] == best.weights["gait_contact"]
    assert fell[0].spec == best.spec
    # feet stay down too long: the duty target moves against the error
    dragging = OfflineDesigner().propose(ctx.next_round(_feedback(best, duty=0.65)), 2)
    assert dragging[0].spec.duty == pytest.approx(best.spec.duty - 0.7 * 0.15)
    # many failures: the two most urgent go into candidate 0, the rest into the next candidates
    many = OfflineDesigner().propose(
        ctx.next_round(_feedback(best, stepping=0.0, fall_rate=0.5, forward_speed=0.0, height_mean=0.2)), 4
    )
    assert "still to fix" in many[0].rationale
    assert many[0].weights["gait_contact"] > best.weights["gait_contact"]
    assert many[1].weights["tracking_lin_vel"] > many[0].weights["tracking_lin_vel"]
    # a previous best that came from a VLM (no weights) with a wrong foot pattern gets the video's offsets back
    vlm_best = CandidateReward(
        "r00-c01", "def compute_reward(s): ...", spec=GaitSpec.for_gait("pace"), origin="vlm"
    )
    fixed = OfflineDesigner().propose(ctx.next_round(_feedback(vlm_best, phase_error=0.3)), 1)
    assert fixed[0].spec.offsets == GAIT_OFFSETS["trot"]


def test_a_fixed_task_gets_no_stride_variants():
    # Phase 2 trains every candidate under the phase-1 data's gait clock: a stride change there
    # would only repeat a reward. Elsewhere the stride variants stay.
    stride_change = re.compile(r"stride [0-9.]+ -> [0-9.]+ Hz")
    ctx = _context("trot")
    free = OfflineDesigner().propose(ctx, 8)
    assert any(stride_change.search(c.rationale) for c in free)
    best = free[0]
    # the data's clock and command differ from the video's: the candidates list (and run under) the data's
    data_task = dataclasses.replace(best.spec, stride_hz=2.2, forward_speed=0.5)
    for context in (ctx, ctx.next_round(_feedback(best))):
        fixed = OfflineDesigner().propose(dataclasses.replace(context, fixed_task=data_task), 8)
        assert len(fixed) == 8 and not any(stride_change.search(c.rationale) for c in fixed)
        assert {(c.spec.stride_hz, c.spec.forward_speed) for c in fixed} == {(2.2, 0.5)}
        assert len({c.source for c in fixed}) == 8


def test_candidates_roundtrip_through_json(tmp_path):
    cands = OfflineDesigner().propose(_context(), 2) + [CandidateReward("r00-c09", "x", error="no code")]
    save_candidates(tmp_path / "round_00" / "candidates.json", cands)
    assert load_candidates(tmp_path / "round_00" / "candidates.json") == cands


# --------------------------------------------------------------------------- judge
@needs_gait_metrics
def test_offline_judge_ranks_by_gait_stability_and_similarity(no_network):
    demo = DemoReference(GaitSpec.for_gait("trot"))
    rollouts = [
        rollout("pace", offsets=GAIT_OFFSETS["pace"]),
        rollout("trot"),
        rollout("trot-slow", stride_hz=1.6, duty=0.65, speed=0.3, seed=1),
        rollout("trot-falls", falls=4, episodes=4, seed=2),  # right contacts, falls every episode
        rollout("standing", still=True),  # perfectly stable, no strides
    ]
    r = OfflineJudge().rank(demo, rollouts)
    s = dict(zip(r.candidate_ids, r.scores))
    assert r.best_id == "trot" and s["trot"] > 75
    assert s["trot"] > s["trot-slow"] > s["trot-falls"]
    assert s["trot"] > s["pace"]
    assert s["trot-falls"] < 25 and s["standing"] < 25
    i = r.candidate_ids.index("trot-falls")
    assert r.sub_scores[i]["gait"] > 80 and r.sub_scores[i]["stability"] < 10  # contacts fine, falls decide
    # numeric reasons and feedback in a VLM judge's form
    assert "falls 4/4" in r.reasons[i]
    assert "fell in 4 of 4 episodes" in r.feedback_by_id["trot-falls"]
    assert "no real strides" in r.feedback_by_id["standing"]
    assert "too slow" in r.feedback_by_id["trot-slow"] and "too long" in r.feedback_by_id["trot-slow"]
    assert r.feedback == r.feedback_by_id["trot"] and "Keep:" in r.feedback
    assert r.metrics[r.candidate_ids.index("trot")]["phase_error"] < 0.05


@needs_gait_metrics
def test_offline_judge_uses_dtw_when_available():
    demo = DemoReference(GaitSpec.for_gait("bound"))
    near = dataclasses.replace(rollout("near", offsets=GAIT_OFFSETS["bound"]), keypoint_dtw=0.1)
    far = dataclasses.replace(rollout("far", offsets=GAIT_OFFSETS["bound"]), keypoint_dtw=3.0)
    r = OfflineJudge().rank(demo, [far, near])
    assert r.best_id == "near" and r.metrics[0]["keypoint_dtw"] == 3.0 and "DTW 0.1" in r.reasons[1]


def test_rollout_summary_rejects_bad_input():
    with pytest.raises(ValueError, match=r"\[T, 4\]"):
        RolloutSummary("x", np.zeros((10, 3)), 0.02, np.zeros(10), np.zeros(10), np.zeros(10))
    with pytest.raises(ValueError, match="falls"):
        RolloutSummary(
            "x", np.zeros((10, 4)), 0.02, np.zeros(10), np.zeros(10), np.zeros(10), falls=3, episodes=2
        )
    with pytest.raises(ValueError, match="unique"):
        OfflineJudge().rank(DemoReference(GaitSpec()), [rollout("a"), rollout("a")])
    with pytest.raises(ValueError, match="Ranking needs one score"):
        Ranking(("a", "b"), (1.0,), ("x", "y"), "")


@needs_gait_metrics
def test_offline_loop_two_rounds(no_network):
    """Round 0 -> judge -> feedback -> round 1, with no configuration and no network."""
    designer, judge = make_roles()
    ctx = _context("trot")
    r0 = designer.propose(ctx, 3)
    # stand-in for training: candidate 1 trots but falls half the time, the others trot cleanly but slowly
    rollouts = [
        rollout(r0[0].id, speed=0.2),
        rollout(r0[1].id, falls=2, episodes=4),
        rollout(r0[2].id, speed=0.25),
    ]
    ranking = judge.rank(DemoReference(ctx.gait_spec), rollouts)
    best = next(c for c in r0 if c.id == ranking.best_id)
    r1 = designer.propose(ctx.next_round(ranking.round_feedback(best)), 3)
    assert [c.id for c in r1] == ["r01-c00", "r01-c01", "r01-c02"]
    assert r1[0].source != best.source and r1[0].rationale.startswith(
        f"offline designer, r01-c00: around {best.id}"
    )


# --------------------------------------------------------------------------- demo clips
@pytest.fixture(scope="module")
def demo_analyses(tmp_path_factory):
    from maroesl_jax.video.analysis import analyze_video
    from maroesl_jax.evaluation.demo_clips import DEMO_GAITS, write_demo_clips

    out = tmp_path_factory.mktemp("demo_clips")
    clips = write_demo_clips(out, gaits=DEMO_GAITS, seconds=3.0, size=(160, 120))
    return {gait: analyze_video(paths["video"], k=16) for gait, paths in clips.items()}


@pytest.mark.skipif(not HAVE_ANALYSIS, reason="needs maroesl_jax.video.analysis (video issue)")
def test_first_candidate_uses_the_demo_gait_offsets(demo_analyses):
    """Generated clip -> video analysis -> offline designer: candidate 0 has the clip's phase offsets.

    End to end, so it also checks the video analysis' gait estimate; all gaits are reported at once.
    """
    wrong = []
    for gait, analysis in demo_analyses.items():
        first = OfflineDesigner().propose(context_from_analysis(analysis), 2)[0]
        assert first.spec == analysis.gait_spec  # the designer's part: candidate 0 is the video's estimate
        want = GaitSpec.for_gait(gait).relative_offsets()
        got = first.spec.relative_offsets()
        if not np.allclose(got, want, atol=0.05) or f"GAIT = {gait!r}" not in first.source:
            wrong.append(
                f"{gait}: candidate 0 is a {first.spec.name} with offsets {got} (analysis: {analysis.gait}, "
                f"p={analysis.gait_probabilities}), expected {want}"
            )
    assert not wrong, "\n".join(wrong)


def test_reasons_never_print_nan_and_give_the_scale():
    from maroesl_jax.design.offline_judge import reason

    m = dict(
        stepping=0.0,
        phase_error=0.5,
        duty=1.0,
        duty_target=0.5,
        stride_hz=0.0,
        stride_hz_target=2.0,
        falls=0.0,
        episodes=2.0,
        height_mean=0.3,
        height_std=0.01,
        height_target=0.27,
        roll_std=0.01,
        pitch_std=0.01,
        forward_speed=0.0,
        speed_target=0.5,
    )  # a policy that stands: no offsets measured
    text = reason(m, dict(gait=0.0, stability=90.0, similarity=10.0, total=20.0))
    assert "nan" not in text and "foot phases not measured: no periodic stepping" in text
    assert "gait 0/100" in text and "stability 90/100" in text and text.endswith("total 20.0/100")
    stepping = dict(m, stepping=1.0, phase_error=0.1, offset_FR=0.5, offset_RR=0.02)
    assert "FR/RL/RR phase 0.50/-/0.02 vs target" in reason(
        stepping, dict(gait=50.0, stability=90.0, similarity=10.0, total=40.0)
    )
