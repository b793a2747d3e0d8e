"""The stage records of `learn` (stages/NAME.json): from_dict(to_dict(x)) == x, the JSON a stage
marker holds reads back to the same record, and records of older versions stay readable."""

import json

import pytest

from maroesl_jax.gait import GaitSpec
from maroesl_jax.pipeline.analyze import Analysis
from maroesl_jax.pipeline.candidates import Proposal
from maroesl_jax.pipeline.final import FinalEvaluation
from maroesl_jax.pipeline.judging import Judgement
from maroesl_jax.pipeline.phase2 import IQLRound
from maroesl_jax.pipeline.phases import CandidateTraining, FinalPick, FineTune, StartPick, Training
from maroesl_jax.pipeline.run import StageClock

SPEC = GaitSpec.for_gait("trot", forward_speed=0.4)
CLOCK = StageClock(
    wall_s=12.5,
    compile=dict(compile_s=3.0, n_compiles=2, attempt_wall_s=10.0),
    wall_s_earlier_attempts=2.5,
    finished_at="2026-12-18T04:52:38",
)
TRAINED = dict(
    iterations=4,
    env_steps=512,
    train_s_this_call=18.6,
    first_chunk_s=18.5,
    candidates=(
        CandidateTraining("p1r0-c00", None, dict(iteration=4.0, step_reward=0.1)),
        CandidateTraining("p1r0-c01", dict(candidate=1, iteration=3, reason="nan"), {}),
    ),
    stopped=(dict(candidate=1, iteration=3, reason="nan"),),
    met_bar=False,
)
JUDGED = dict(
    best_id="a",
    best_score=71.5,
    scores=dict(a=71.5, b=60.0),
    fell_everywhere=False,
    evals=dict(
        a=dict(falls=0, episodes=2, forward_speed=0.3, gait_match=0.8, gait_class_fraction=1.0, wall_s=5.7)
    ),
)

RECORDS = [
    Analysis(
        gait="trot",
        gait_spec=SPEC,
        gait_confidence=0.9,
        stride_hz=2.5,
        n_frames=90,
        fps=30.0,
        n_corrupt=0,
        warning=None,
    ),
    Proposal(proposed=2, compiled=1, ids=("p1r0-c00",)),
    Training(**TRAINED),
    Judgement(**JUDGED),
    IQLRound(
        best_id="b",
        best_score=5.2,
        picked_by="judge",
        scores=dict(a=5.1, b=5.2),
        timings=dict(train_s=2.0),
        iql_steps_per_s=2010.5,
        per_candidate_s=dict(a=1.0, b=1.1),
        action_spread_ratio=None,
        near_copies=True,
        reward_agreement=dict(a=0.2, b=None),
        task_spec=SPEC,
    ),
    FineTune(
        **TRAINED,
        candidate="p2r0-c01",
        from_phase="phase2",
        handoff_std="phase1",
        iql_std=(1.0, 0.9),
        start_std=(0.8, 0.9),
    ),
    FineTune(**TRAINED, candidate="p1r0-c00", from_phase="phase1"),  # no hand-off after phase 1
    StartPick(
        **JUDGED, start_from="phase1", phase1_round=0, phase1_candidate="a", note="phase 1 judged higher"
    ),
    FineTune(**TRAINED, candidate="p2r0-c01", from_phase="phase2", start_from="phase1"),
    FinalPick(
        **JUDGED,
        final_policy_from="phase1",
        policy="/runs/x/phase1/round0/policies/a",
        candidate="a",
        phase1_round=0,
        note="kept",
        compared_with="finetuned-b",
    ),
    FinalEvaluation(dict(episodes=2, falls=0, gait=dict(majority_class="trot"), dtw=None, dtw_note="none")),
]


@pytest.mark.parametrize("record", RECORDS, ids=lambda r: type(r).__name__)
@pytest.mark.parametrize("clock", [None, CLOCK], ids=["fresh", "recorded"])
def test_a_stage_record_reads_back_as_itself(record, clock):
    import dataclasses

    x = dataclasses.replace(record, clock=clock)
    d = x.to_dict()
    assert type(x).from_dict(d) == x
    marker = json.loads(json.dumps(d))  # what stages/NAME.json holds
    assert type(x).from_dict(marker) == x and type(x).from_dict(marker).to_dict() == marker


def test_records_keep_the_keys_and_order_of_the_stage_markers():
    d = RECORDS[5].to_dict()
    assert list(d) == [
        "iterations",
        "env_steps",
        "train_s_this_call",
        "first_chunk_s",
        "candidates",
        "stopped",
        "met_bar",
        "candidate",
        "from_phase",
        "handoff_std",
        "iql_std",
        "start_std",
    ]
    assert "handoff_std" not in RECORDS[6].to_dict() and RECORDS[6].handoff() == {}
    assert RECORDS[5].handoff() == dict(handoff_std="phase1", iql_std=[1.0, 0.9], start_std=[0.8, 0.9])
    assert list(RECORDS[8].to_dict())[-3:] == ["candidate", "from_phase", "start_from"]
    assert list(RECORDS[9].to_dict())[:6] == [
        "best_id",
        "best_score",
        "scores",
        "fell_everywhere",
        "evals",
        "final_policy_from",
    ]
    recorded = FinalEvaluation(dict(falls=1), clock=StageClock(wall_s=1.0, finished_at="t")).to_dict()
    assert recorded == dict(falls=1, wall_s=1.0, finished_at="t")  # the clock as RunDir.run_stage adds it


def test_a_record_of_an_older_version_reads_back_and_writes_the_same():
    # a phase-2 record from before task_spec and picked_by, with a key this version does not know
    old = dict(
        best_id="b",
        best_score=5.2,
        scores=dict(b=5.2),
        timings={},
        iql_steps_per_s=1.0,
        per_candidate_s={},
        action_spread_ratio=0.1,
        near_copies=False,
        reward_agreement={},
        gone=3,
        wall_s=4.0,
    )
    r = IQLRound.from_dict(old)
    assert r.task_spec is None and r.picked_by is None and r.extra == dict(gone=3) and r.clock.wall_s == 4.0
    assert r.to_dict()["gone"] == 3 and "task_spec" not in r.to_dict()
    assert IQLRound.from_dict(r.to_dict()) == r


def test_learn_profile_reports_a_background_check_apart(tmp_path):
    """A CPU check started beside the MJX evaluation: its row is the wait, its own time is said
    apart and kept out of the total."""
    import subprocess
    import sys
    from pathlib import Path

    run = tmp_path / "learn_trot"
    (run / "stages").mkdir(parents=True)
    (run / "final").mkdir()
    records = dict(
        phase1_r0_train=dict(wall_s=100.0, compile=dict(compile_s=30.0, n_compiles=3)),
        final_eval=dict(wall_s=20.0, compile=dict(compile_s=5.0, n_compiles=1)),
        final_sim2sim=dict(wall_s=1.5, compile=dict(compile_s=0.0, n_compiles=0)),
    )
    for name, rec in records.items():
        (run / "stages" / f"{name}.json").write_text(json.dumps(rec))
    (run / "final" / "sim2sim.json").write_text(json.dumps(dict(background_wall_s=8.25)))
    script = Path(__file__).resolve().parents[1] / "benchmarks" / "learn_profile.py"
    out = subprocess.run([sys.executable, str(script), str(run)], capture_output=True, text=True, check=True)
    rows = {r["group"]: r for r in json.loads(out.stdout)["rows"]}
    assert rows["CPU sim-to-sim"]["wall_s"] == 1.5
    assert rows["CPU sim-to-sim"]["beside_s"] == 8.25
    assert rows["total"]["wall_s"] == 121.5 and "beside_s" not in rows["total"]
    md = subprocess.run([sys.executable, str(script), str(run), "--markdown"], capture_output=True, text=True)
    assert "CPU sim-to-sim 8.2 s" in md.stdout or "CPU sim-to-sim 8.3 s" in md.stdout
