"""The PPO stages: a round of K candidates trained in one PPO program (phase 1, which also collects
the dataset, and every round of the SDS loop), and phase 3, PPO fine-tuning the best candidate and
the judge's final pick between the fine-tune and the best phase-1 policy.

A round's PPO files are under `<phase>/round<r>/`: ppo/ (checkpoints, metrics, dataset),
policies/<candidate id>/ and traces/<candidate id>.json (reward terms per iteration); phase 3's
under phase3/.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import TYPE_CHECKING


from maroesl_jax.gait import GaitSpec
from maroesl_jax.pipeline.candidates import Proposal, propose, send_feedback
from maroesl_jax.pipeline.judging import Judgement, check_falls, judge_candidates, phase1_best
from maroesl_jax.pipeline import precompile
from maroesl_jax.pipeline.phase2 import IQLRound
from maroesl_jax.pipeline.stop_at_bar import bar_check
from maroesl_jax.pipeline.run import (
    PipelineError,
    Run,
    StageRecord,
    candidate,
    candidate_dir,
    candidate_gait_spec,
    fields_of,
    load_candidates,
    load_trained_policy,
    optional,
    plain,
    policy_dir,
    policy_meta,
    say,
)

if TYPE_CHECKING:
    from maroesl_jax.roles import CandidateReward


@dataclasses.dataclass(frozen=True)
class CandidateTraining:
    """One candidate of a PPO program: why it stopped early (NaN/inf), if it did, and its last metrics."""

    id: str
    stopped: dict | None  # ppo's StoppedCandidate, as a dict
    final: dict  # the numbers of its last metrics row

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> CandidateTraining:
        return cls(**d)


@dataclasses.dataclass(frozen=True)
class Training(StageRecord):
    """A PPO stage's record: one program's iterations and environment steps, and each candidate."""

    iterations: int
    env_steps: int
    train_s_this_call: float  # this attempt's training time (a resumed run's excludes the killed attempts')
    first_chunk_s: float | None  # its first chunk, compile included
    candidates: tuple[CandidateTraining, ...]
    stopped: tuple[dict, ...]  # the candidates that stopped early
    # Stopped at run.cfg.stop_at_bar before the budget: every candidate met it, or the others did and
    # these lagged (bar_checks.json says which); None: an older run.
    met_bar: bool | None

    DECODE = dict(candidates=lambda v: tuple(CandidateTraining.from_dict(c) for c in v), stopped=tuple)

    def alive(self, cands: list) -> list:
        """The candidates of `cands` (in training order) that trained to the end."""
        return [c for c, t in zip(cands, self.candidates) if t.stopped is None]


def check_training(phase: str, stopped: list, n_candidates: int, checkpoints: Path) -> None:
    """Raise when every candidate of a PPO program stopped on NaN (the others would have gone on)."""
    if n_candidates and len(stopped) >= n_candidates:
        section = "finetune" if phase == "phase3" else "phase1"
        raise PipelineError(
            f"{phase}: training became NaN/inf for every candidate ({stopped}); the last good "
            f"checkpoints are kept in {checkpoints}. Lower {section}.learning_rate "
            f"(--set {section}.learning_rate=3e-4, with a new --out: a run dir keeps its "
            f"settings) or check the reward code"
        )


def _tasks(cands, run: Run) -> list:
    """Each candidate's env task: its gait's clock and command."""
    from maroesl_jax.env import go2

    return [go2.task_from_gait(candidate_gait_spec(run, c)) for c in cands]


def train_population(
    run: Run, cands, cfg_ppo, rel_dir: str, phase: str, key, warm_start=None, incumbent=None
) -> Training:
    """Train every candidate of `cands` in one PPO program under `rel_dir`; saves their policies and
    traces. incumbent: the id of a policy that met the bar outside this population (bar_check)."""
    from maroesl_jax.ppo import make_train, run as ppo_run, save_policy
    from maroesl_jax.ppo.logging import read_metrics
    from maroesl_jax.rewards import compile_reward

    precompile.wait(run.precompiling, cfg_ppo, len(cands), warm_start is not None)
    fns = [compile_reward(c.source) for c in cands]
    if cfg_ppo.devices:  # K may have shrunk (failed candidates): use the most devices K divides evenly
        from maroesl_jax.sharding import usable_devices

        cfg_ppo = dataclasses.replace(cfg_ppo, devices=usable_devices(len(cands), cfg_ppo.devices))
    trainer = make_train(cfg_ppo, run.env, fns)
    trainer = precompile.with_built(run.precompiling, trainer, fns, cfg_ppo, warm_start is not None)
    bar = run.cfg.stop_at_bar.for_population(warm=warm_start is not None)
    tasks = _tasks(cands, run)
    try:
        res = ppo_run(
            trainer,
            key,
            run_dir=str(run.rd.path(rel_dir, "ppo")),
            tasks=tasks,  # Trainer.stack_tasks stacks them over K
            warm_start=warm_start,
            metadata=dict(candidates=[c.id for c in cands], phase=phase),
            on_save=lambda it: run.rd.saved("ppo_checkpoint", iteration=it),
            on_chunk=precompile.after_first_chunk(
                run.precompiling,
                bar_check(run, trainer, cands, tasks, rel_dir, run.subkey(f"bar-{rel_dir}"), bar, incumbent)
                if bar.enabled
                else None,
            ),
            stop_is_final=True,
        )
    finally:  # a stage that runs no chunk (a resumed PPO already at its end) holds no build back
        precompile.release(run.precompiling)
    if phase == "phase1" and res.dataset is not None and run.cfg.design.phase2_rounds > 0:
        run.datasets[rel_dir] = res.dataset
    stopped = {s.candidate: dataclasses.asdict(s) for s in res.stopped}
    per_cand = []
    for k, c in enumerate(cands):
        save_policy(
            str(run.rd.path(rel_dir, "policies", c.id)),
            trainer.policy(res.state, k),
            policy_meta(run, c, phase),
        )
        # From the metrics files, not res.metrics: after a resume those hold only this call's iterations.
        rows = read_metrics(str(run.rd.path(rel_dir, "ppo")), k)
        last = {n: v for n, v in (rows[-1] if rows else {}).items() if isinstance(v, (int, float))}
        traces = {
            n.split("/", 1)[1]: [r.get(n) for r in rows]
            for n in (rows[0] if rows else {})
            if n.startswith("reward/")
        }
        run.rd.write_json(f"{rel_dir}/traces/{c.id}.json", traces)
        per_cand.append(CandidateTraining(id=c.id, stopped=stopped.get(k), final=last))
    check_training(phase, list(stopped.values()), len(cands), run.rd.root / rel_dir / "ppo" / "checkpoints")
    return Training(
        iterations=res.iterations,
        env_steps=res.env_steps,
        train_s_this_call=res.train_s,
        first_chunk_s=res.first_chunk_s,
        candidates=tuple(per_cand),
        stopped=tuple(stopped.values()),
        met_bar=res.ended_early,
    )


def ppo_round(run: Run, phase: str, r: int, k: int, cfg_ppo, tag: str) -> Judgement:
    """Round r of phase 1 or of the SDS loop: the designer proposes k rewards, one PPO program trains
    them all, the judge ranks their rollouts and its verdict goes back to the designer. `tag` names
    the round's keys (Run.subkey)."""
    d = candidate_dir(phase, r)
    run.stage(f"{phase}_round{r}_design", Proposal, lambda: propose(run, phase, r, k))
    cands = load_candidates(run, phase, r)
    trained = run.stage(
        f"{phase}_round{r}_train",
        Training,
        lambda: train_population(run, cands, cfg_ppo, d, phase, run.subkey(tag)),
    )
    alive = trained.alive(cands)
    judged = run.stage(
        f"{phase}_round{r}_judge",
        Judgement,
        lambda: judge_candidates(
            run, alive, [policy_dir(run, phase, r, c.id) for c in alive], d, run.subkey(f"eval-{tag}")
        ),
    )
    if phase == "phase1":  # phases 2 and 3 build on it
        check_falls(judged, f"phase-1 round {r}", run.rd.root / d / "policies", run.rd.root / "analysis.json")
    send_feedback(run, phase, r, judged.best_id, f"{d}/traces")
    return judged


# ----------------------------------------------------------------------------------- phase 3


@dataclasses.dataclass(frozen=True)
class Best:
    """The candidate phase 3 fine-tunes: phase 2's best, else phase 1's, and the task it is trained under."""

    candidate: CandidateReward
    phase: str
    round: int
    task_spec: GaitSpec

    @property
    def round_dir(self) -> str:
        return candidate_dir(self.phase, self.round)


def best_overall(run: Run, p1: list[Judgement], p2: list[IQLRound]) -> Best:
    if p2:
        r, judged = max(enumerate(p2), key=lambda t: t[1].best_score)
        cand = candidate(run, "phase2", r, judged.best_id)
        # phase 2 judged it under the phase-1 best's task (a record of an older version does not say)
        return Best(cand, "phase2", r, judged.task_spec or candidate_gait_spec(run, cand))
    r, judged = max(enumerate(p1), key=lambda t: t[1].best_score)
    cand = candidate(run, "phase1", r, judged.best_id)
    return Best(cand, "phase1", r, candidate_gait_spec(run, cand))


@dataclasses.dataclass(frozen=True)
class FineTune(Training):
    """The phase3_finetune record: the PPO program's, which candidate's reward it fine-tuned under
    (from_phase: that candidate's phase), from which phase's policy it started, and from which policy
    std (an IQL warm start; none of it from a phase-1 policy)."""

    candidate: str
    from_phase: str
    start_from: str | None = optional()  # "phase2" (IQL) or "phase1"; older runs: from_phase
    handoff_std: str | float | None = optional()  # cfg.handoff_std
    iql_std: tuple[float, ...] | None = optional()  # the IQL policy's own std per joint
    start_std: tuple[float, ...] | None = optional()  # the std the fine-tune started from

    DECODE = dict(Training.DECODE, iql_std=tuple, start_std=tuple)

    def handoff(self) -> dict:
        """The summary's `handoff`: the three std fields, those that are set."""
        return {
            k: plain(v)
            for k, v in (
                ("handoff_std", self.handoff_std),
                ("iql_std", self.iql_std),
                ("start_std", self.start_std),
            )
            if v is not None
        }


def _handoff(run: Run, warm, p1: list[Judgement]):
    """The IQL warm start with its std capped as cfg.handoff_std says, and what was done."""
    from maroesl_jax.iql import policy_std, with_max_std

    mode = run.cfg.handoff_std
    iql_std = policy_std(warm.policy)
    if mode == "phase1":
        r1, c1 = phase1_best(run, p1)
        warm = with_max_std(warm, policy_std(load_trained_policy(policy_dir(run, "phase1", r1, c1.id))))
    elif mode != "iql":
        warm = with_max_std(warm, float(mode))
    return warm, dict(
        handoff_std=mode, iql_std=tuple(iql_std.tolist()), start_std=tuple(policy_std(warm.policy).tolist())
    )


@dataclasses.dataclass(frozen=True)
class StartPick(Judgement):
    """The phase3_start record: the judge's scores of the phase-2 pick's IQL policy and the best
    phase-1 policy on the same starts, and which of them phase 3 fine-tunes (design.phase3_start)."""

    start_from: str  # "phase2" or "phase1"
    phase1_round: int
    phase1_candidate: str
    note: str


@dataclasses.dataclass(frozen=True)
class _Duel:
    """A policy judged beside the best phase-1 policy, both under phase 3's task."""

    judged: Judgement
    mine: CandidateReward  # id prefixed by the duel's label
    rival: CandidateReward  # the phase-1 best, id "phase1-<id>"
    phase1_round: int
    phase1_candidate: CandidateReward

    @property
    def scores(self) -> tuple[float, float]:
        return self.judged.scores[self.mine.id], self.judged.scores[self.rival.id]


def _duel_phase1(run: Run, best: Best, p1: list[Judgement], label: str, policy: Path, rel_dir: str, key: str):
    """Judge `policy` (as "<label>-<best's id>") beside the best phase-1 policy on the same starts."""
    r1, c1 = phase1_best(run, p1)
    mine = dataclasses.replace(best.candidate, id=f"{label}-{best.candidate.id}", spec=best.task_spec)
    rival = dataclasses.replace(c1, id=f"phase1-{c1.id}", spec=best.task_spec)
    dirs = [policy, policy_dir(run, "phase1", r1, c1.id)]
    judged = judge_candidates(run, [mine, rival], dirs, rel_dir, run.subkey(key))
    return _Duel(judged, mine, rival, r1, c1)


def pick_start(run: Run, best: Best, p1: list[Judgement]) -> StartPick:
    """Judge the IQL policy of phase 2's pick beside the best phase-1 policy, both under the task
    phase 3 trains (ties: IQL, as in the paper)."""
    cand = best.candidate
    warm_policy = run.rd.path(best.round_dir, "warm", cand.id, "policy")
    duel = _duel_phase1(run, best, p1, "iql", warm_policy, "phase3/start", "p3-start")
    (a, b), c1 = duel.scores, duel.phase1_candidate
    from_iql = a >= b
    note = (
        f"fine-tuning the IQL policy of {cand.id} (judge {a:.2f} against {b:.2f} for the phase-1 best)"
        if from_iql
        else f"the IQL policy of {cand.id} judged lower ({a:.2f}) than the phase-1 best {c1.id} ({b:.2f}): "
        f"fine-tuning the phase-1 policy under {cand.id}'s reward"
    )
    say(f"[maroesl] phase 3: {note}")
    return StartPick(
        **fields_of(duel.judged),
        start_from="phase2" if from_iql else "phase1",
        phase1_round=duel.phase1_round,
        phase1_candidate=c1.id,
        note=note,
    )


def phase3_start(run: Run, best: Best, p1: list[Judgement]) -> StartPick | None:
    """The phase3_start stage where there is a choice (design.phase3_start "better" after phase 2).
    A run whose fine-tune began before this stage existed keeps the IQL start it began from."""
    if best.phase != "phase2" or run.cfg.design.phase3_start != "better":
        return None
    if run.rd.path("phase3", "ppo").exists() and not run.rd.path("stages", "phase3_start.json").exists():
        say("[maroesl] phase 3: resuming a fine-tune that started from the IQL policy")
        return None
    return run.stage("phase3_start", StartPick, lambda: pick_start(run, best, p1))


def finetune(run: Run, best: Best, p1: list[Judgement], start: StartPick | None = None) -> FineTune:
    """Phase 3: PPO fine-tunes under `best`'s reward, from its IQL warm start (or the phase-1 policy
    that `start` says judged better, or `best`'s own phase-1 policy)."""
    from maroesl_jax.iql.export import load_warm_start
    from maroesl_jax.ppo import WarmStart

    cand, handoff = best.candidate, {}
    start_from = best.phase
    if best.phase == "phase2" and (start is None or start.start_from == "phase2"):
        warm, _ = load_warm_start(str(run.rd.path(best.round_dir, "warm", cand.id)))
        warm, handoff = _handoff(run, warm, p1)
    elif best.phase == "phase2":
        start_from = "phase1"
        path = policy_dir(run, "phase1", start.phase1_round, start.phase1_candidate)
        warm = WarmStart(policy=load_trained_policy(path))
    else:
        warm = WarmStart(policy=load_trained_policy(run.rd.path(best.round_dir, "policies", cand.id)))
    out = train_population(
        run,
        [dataclasses.replace(cand, spec=best.task_spec)],
        run.cfg.finetune,
        "phase3",
        "phase3",
        run.subkey("p3"),
        warm_start=warm,
        incumbent=phase1_best_at_bar(run, p1),
    )
    return FineTune(
        **fields_of(out), candidate=cand.id, from_phase=best.phase, start_from=start_from, **handoff
    )


def phase1_best_at_bar(run: Run, p1: list[Judgement]) -> str | None:
    """The id of the phase-1 best (the final pick's fallback) if it met the bar at its round's
    last check, else None (also without the final pick, design.final_guard: no fallback)."""
    if not p1 or not run.cfg.design.final_guard:
        return None
    r1, c1 = phase1_best(run, p1)
    checks = run.rd.read_json(f"{candidate_dir('phase1', r1)}/bar_checks.json", default=[])
    return c1.id if checks and checks[-1]["misses"].get(c1.id) == [] else None


@dataclasses.dataclass(frozen=True)
class FinalPick(Judgement):
    """The phase3_pick record: the judge's scores of the fine-tune and the best phase-1 policy, and
    which of them is final."""

    final_policy_from: str  # "phase3" or "phase1"
    policy: str  # the kept policy's directory (when it ran: the run dir may have moved since)
    candidate: str
    phase1_round: int
    note: str
    compared_with: str


def pick_final(run: Run, best: Best, p1: list[Judgement]) -> FinalPick:
    """Judge the fine-tuned policy beside the best phase-1 policy (same task, starts and judge) and
    name the better one (ties: the fine-tune). Why: phase 3 trains under a reward that was only ever
    judged offline, and the offline ranking can pick a flawed reward whose fine-tune then drifts
    (H200, session 5: a pick without velocity tracking slowed from 0.59 to 0.27 m/s in 300 iterations)."""
    cand = best.candidate
    tuned_policy = run.rd.path("phase3", "policies", cand.id)
    duel = _duel_phase1(run, best, p1, "finetuned", tuned_policy, "phase3/pick", "pick")
    (a, b), c1, r1 = duel.scores, duel.phase1_candidate, duel.phase1_round
    keep_tuned = a >= b
    note = (
        f"fine-tuned policy kept (judge {a:.2f} against {b:.2f} for the phase-1 best)"
        if keep_tuned
        else f"the fine-tune judged lower ({a:.2f}) than the phase-1 best {c1.id} ({b:.2f}): keeping the phase-1 policy"
    )
    say(f"[maroesl] phase 3: {note}")
    return FinalPick(
        **fields_of(duel.judged),
        final_policy_from="phase3" if keep_tuned else "phase1",
        policy=str(tuned_policy if keep_tuned else policy_dir(run, "phase1", r1, c1.id)),
        candidate=cand.id if keep_tuned else c1.id,
        phase1_round=r1,
        note=note,
        compared_with=duel.rival.id if keep_tuned else duel.mine.id,
    )


def final_policy(run: Run, best: Best, pick: FinalPick | None):
    """(directory, candidate under the task it was trained for) of the final policy: the fine-tune,
    or the phase-1 policy that the final pick kept."""
    if (
        pick is not None and pick.final_policy_from == "phase1"
    ):  # rebuilt, not read: the run dir may have moved
        cand = candidate(run, "phase1", pick.phase1_round, pick.candidate)
        path = policy_dir(run, "phase1", pick.phase1_round, pick.candidate)
    else:
        cand, path = best.candidate, run.rd.path("phase3", "policies", best.candidate.id)
    return path, dataclasses.replace(cand, spec=best.task_spec)
