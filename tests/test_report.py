"""report.html from a hand-made run directory (no MJX): every number says what it is."""

import json
from pathlib import Path

from maroesl_jax.pipeline.report import render_report


def _write(root: Path, rel: str, obj) -> None:
    path = root / rel
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(obj if isinstance(obj, str) else json.dumps(obj))


def fake_run(root: Path) -> Path:
    spec = dict(
        name="trot",
        stride_hz=2.5,
        duty=0.5,
        offsets=[0.0, 0.5, 0.5, 0.0],
        forward_speed=0.6,
        base_height=0.27,
        foot_clearance=0.08,
    )
    _write(
        root,
        "run.json",
        dict(
            mode="maroesl",
            video="demos/trot.mp4",
            video_sha256="ab" * 32,
            config=dict(render=False, finetune=dict(anchor="kl")),
            versions=dict(jax="0.7.0", mujoco="3.3.0", device="cpu"),
        ),
    )
    _write(root, "analysis.json", dict(gait="trot", gait_confidence=0.83, stride_hz=2.4, gait_spec=spec))
    _write(
        root,
        "final/eval.json",
        dict(
            episodes=2,
            episode_s=1.0,
            falls=0,
            fall_free_episodes=2,
            mean_forward_speed=0.1,
            commanded_speed=0.6,
            gait=dict(majority_class="pace"),
            gait_score=0.4,
        ),
    )
    _write(
        root,
        "final/sim2sim.json",
        dict(
            simulator="cpu_mujoco",
            episodes=2,
            episode_s=1.0,
            falls=1,
            fall_free_episodes=1,
            mean_forward_speed=0.05,
            notes=[],
        ),
    )
    _write(
        root,
        "summary.json",
        dict(
            final_policy_from="phase1",
            candidate="p1r0-c01",
            final_pick_note="the fine-tune judged lower",
            policy_rel="phase1/x",
        ),
    )
    for stage, wall in (("analyze", 30.0), ("phase1_round0_train", 120.0), ("final_eval", 60.0)):
        _write(root, f"stages/{stage}.json", dict(wall_s=wall))
    _write(
        root,
        "stages/phase3_finetune.json",
        dict(candidate="p2r0-c00", from_phase="phase2", iterations=2, env_steps=256, wall_s=90.0),
    )
    _write(
        root,
        "phase3/ppo/metrics/candidate_0.jsonl",
        "".join(
            json.dumps(dict(iteration=i, falls=f, episodes=n, fall_rate=f / n, step_reward=0.1)) + "\n"
            for i, f, n in ((1, 1.0, 1.0), (2, 3.0, 4.0))
        ),
    )
    _write(root, "phase1/round0/compile_status.json", [dict(id="p1r0-c01", ok=True, origin="template")])
    _write(
        root,
        "phase1/round0/ranking.json",
        dict(candidate_ids=["p1r0-c01"], scores=[71.5], reasons=["ok"], judge="offline"),
    )
    return root


def test_report_opens_with_a_summary_and_labels_its_numbers(tmp_path):
    page = render_report(fake_run(tmp_path / "run"))
    summary = page[page.index("<h2>Summary</h2>") : page.index("<h2>Video analysis")]
    assert page.index("<h2>Summary</h2>") < page.index("<h2>Candidates per round</h2>")
    assert (
        "learned pace (majority over the final episodes), video trot" in summary and ": different" in summary
    )
    assert (
        "0 in 2 episodes of 1 s (training model" in summary
        and "1 in 2 episodes of 1 s (full collisions" in summary
    )
    assert (
        "video analysis 0.50, phase 1: PPO candidates + dataset 2.00, phase 3: PPO fine-tune + final pick 1.50, "
        "final evaluation 1.00; total 5.00"
    ) in summary
    assert "from phase 1 (PPO), candidate p1r0-c01: the fine-tune judged lower" in summary
    assert "judge score (0-100)" in page and "nan" not in page.lower().replace("nano", "")
    # Training falls are counts of the episodes that ended, not a rate of 1.000 from one episode.
    assert "<td>1 / 1</td>" in page and "<td>3 / 4</td>" in page and "fall rate" not in page
    assert "256 env steps" in page and "0.0M" not in page
    assert "rendering is off in this run&#x27;s settings" in page
    # Dicts are small tables, not JSON.
    assert (
        "{&quot;" not in page
        and "<td>foot phase offsets FL / FR / RL / RR (cycles)</td><td>0.000 / 0.500" in page
    )
    assert "<td>jax</td><td>0.7.0</td>" in page
