"""The judge stage of a PPO round (and of phase 3's final pick): every trained candidate rolled out
in MJX, then ranked by the judge.

Each candidate's rollouts are stored on their own (`<round>/eval/<id>.json` and `.npz`), so a
resumed run skips the ones already done; `<round>/ranking.json` keeps the judge's verdict.
"""

from __future__ import annotations

import dataclasses
import os
import time
from pathlib import Path

import numpy as np

from maroesl_jax.fileio import atomic_savez
from maroesl_jax.pipeline.run import (
    PipelineError,
    Run,
    StageRecord,
    candidate,
    candidate_gait_spec,
    load_trained_policy,
    say,
)
from maroesl_jax.progress import waiting


@dataclasses.dataclass(frozen=True)
class Judgement(StageRecord):
    """A judge stage's record: the judge's scores of a round's candidates and its best."""

    best_id: str
    best_score: float
    scores: dict  # candidate id -> judge score
    fell_everywhere: bool  # every candidate fell in every evaluation episode
    evals: dict  # candidate id -> falls, episodes, forward_speed, gait_match, gait_class_fraction, wall_s


def judge_candidates(run: Run, cands, policy_dirs: list[Path], rel_dir: str, key) -> Judgement:
    """Roll out every candidate (each stored on its own, so a resumed run skips finished ones) and rank."""
    from maroesl_jax.design.offline_judge import OfflineJudge
    from maroesl_jax.env import go2
    from maroesl_jax.evaluation.judge_rollouts import evaluate_policies

    todo = [
        (c, pdir)
        for c, pdir in zip(cands, policy_dirs)
        if not run.rd.path(f"{rel_dir}/eval/{c.id}.json").exists()
    ]
    if todo:  # in one rollout program (each stored on its own: a resumed run skips the stored ones)
        t0 = time.perf_counter()
        with waiting(
            f"[eval] {', '.join(c.id for c, _ in todo)}: {run.cfg.eval.n_envs} rollouts of "
            f"{run.cfg.eval.episode_s:g} s each in MJX for the judge, in one program (the first call compiles)"
        ):
            out = evaluate_policies(
                [load_trained_policy(pdir) for _, pdir in todo],
                run.eval_env,
                key,
                run.demo.spec,
                judge=OfflineJudge(),
                candidate_ids=[c.id for c, _ in todo],
                cfg=run.cfg.eval,
                tasks=[go2.task_from_gait(candidate_gait_spec(run, c)) for c, _ in todo],
                out_dir=str(run.rd.path(rel_dir, "eval")),
                pad_to=run.cfg.judge_population(),
            )
        for (c, _), ce in zip(todo, out.candidates):
            _save_eval(run, f"{rel_dir}/eval/{c.id}", ce)
            run.rd.saved(
                "candidate_evaluated",
                candidate=c.id,
                wall_s=(time.perf_counter() - t0) / len(todo),
                falls=ce.falls,
                gait_match=ce.gait_match,
            )
    summaries, evals = [], []
    for c in cands:
        meta, summary = _load_eval(run, f"{rel_dir}/eval/{c.id}", c.id)
        summaries.append(summary)
        evals.append(meta)
    ranking = run.judge.rank(run.demo, summaries)
    run.rd.write_json(f"{rel_dir}/ranking.json", ranking.to_dict())
    best = int(ranking.best_index)
    n_envs = run.cfg.eval.n_envs  # `episodes` counts each env's unfinished last episode too
    fell_everywhere = all(e["falls"] >= max(n_envs, e["episodes"] - n_envs) for e in evals)
    scores = [float(x) for x in ranking.scores]
    say(
        f"[judge] {rel_dir}: "
        + ", ".join(f"{c.id} {s:.1f}" for c, s in zip(cands, scores))
        + f" -> best {cands[best].id}"
    )
    return Judgement(
        best_id=cands[best].id,
        best_score=scores[best],
        scores=dict(zip([c.id for c in cands], scores)),
        fell_everywhere=fell_everywhere,
        evals={
            e["candidate_id"]: {
                k: e[k]
                for k in ("falls", "episodes", "forward_speed", "gait_match", "gait_class_fraction", "wall_s")
            }
            for e in evals
        },
    )


def _save_eval(run: Run, rel: str, ce) -> None:
    s = ce.summary
    atomic_savez(
        run.rd.path(rel + ".npz"), contacts=s.contacts, base_height=s.base_height, roll=s.roll, pitch=s.pitch
    )
    run.rd.write_json(
        rel + ".json",
        dict(
            ce.to_dict(),
            summary=dict(
                dt=s.dt,
                falls=s.falls,
                episodes=s.episodes,
                forward_speed=s.forward_speed,
                grid=str(s.grid) if isinstance(s.grid, (str, os.PathLike)) else None,
                keypoint_dtw=s.keypoint_dtw,
            ),
        ),
    )


def _load_eval(run: Run, rel: str, candidate_id: str):
    """(the stored evaluation, its RolloutSummary for the judge)."""
    from maroesl_jax.roles import RolloutSummary

    meta = run.rd.read_json(rel + ".json")
    arr = np.load(run.rd.path(rel + ".npz"))
    s = meta["summary"]
    return meta, RolloutSummary(
        candidate_id=candidate_id,
        contacts=arr["contacts"],
        dt=s["dt"],
        base_height=arr["base_height"],
        roll=arr["roll"],
        pitch=arr["pitch"],
        falls=s["falls"],
        episodes=s["episodes"],
        forward_speed=s["forward_speed"],
        grid=s.get("grid"),
        keypoint_dtw=s.get("keypoint_dtw"),
    )


def check_falls(judged: Judgement, what: str, policies: Path, analysis: Path) -> None:
    """Raise when every candidate fell in every evaluation episode: nothing to build on."""
    if judged.fell_everywhere:
        raise PipelineError(
            f"every {what} candidate fell in every evaluation episode; the policies are kept in "
            f"{policies}. Train longer (--set phase1.num_iterations=... with a new "
            f"--out: a run dir keeps its settings) or check the gait estimate in {analysis}"
        )


def phase1_best(run: Run, p1: list[Judgement]):
    """(round, candidate) of the best-judged phase-1 candidate (the first round of equal scores)."""
    r, judged = max(enumerate(p1), key=lambda t: t[1].best_score)
    return r, candidate(run, "phase1", r, judged.best_id)
