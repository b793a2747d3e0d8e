"""`learn`: a Go2 skill from one video, in MA-ROESL's three phases (Algorithm 1 of the paper).

    analyze   video -> gait analysis, motion-aware frames, grids
    phase 1   N1 rounds: designer proposes K1 rewards -> one PPO population program (dataset
              collected) -> rollouts -> judge -> feedback
    phase 2   N2 rounds: designer proposes K2 rewards -> relabel the phase-1 dataset -> K2 IQL
              learners in one vmapped program -> rollouts -> judge -> feedback
    phase 3   PPO fine-tunes under the best phase-2 reward, from its IQL policy or the best phase-1
              policy, whichever the judge rates higher (design.phase3_start); the judge then
              compares the fine-tune with the best phase-1 policy and the better is final
              (design.final_guard)
    final     10 x 20 s evaluation, contact pattern, thigh plot, DTW, video, report.html

`baseline_sds` runs the SDS-style loop instead: uniform frames, and every candidate of every
round trained online with PPO.

Every step is a stage of the run directory (pipeline/rundir.py): rerunning on the same
directory skips finished stages, PPO resumes from its newest checkpoint, and candidate
evaluations are stored one by one, so a killed run continues where it stopped.

The stages read one context, pipeline/run.py's `Run`, and each returns a frozen record
(run.StageRecord) that its stage marker keeps. They live in their own modules: run_record.py
(the inputs, run.json, the analyze stage of analyze.py), candidates.py (propose, feedback),
phases.py (PPO rounds, phase 3), judging.py (rollouts and the judge), phase2.py (relabel + IQL
over K candidates) and final.py (the final evaluation, summary.json, report.html).
"""

from __future__ import annotations

import os

from maroesl_jax.pipeline.config import LearnConfig
from maroesl_jax.pipeline.final import finish
from maroesl_jax.pipeline.phase2 import iql_rounds
from maroesl_jax.pipeline.phases import (
    FinalPick,
    FineTune,
    best_overall,
    final_policy,
    finetune,
    phase3_start,
    pick_final,
    ppo_round,
)
from maroesl_jax.pipeline.run import PipelineError, candidate, policy_dir
from maroesl_jax.pipeline.run_record import start_run

__all__ = ["PipelineError", "baseline_sds", "learn"]


def learn(
    video: str | os.PathLike,
    out: str | os.PathLike,
    cfg: LearnConfig,
    *,
    gait_hint: str | None = None,
    task_hint: str = "",
) -> dict:
    """Run (or resume) MA-ROESL on one video; returns the summary also written to summary.json."""
    # Analyze the video: the gait, the motion-aware frames the designer sees, the demo the judge
    # compares with; the later stages' programs start building in the background (precompile).
    run = start_run(video, out, cfg, "maroesl", gait_hint, task_hint)
    d = cfg.design
    # Phase 1, per round: K1 candidate rewards -> one PPO program over all K1, collecting the
    # dataset -> the judge ranks their rollouts -> feedback to the designer.
    p1 = [
        ppo_round(run, "phase1", r, d.phase1_candidates, cfg.phase1, f"p1r{r}")
        for r in range(d.phase1_rounds)
    ]
    # Phase 2, per round: K2 candidate rewards relabel that dataset -> K2 IQL learners in one
    # program -> the judge -> feedback.
    p2 = iql_rounds(run, p1)
    # Phase 3: PPO fine-tunes under the best candidate's reward (phase 2's, else phase 1's), from its
    # offline policy or the phase-1 best, whichever the judge rates higher; then the judge keeps the
    # fine-tune or the best phase-1 policy, whichever rolls out better.
    best = best_overall(run, p1, p2)
    start = phase3_start(run, best, p1)
    tuned = run.stage("phase3_finetune", FineTune, lambda: finetune(run, best, p1, start))
    pick = run.stage("phase3_pick", FinalPick, lambda: pick_final(run, best, p1)) if d.final_guard else None
    # The final evaluation of the policy kept, its sim-to-sim checks, summary.json and report.html.
    final_dir, final_cand = final_policy(run, best, pick)
    return finish(
        run,
        final_dir,
        final_cand,
        dict(
            mode="maroesl",
            phase1=[j.to_dict() for j in p1],
            phase2=[j.to_dict() for j in p2],
            finetune_from=best.phase,
            finetune_start=tuned.start_from or best.phase,
            phase3_start_note=start.note if start else None,
            handoff=tuned.handoff(),
            final_policy_from=pick.final_policy_from if pick else "phase3",
            final_pick_note=pick.note if pick else "fine-tune final (design.final_guard off)",
        ),
    )


def baseline_sds(
    video: str | os.PathLike,
    out: str | os.PathLike,
    cfg: LearnConfig,
    *,
    gait_hint: str | None = None,
    task_hint: str = "",
) -> dict:
    """SDS-style loop: uniform frames; every candidate of every round is trained online with PPO.

    Rounds: phase1_rounds + phase2_rounds, with phase1_candidates then phase2_candidates per
    round, so both methods see the same number of candidates. PPO per round as in phase 1."""
    run = start_run(video, out, cfg, "sds", gait_hint, task_hint)
    d = cfg.design
    counts = [d.phase1_candidates] * d.phase1_rounds + [d.phase2_candidates] * d.phase2_rounds
    cfg_ppo = cfg.sds_ppo()
    rounds = [ppo_round(run, "sds", r, k, cfg_ppo, f"sds{r}") for r, k in enumerate(counts)]
    r_best, judged = max(enumerate(rounds), key=lambda t: t[1].best_score)
    cand = candidate(run, "sds", r_best, judged.best_id)
    return finish(
        run,
        policy_dir(run, "sds", r_best, cand.id),
        cand,
        dict(mode="sds", rounds=[j.to_dict() for j in rounds]),
    )
