"""The final stages: the final policy's evaluation in MJX (contact pattern, thigh plot, DTW, video)
and its sim-to-sim checks in CPU MuJoCo, which write final/; then `finish` writes summary.json and
report.html.
"""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path

import jax
import numpy as np

from maroesl_jax.fileio import atomic_savez
from maroesl_jax.pipeline.run import (
    CLOCK_KEYS,
    final_warmup_s,
    Run,
    StageClock,
    StageRecord,
    candidate_gait_spec,
    in_background,
    load_trained_policy,
)
from maroesl_jax.progress import waiting


@dataclasses.dataclass(frozen=True)
class FinalEvaluation(StageRecord):
    """The record of a final stage: its report, as final/eval.json (or final/sim2sim*.json) holds it.
    The keys are the evaluation's (evaluation.final_eval.EvalReport, evaluation.sim2sim.Sim2SimReport, and
    the plots, DTW and video notes of final_eval), or why a check was skipped or failed."""

    report: dict

    def to_dict(self) -> dict:
        return dict(self.report, **(self.clock.to_dict() if self.clock else {}))

    @classmethod
    def from_dict(cls, d: dict) -> FinalEvaluation:
        return cls({k: v for k, v in d.items() if k not in CLOCK_KEYS}, clock=StageClock.from_dict(d))


def final_eval(run: Run, final_dir: Path, cand) -> FinalEvaluation:
    from maroesl_jax.env import go2

    policy = load_trained_policy(final_dir)
    task = go2.task_from_gait(candidate_gait_spec(run, cand))
    # The clip's side of the video DTW needs no rollout: read on the host since the run started
    # (start_run), or now, beside the MJX work.
    clip_legs = run.clip_legs or (in_background(clip_leg_features, run.video) if run.cfg.render else None)
    report, episodes = _evaluate_final_policy(run, policy, task)
    dt = float(run.eval_env.params.ctrl_dt)
    # Plots, DTW and video show the first 8 s (or video_seconds, if longer) of the first evaluation
    # episode, as much of it as final_episode_s holds: no second rollout program to compile.
    steps = max(int(round(max(run.cfg.video_seconds, 2.0) / dt)), 400)
    traj = jax.tree.map(lambda x: x[:steps, :1], episodes)
    contacts, qpos = _save_rollout_and_contact_plots(run, traj, dt)
    extras = _thigh_plot(run, traj, len(contacts), dt)
    extras.update(demo_dtw(run, qpos, dt))
    if run.cfg.render:
        extras.update(_render_final_video(run, qpos, dt, clip_legs))
    out = dict(report.to_dict(), **extras)
    out.pop("gait_per_episode", None)
    run.rd.write_json("final/eval.json", out)
    return FinalEvaluation(out)


def _evaluate_final_policy(run: Run, policy, task):
    """(EvalReport, the episodes' trajectory): cfg.final_episodes MJX episodes of the final policy."""
    from maroesl_jax.evaluation.final_eval import evaluate

    cfg = run.cfg
    key = run.subkey("final")
    with waiting(
        f"[final] evaluating the final policy in MJX: {cfg.final_episodes} x {cfg.final_episode_s:g} s "
        "(compiling the rollout first)"
    ):
        return evaluate(
            policy,
            run.eval_env,
            key,
            gait_spec=run.demo.spec,
            task=task,
            n_episodes=cfg.final_episodes,
            episode_s=cfg.final_episode_s,
            warmup_s=final_warmup_s(cfg.final_episode_s),
            return_trajectory=True,
        )


def _save_rollout_and_contact_plots(run: Run, traj, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """(contacts, qpos) of the first episode; writes final/rollout.npz and the policy's and the demo's
    contact patterns."""
    from maroesl_jax.ppo import qpos_from_trajectory
    from maroesl_jax.rewards.gait_metrics import contacts_from_spec
    from maroesl_jax.rewards.plots import plot_contact_pattern

    spec = run.demo.spec
    rs = traj.reward_state
    contacts = np.asarray(rs.foot_contact)[:, 0]
    qpos = np.asarray(qpos_from_trajectory(traj))[:, 0]
    rd = run.rd
    atomic_savez(
        rd.path("final", "rollout.npz"),
        contacts=contacts,
        qpos=qpos,
        joint_pos=np.asarray(rs.joint_pos)[:, 0],
        terminated=np.asarray(traj.terminated)[:, 0],
    )
    show = min(len(contacts) * dt, 4.0)
    skip = min(1.0, len(contacts) * dt / 4)
    plot_contact_pattern(
        contacts,
        dt,
        str(rd.path("final", "contacts_policy.png")),
        title="policy (sim)",
        start_s=skip,
        duration_s=min(show, len(contacts) * dt - skip),
    )
    plot_contact_pattern(
        contacts_from_spec(spec, show, dt),
        dt,
        str(rd.path("final", "contacts_demo.png")),
        title=f"demo estimate: {spec.name} {spec.stride_hz:.2f} Hz, duty {spec.duty:.2f}",
    )
    return contacts, qpos


def _thigh_plot(run: Run, traj, n_steps: int, dt: float) -> dict:
    """Draws final/thigh_joints.png over a stable window; {} or {"thigh_plot": why it was not drawn}."""
    try:
        from maroesl_jax.evaluation.plots import plot_thigh_joints, stable_window

        window = min(300, n_steps - 1)
        start = stable_window(np.asarray(traj.terminated)[:, 0] > 0, window, skip=min(50, n_steps - window))
        plot_thigh_joints(
            np.asarray(traj.reward_state.joint_pos)[:, 0],
            dt,
            str(run.rd.path("final", "thigh_joints.png")),
            start=start,
            window=window,
        )
    except Exception as e:  # noqa: BLE001 - a fall inside the window: say so in the report
        return {"thigh_plot": f"not drawn: {e}"}
    return {}


VIDEO_FPS = 25.0
"""The final video's frame rate, to a whole number of control steps per frame: a phone clip's,
and half the steps to render and then read back for the video DTW (15-19 s of an H100 run's final
stage at 50 fps, session 23)."""


def _render_final_video(run: Run, qpos: np.ndarray, dt: float, clip_legs) -> dict:
    """Renders video_seconds of the rollout to final/rollout.mp4: its path and video DTW, or why not.
    clip_legs: a future of the clip's leg features (likeness.leg_features)."""
    cfg, rd = run.cfg, run.rd
    extras: dict = {}
    try:
        from maroesl_jax.env.render import render_rollout

        n = int(round(cfg.video_seconds / dt))
        every = max(1, int(round(1.0 / (dt * VIDEO_FPS))))  # every 2nd control step at 50 Hz
        with waiting(f"[final] rendering {cfg.video_seconds:g} s of the rollout to final/rollout.mp4"):
            render_rollout(qpos[:n:every], rd.path("final", "rollout.mp4"), fps=1.0 / (dt * every))
        extras["video"] = "final/rollout.mp4"
        extras.update(video_dtw(rd.path("final", "rollout.mp4"), clip_legs))
    except Exception as e:  # noqa: BLE001 - no GL on this host
        extras["video"] = f"not rendered: {e}"
    return extras


def demo_dtw(run: Run, qpos: np.ndarray, dt: float) -> dict:
    """Keypoint DTW to the demo, where the demo has keypoint ground truth (our generated clips)."""
    truth_path = run.video.with_suffix(".json")
    if not truth_path.exists():
        return {
            "dtw": None,
            "dtw_note": "no keypoint track for this video (only generated demo clips carry one)",
        }
    try:
        from maroesl_jax.env.go2_model import load_mj_model
        from maroesl_jax.evaluation.keypoints import clip_dtw

        truth = json.loads(truth_path.read_text())
        dist = clip_dtw(load_mj_model("full"), qpos, 1.0 / dt, truth)
        return {
            "dtw": dist,
            "dtw_note": "keypoint DTW to the demo's ground-truth track (clip camera, motion "
            "features; other gaits' rollouts score about 0.85 to 1.0)",
        }
    except Exception as e:  # noqa: BLE001 - informational
        return {"dtw": None, "dtw_note": f"not computed: {e}"}


def clip_leg_features(video: Path):
    from maroesl_jax.evaluation.likeness import leg_features

    return leg_features(video)


def video_dtw(rollout: Path, clip_legs) -> dict:
    """The rollout's likeness to the clip in the video analysis's feature space (any clip);
    clip_legs: a future of the clip's leg features."""
    try:
        from maroesl_jax.evaluation.likeness import feature_dtw, leg_features

        with waiting("[final] comparing the rollout's video with the clip (leg motion, DTW)"):
            dist = feature_dtw(clip_legs.result(), leg_features(rollout))
        return {
            "video_dtw": dist,
            "video_dtw_note": "DTW of the legs' motion relative to the trunk, read by the "
            "video analysis from the clip and from the rollout's video "
            "(lower is more alike; 0 is identical)",
        }
    except Exception as e:  # noqa: BLE001 - informational
        return {"video_dtw": None, "video_dtw_note": f"not computed: {e}"}


def finish(run: Run, final_dir: Path, cand, extra: dict) -> dict:
    """The final stages for the policy in `final_dir`, then summary.json (`extra`, the final
    records, the stage times and where the policy is) and report.html; returns the summary."""
    from maroesl_jax.pipeline import cpu_checks

    started = cpu_checks.start(run, final_dir, cand)  # they run while the MJX evaluation does
    final = run.stage("final_eval", FinalEvaluation, lambda: final_eval(run, final_dir, cand))
    if run.cfg.sim2sim:
        for model, (stage, _) in cpu_checks.STAGES.items():
            check = run.stage(
                stage,
                FinalEvaluation,
                lambda m=model: FinalEvaluation(
                    cpu_checks.final_sim2sim(run, final_dir, cand, m, started.get(m))
                ),
            )
            extra = dict(extra, **{cpu_checks.SUMMARY_KEYS[model]: check.to_dict()})
    from maroesl_jax.pipeline.report import write_report

    summary = dict(
        extra,
        final=final.to_dict(),
        stage_times=run.rd.stage_times(),
        stage_profile=run.rd.stage_profile(),
        resumed_stages=run.rd.resumed_stages(),
        run_dir=str(run.rd.root),
        policy=str(final_dir),
        policy_rel=os.path.relpath(final_dir, run.rd.root),
        candidate=cand.id,
        video=str(run.video),
        demo_spec=run.demo.spec.to_dict(),
        device=str(jax.devices()[0].device_kind),
    )
    run.rd.write_json("summary.json", summary)
    write_report(run.rd.root)
    run.rd.event("done")
    return summary
