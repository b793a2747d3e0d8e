"""Phase 2 in one call: relabel -> device data -> K vmapped IQL learners -> evaluate -> rank.

    p2 = run_phase2(dataset, reward_fns, env, key, gait_spec, judge=OfflineJudge(), candidate_ids=ids,
                    out_dir="runs/x/phase2")
    p2.best_id, p2.evaluation.order, p2.timings, p2.per_candidate_s
    export_candidate(path, p2.learner, p2.result.states, p2.stats, p2.best_index)

Timings are wall seconds of each stage (compiles included, as a user waits for them). The
IQL training is one program for all K, so a candidate's share of it is train_s / K; its
evaluation time is its own (`CandidateEval.wall_s`).

`iql_rounds` runs learn's phase 2 on it: per round, the designer proposes K2 rewards and one
`iql_round` stage relabels the phase-1 dataset with them, trains, judges and exports the K2
warm starts (`phase2/round<r>/warm/<candidate id>/`).
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import os
import sys
import time
from pathlib import Path
from typing import Any, Callable, Sequence

import jax
import numpy as np

from maroesl_jax import progress as progress_lines
from maroesl_jax.fileio import atomic_write_json
from maroesl_jax.gait import GaitSpec
from maroesl_jax.iql.config import IQLConfig
from maroesl_jax.iql.data import DataStats, make_device_data, relabel_rewards
from maroesl_jax.iql.diagnostics import action_spread, reward_judge_agreement, spread_note
from maroesl_jax.iql.export import actor_for_obs_norm
from maroesl_jax.evaluation.judge_rollouts import EvalConfig, OfflineEvaluation, evaluate_policies
from maroesl_jax.iql.learner import IQLLearner, IQLResult, make_learner, train
from maroesl_jax.pipeline.candidates import Proposal, propose, send_feedback
from maroesl_jax.pipeline.judging import Judgement, phase1_best
from maroesl_jax.pipeline.run import (
    PipelineError,
    Run,
    StageRecord,
    candidate_dir,
    candidate_gait_spec,
    load_candidates,
    load_trained_policy,
    optional,
    policy_dir,
    policy_meta,
    say,
)
from maroesl_jax.ppo.dataset import Dataset
from maroesl_jax.roles import Judge


@dataclasses.dataclass
class Phase2Result:
    candidate_ids: list[str]
    learner: IQLLearner
    result: IQLResult
    stats: DataStats
    evaluation: OfflineEvaluation
    timings: dict[str, float]  # relabel_s, data_s, train_s, eval_s, agreement_s, total_s
    action_spread: dict | None = None  # diagnostics.action_spread: are the K policies near copies?
    reward_agreement: dict | None = None  # diagnostics.reward_judge_agreement: rewards vs judge on the data

    @property
    def best_index(self) -> int:
        return self.evaluation.ranking.best_index

    @property
    def best_id(self) -> str:
        return self.candidate_ids[self.best_index]

    @property
    def per_candidate_s(self) -> dict[str, float]:
        """train_s / K (the shared program's share) + the candidate's own evaluation time."""
        share = self.timings["train_s"] / len(self.candidate_ids)
        return {c.candidate_id: share + c.wall_s for c in self.evaluation.candidates}

    def to_dict(self) -> dict:
        return dict(
            candidate_ids=self.candidate_ids,
            best_id=self.best_id,
            order=self.evaluation.order,
            scores=self.evaluation.scores(),
            timings=self.timings,
            per_candidate_s=self.per_candidate_s,
            iql_steps=self.result.steps,
            iql_steps_per_s=self.result.steps_per_s,
            iql_first_chunk_s=self.result.first_chunk_s,
            iql_stopped=self.result.stopped,
            iql_final_metrics=self.result.final_metrics(),
            data=self.stats.to_dict(),
            evaluation=self.evaluation.to_dict(),
            action_spread=self.action_spread,
            reward_agreement=self.reward_agreement,
        )


def _wait(show: bool, what: str):
    return progress_lines.waiting(what) if show else contextlib.nullcontext()


def run_phase2(
    dataset: Dataset,
    reward_fns: Sequence[Callable] | None,
    env: Any,
    key: jax.Array,
    gait_spec: GaitSpec,
    *,
    judge: Judge,
    candidate_ids: Sequence[str] | None = None,
    rewards: np.ndarray | None = None,
    cfg: IQLConfig = IQLConfig(),
    eval_cfg: EvalConfig = EvalConfig(),
    env_spec: Any = None,
    task: Any = None,
    out_dir: str | None = None,
    eval_key: jax.Array | None = None,
    progress: bool = True,
    demo: Any = None,
    init_policy: Any = None,
    rows: int | None = None,
    before_training: Callable[[], None] | None = None,
    pad_to: int | None = None,
) -> Phase2Result:
    """Train and judge K candidate rewards offline on one phase-1 dataset.

    reward_fns: K reward functions (compiled RewardFns, or callables s -> (total, comps)), or
    None when `rewards` [K, N] are given already. gait_spec: the demo's GaitSpec (evaluation target
    and task). judge: ranks the candidates (design.OfflineJudge() or a VLM judge). demo: what
    the judge compares against (DemoReference with the video's grid; default: the gait_spec alone).
    out_dir: frame grids and phase2.json. eval_key: the evaluation's reset key (default: split
    from key); pass the same one to compare with other policies on the same starts.
    init_policy: the PPO policy every IQL actor starts from (needed by, and only used with,
    cfg.actor_init "phase1"). rows: pad the device copy of the dataset to this many rows
    (iql.DeviceData.padded), so that datasets of other sizes share IQL's program.
    before_training: called once the data is on the device, before the learners are built.
    pad_to: the judge's rollouts run this many policies in one program (evaluate_policies).
    """
    _check_inputs(cfg, init_policy, reward_fns, rewards)
    k_key, e_key = jax.random.split(key)
    e_key = e_key if eval_key is None else eval_key
    t0 = time.perf_counter()
    rewards, ids, data, stats, t1 = _relabeled_device_data(
        dataset, reward_fns, rewards, candidate_ids, cfg, progress, rows
    )
    waited = time.perf_counter()
    if before_training is not None:
        before_training()
    t2 = time.perf_counter()
    waited = t2 - waited
    start = actor_for_obs_norm(init_policy, stats.obs_norm) if cfg.actor_init == "phase1" else None
    learner, result = _train_learners(dataset, data, cfg, k_key, progress, start)
    del data  # the K learners no longer need the device copy; free it before the rollouts
    t3 = time.perf_counter()
    policies = [learner.policy(result.states, stats, i) for i in range(len(ids))]
    spread = action_spread(policies, dataset)
    evaluation = _judge_policies(
        policies, env, e_key, gait_spec, ids, judge, eval_cfg, env_spec, task, out_dir, demo, progress, pad_to
    )
    t4 = time.perf_counter()
    agreement = reward_judge_agreement(dataset, rewards, gait_spec, ids)  # host NumPy, no training
    t5 = time.perf_counter()
    timings = _stage_timings(t0, t1, t2, t3, t4, t5)
    timings.update(data_s=timings["data_s"] - waited, build_wait_s=waited)  # before_training's wait
    p2 = Phase2Result(
        candidate_ids=ids,
        learner=learner,
        result=result,
        stats=stats,
        evaluation=evaluation,
        timings=timings,
        action_spread=spread,
        reward_agreement=agreement,
    )
    if progress:
        _print_phase2_summary(p2)
    if out_dir:
        atomic_write_json(os.path.join(out_dir, "phase2.json"), p2.to_dict())
    return p2


def _check_inputs(cfg: IQLConfig, init_policy, reward_fns, rewards) -> None:
    if cfg.actor_init == "phase1" and init_policy is None:
        raise ValueError('IQLConfig.actor_init "phase1" needs the policy to start from: pass init_policy')
    if cfg.actor_init == "phase1" and init_policy.net != cfg.network:
        raise ValueError(
            f"IQLConfig.actor_init \"phase1\": the phase-1 policy's network {init_policy.net} is not IQL's "
            f"{cfg.network}; give phase1, iql and finetune one network (the presets do)"
        )
    if (reward_fns is None) == (rewards is None):
        raise ValueError(
            "run_phase2 needs exactly one of reward_fns (to relabel) or rewards ([K, N], relabeled)"
        )


def _judge_policies(
    policies, env, key, gait_spec, ids, judge, eval_cfg, env_spec, task, out_dir, demo, progress, pad_to
):
    """The judge's OfflineEvaluation of the K policies' MJX rollouts (one program, padded to pad_to)."""
    with _wait(
        progress,
        f"[iql] {len(ids)} IQL policies x {eval_cfg.n_envs} rollouts of {eval_cfg.episode_s:g} s in MJX "
        "for the judge, in one program (the first call compiles it)",
    ):
        return evaluate_policies(
            policies,
            env,
            key,
            gait_spec,
            candidate_ids=ids,
            judge=judge,
            cfg=eval_cfg,
            env_spec=env_spec,
            task=task,
            out_dir=out_dir,
            demo=demo,
            pad_to=pad_to,
        )


def _stage_timings(t0: float, t1: float, t2: float, t3: float, t4: float, t5: float) -> dict[str, float]:
    """Phase2Result.timings from the perf_counter marks between the stages."""
    return dict(
        relabel_s=t1 - t0,
        data_s=t2 - t1,
        train_s=t3 - t2,
        eval_s=t4 - t3,
        agreement_s=t5 - t4,
        total_s=t5 - t0,
    )


def _relabeled_device_data(dataset, reward_fns, rewards, candidate_ids, cfg, progress, rows=None):
    """(rewards [K, N], candidate ids, device data, stats, the time the relabel ended): relabels with
    reward_fns unless the rewards are given, then copies the dataset to the device."""
    what = (
        f"[iql] relabeling the dataset with {len(reward_fns)} candidate rewards and putting it on the device"
        if rewards is None
        else "[iql] putting the relabeled dataset on the device"
    )
    with _wait(progress, what):  # one wait: the device copy can take as long as the relabel
        if rewards is None:
            rewards = relabel_rewards(dataset, reward_fns)
        relabeled_at = time.perf_counter()
        rewards = np.asarray(rewards)
        k = rewards.shape[0] if rewards.ndim == 2 else 1
        ids = [f"c{i}" for i in range(k)] if candidate_ids is None else [str(c) for c in candidate_ids]
        if len(ids) != k:
            raise ValueError(f"{len(ids)} candidate ids for {k} reward rows")
        data, stats = make_device_data(dataset, rewards, cfg, rows)
        jax.block_until_ready(data)
    return rewards, ids, data, stats, relabeled_at


def _train_learners(dataset: Dataset, data, cfg: IQLConfig, key: jax.Array, progress: bool, init_actor=None):
    """(learner, result): the K IQL learners, sized by the dataset's obs, privileged obs and action,
    trained in one program (each actor from `init_actor` where given)."""
    learner = make_learner(
        cfg,
        int(np.shape(dataset.obs)[-1]),
        int(np.shape(dataset.privileged_obs)[-1]),
        int(np.shape(dataset.action)[-1]),
    )
    return learner, train(learner, data, key, progress=progress, init_actor=init_actor)


def _print_phase2_summary(p2: Phase2Result) -> None:
    """Stderr lines: the stage times and order, the reward-judge agreement, and a near-copies note."""
    timings, agreement = p2.timings, p2.reward_agreement
    print(
        f"[iql] phase 2: {len(p2.candidate_ids)} candidates in {timings['total_s']:.1f} s "
        f"(train {timings['train_s']:.1f} s, eval {timings['eval_s']:.1f} s); order {p2.evaluation.order}",
        file=sys.stderr,
        flush=True,
    )
    rho = ", ".join(f"{c} {r:+.2f}" if r is not None else f"{c} -" for c, r in agreement["rho"].items())
    print(
        f"[iql] reward vs judge on the dataset (Spearman over {agreement['groups']} groups): {rho}",
        file=sys.stderr,
        flush=True,
    )
    note = spread_note(p2.action_spread)
    if note:
        print(f"[iql] note: {note}", file=sys.stderr, flush=True)


def pick_round_best(pick: str, judge_best: str, scores: dict, agreement: dict) -> tuple[str, str]:
    """(best id, how it was picked) of a phase-2 round; see DesignConfig.phase2_pick."""
    if pick != "agreement":
        return judge_best, "judge"
    measured = {c: r for c, r in agreement.items() if r is not None and c in scores}
    if not measured:
        return judge_best, "judge: the reward-judge agreement could not be measured on this dataset"
    # ties in agreement go to the judge's score
    return max(measured, key=lambda c: (measured[c], scores[c])), "reward-judge agreement"


# ----------------------------------------------------------------------------------- learn's phase 2


@dataclasses.dataclass(frozen=True)
class IQLRound(StageRecord):
    """A phase2_round<r>_iql record: the judge's scores of the round's IQL policies, the one picked, and
    the diagnostics of the offline ranking."""

    best_id: str
    best_score: float
    picked_by: str  # "judge", or "reward-judge agreement" (design.phase2_pick)
    scores: dict  # candidate id -> judge score
    timings: dict  # Phase2Result.timings
    iql_steps_per_s: float
    per_candidate_s: dict
    action_spread_ratio: float | None  # near 0: the K policies act alike (diagnostics.action_spread)
    near_copies: bool
    reward_agreement: dict  # candidate id -> Spearman rho of its reward with the judge on the dataset
    task_spec: GaitSpec | None = (
        optional()
    )  # the task it was judged under: the phase-1 best's clock and command
    actor_start: str | None = optional()  # "scratch", or the phase-1 policy the actors started as

    DECODE = dict(task_spec=GaitSpec.from_dict)


def phase1_dataset(run: Run) -> Dataset:
    """The transitions every phase-1 round collected: from memory when this process trained them, else from disk."""
    from maroesl_jax.ppo import concat_datasets, load_run_dataset

    rounds = [candidate_dir("phase1", r) for r in range(run.cfg.design.phase1_rounds)]
    parts = [
        run.datasets.pop(d) if d in run.datasets else load_run_dataset(str(run.rd.path(d, "ppo")))
        for d in rounds
    ]
    parts = [p for p in parts if p is not None]
    if not parts:
        raise PipelineError("phase 1 collected no transitions; set phase1.dataset.collect=true")
    return concat_datasets(parts, tag_sources=True) if len(parts) > 1 else parts[0]


def iql_round(run: Run, r: int, dataset: Dataset, task_spec: GaitSpec, phase1_policy: Path) -> IQLRound:
    """Round r's candidates relabel `dataset`, K IQL learners train in one program, the judge ranks them
    under `task_spec`, and each one's warm start for phase 3 is exported. phase1_policy: the
    phase-1 best's policy directory."""
    from maroesl_jax.env import go2
    from maroesl_jax.iql.export import export_candidate
    from maroesl_jax.pipeline import precompile
    from maroesl_jax.rewards import compile_reward

    d = candidate_dir("phase2", r)
    cands = load_candidates(run, "phase2", r)
    fns = [compile_reward(c.source) for c in cands]
    iql_cfg = run.cfg.iql
    if iql_cfg.devices:
        from maroesl_jax.sharding import usable_devices

        iql_cfg = dataclasses.replace(iql_cfg, devices=usable_devices(len(cands), iql_cfg.devices))
    # Padded, datasets of every size share one IQL program: the background build's, and through the
    # persistent cache another skill's (whose phase 1 stopped at another iteration).
    rows = run.cfg.phase1_dataset_rows() if iql_cfg.devices is None and precompile.cache_on() else None
    # iql.actor_init "phase1": every actor starts as the phase-1 best policy.
    init_policy = load_trained_policy(phase1_policy) if iql_cfg.actor_init == "phase1" else None
    # Judged under the phase-1 best's task: the dataset's gait clock and command, which is all
    # an offline policy can have learned; phase 3 and the final evaluation keep it.
    p2 = run_phase2(
        dataset,
        fns,
        run.eval_env,
        run.subkey(f"p2r{r}"),
        run.demo.spec,
        candidate_ids=[c.id for c in cands],
        cfg=iql_cfg,
        eval_cfg=run.cfg.eval,
        judge=run.judge,
        task=go2.task_from_gait(task_spec),
        out_dir=str(run.rd.path(d, "eval")),
        demo=run.demo,
        init_policy=init_policy,
        rows=rows,
        # The learners lower their programs as the background build did (precompile.wait).
        before_training=lambda: precompile.wait_iql(run.precompiling, iql_cfg, rows, len(cands)),
        pad_to=run.cfg.judge_population(),
    )
    for k, c in enumerate(cands):
        export_candidate(
            str(run.rd.path(d, "warm", c.id)),
            p2.learner,
            p2.result.states,
            p2.stats,
            k,
            metadata=policy_meta(run, c, "phase2"),
        )
    run.rd.write_json(f"{d}/phase2.json", p2.to_dict())
    run.rd.write_json(f"{d}/ranking.json", p2.evaluation.ranking.to_dict())
    scores = p2.evaluation.scores()
    best, picked_by = pick_round_best(
        run.cfg.design.phase2_pick, p2.best_id, scores, p2.reward_agreement["rho"]
    )
    say(
        f"[judge] {d}: "
        + ", ".join(f"{i} {s:.1f}" for i, s in scores.items())
        + f" -> best {best} ({picked_by})"
    )
    return IQLRound(
        best_id=best,
        best_score=float(scores[best]),
        picked_by=picked_by,
        scores=scores,
        timings=p2.timings,
        iql_steps_per_s=p2.result.steps_per_s,
        per_candidate_s=p2.per_candidate_s,
        action_spread_ratio=p2.action_spread["ratio"],
        near_copies=p2.action_spread["same_policy"],
        reward_agreement=p2.reward_agreement["rho"],
        task_spec=task_spec,
        actor_start=str(phase1_policy) if init_policy is not None else "scratch",
    )


def iql_rounds(run: Run, p1: list[Judgement]) -> list[IQLRound]:
    """Phase 2: design.phase2_rounds rounds of propose -> relabel + IQL + judge -> feedback, every one on
    the phase-1 dataset, under the best phase-1 candidate's task (the data's clock and command)."""
    cfg = run.cfg
    if cfg.design.phase2_rounds == 0:
        return []
    # Read once, inside the first IQL stage that runs, so its time is counted.
    dataset = functools.cache(lambda: phase1_dataset(run))
    r1, c1 = phase1_best(run, p1)
    task_spec = candidate_gait_spec(run, c1)
    p1_policy = policy_dir(run, "phase1", r1, c1.id)
    run.ctx = dataclasses.replace(run.ctx, fixed_task=task_spec)  # the designer is told the clock and command
    results = []
    for r in range(cfg.design.phase2_rounds):
        run.stage(
            f"phase2_round{r}_design",
            Proposal,
            lambda: propose(run, "phase2", r, cfg.design.phase2_candidates),
        )
        judged = run.stage(
            f"phase2_round{r}_iql", IQLRound, lambda: iql_round(run, r, dataset(), task_spec, p1_policy)
        )
        send_feedback(run, "phase2", r, judged.best_id, None)
        results.append(judged)
    return results
