"""`learn`: a Go2 skill from one video, in MA-ROESL's three phases (Algorithm 1 of the paper).

    analyze   video -> gait analysis, motion-aware frames, grids
    phase 1   N1 rounds: designer proposes K1 rewards -> one PPO population program (dataset
              collected) -> rollouts -> judge -> feedback
    phase 2   N2 rounds: designer proposes K2 rewards -> relabel the phase-1 dataset -> K2 IQL
              learners in one vmapped program -> rollouts -> judge -> feedback
    phase 3   PPO fine-tunes the best IQL policy under its own reward; the judge then compares it
              with the best phase-1 policy and the better is final (design.final_guard)
    final     10 x 20 s evaluation, contact pattern, thigh plot, DTW, video, report.html

`baseline_sds` runs the SDS-style loop instead: uniform frames, and every candidate of every
round trained online with PPO.

Every step is a stage of the run directory (pipeline/rundir.py): rerunning on the same
directory skips finished stages, PPO resumes from its newest checkpoint, and candidate
evaluations are stored one by one, so a killed run continues where it stopped.

The stages read one context, pipeline/run.py's `Run`. Some live in their own modules: analyze.py,
candidates.py (propose, feedback), phase2.py (IQL over K candidates), final.py; run_record.py pins
a run directory's arguments.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import os
import time
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from maroesl_jax.fileio import atomic_savez, writable_dir
from maroesl_jax.gait import GaitSpec
from maroesl_jax.pipeline.analyze import analysis_view, analyze_video
from maroesl_jax.pipeline.candidates import propose, send_feedback
from maroesl_jax.pipeline.config import LearnConfig
from maroesl_jax.pipeline.final import SIM2SIM_STAGES, final_eval, final_sim2sim
from maroesl_jax.pipeline.run import (PipelineError, Run, candidate, candidate_dir, candidate_gait_spec,
                                      load_candidates, load_trained_policy, policy_dir, say)
from maroesl_jax.pipeline.run_record import init_run_dir
from maroesl_jax.pipeline.rundir import RunDir
from maroesl_jax.progress import waiting



def _validate_inputs(cfg: LearnConfig, gait_hint: str | None) -> tuple[str | None, Any, Any]:
    """Everything that can be checked before the run directory is touched: (gait, EnvParams, VLMConfig)."""
    from maroesl_jax.env.params import make_params
    from maroesl_jax.gait import canonical_gait

    gait = canonical_gait(gait_hint) if gait_hint else None
    params = make_params(cfg.env)
    vlm = None
    if cfg.design.designer == "vlm" or cfg.design.judge == "vlm":
        from maroesl_jax.design.vlm_client import VLMConfig

        path = Path(cfg.design.vlm_config)
        if not path.exists():
            raise ValueError(f"VLM config {path} does not exist; see docs/vlm.md for its fields")
        try:
            vlm = VLMConfig.from_dict(json.loads(path.read_text()))
        except json.JSONDecodeError as e:
            raise ValueError(f"VLM config {path} is not valid JSON: {e}") from e
    if cfg.design.phase2_rounds > 0 and not cfg.phase1.dataset.collect:
        raise ValueError("phase 2 relabels the phase-1 dataset: set phase1.dataset.collect=true, or "
                         "design.phase2_rounds=0")
    if cfg.design.phase2_rounds == 0 and cfg.phase1.network != cfg.finetune.network:
        raise ValueError("with design.phase2_rounds=0 phase 3 starts from a phase-1 policy: phase1.network and "
                         "finetune.network must be equal")
    return gait, params, vlm


# ----------------------------------------------------------------------------------- candidates



def _phase1_best(run: Run, p1: list[dict]) -> tuple[int, Any]:
    """(round, candidate) of the best-judged phase-1 candidate (the first round of equal scores)."""
    r, judged = max(enumerate(p1), key=lambda t: t[1]["best_score"])
    return r, candidate(run, "phase1", r, judged["best_id"])


def _tasks(cands, run: Run):
    from maroesl_jax.env import go2

    tasks = [go2.task_from_gait(candidate_gait_spec(run, c)) for c in cands]
    return jax.tree.map(lambda *x: jnp.stack(x), *tasks)


def _policy_meta(run: Run, cand, phase: str) -> dict:
    from maroesl_jax.env import go2

    spec = candidate_gait_spec(run, cand)
    return dict(candidate_id=cand.id, phase=phase, gait_spec=spec.to_dict(),
                env_params=dataclasses.asdict(go2.params_for_gait(run.env.params, spec)), reward_source=cand.source)


# ----------------------------------------------------------------------------------- outcome checks

def check_training(phase: str, stopped: list, n_candidates: int, checkpoints: Path) -> None:
    """Raise when every candidate of a PPO program stopped on NaN (the others would have gone on)."""
    if n_candidates and len(stopped) >= n_candidates:
        section = "finetune" if phase == "phase3" else "phase1"
        raise PipelineError(f"{phase}: training became NaN/inf for every candidate ({stopped}); the last good "
                            f"checkpoints are kept in {checkpoints}. Lower {section}.learning_rate "
                            f"(--set {section}.learning_rate=3e-4, with a new --out: a run dir keeps its "
                            f"settings) or check the reward code")


def check_falls(judged: dict, what: str, policies: Path, analysis: Path) -> None:
    """Raise when every candidate fell in every evaluation episode: nothing to build on."""
    if judged["fell_everywhere"]:
        raise PipelineError(f"every {what} candidate fell in every evaluation episode; the policies are kept in "
                            f"{policies}. Train longer (--set phase1.num_iterations=... with a new "
                            f"--out: a run dir keeps its settings) or check the gait estimate in {analysis}")


# ----------------------------------------------------------------------------------- PPO stages

def _train_population(run: Run, cands, cfg_ppo, rel_dir: str, phase: str, key, warm_start=None) -> dict:
    from maroesl_jax.ppo import make_train, run as ppo_run, save_policy
    from maroesl_jax.ppo.logging import read_metrics
    from maroesl_jax.rewards import compile_reward

    fns = [compile_reward(c.source) for c in cands]
    if cfg_ppo.devices:  # K may have shrunk (failed candidates): use the most devices K divides evenly
        from maroesl_jax.sharding import usable_devices

        cfg_ppo = dataclasses.replace(cfg_ppo, devices=usable_devices(len(cands), cfg_ppo.devices))
    trainer = make_train(cfg_ppo, run.env, fns)
    res = ppo_run(trainer, key, run_dir=str(run.rd.path(rel_dir, "ppo")), tasks=_tasks(cands, run),
                  warm_start=warm_start, metadata=dict(candidates=[c.id for c in cands], phase=phase),
                  on_save=lambda it: run.rd.saved("ppo_checkpoint", iteration=it))
    if phase == "phase1" and res.dataset is not None and run.cfg.design.phase2_rounds > 0:
        run.datasets[rel_dir] = res.dataset
    stopped = {s.candidate: dataclasses.asdict(s) for s in res.stopped}
    per_cand = []
    for k, c in enumerate(cands):
        save_policy(str(run.rd.path(rel_dir, "policies", c.id)), trainer.policy(res.state, k),
                    _policy_meta(run, c, phase))
        # From the metrics files, not res.metrics: after a resume those hold only this call's iterations.
        rows = read_metrics(str(run.rd.path(rel_dir, "ppo")), k)
        last = {n: v for n, v in (rows[-1] if rows else {}).items() if isinstance(v, (int, float))}
        traces = {n.split("/", 1)[1]: [r.get(n) for r in rows] for n in (rows[0] if rows else {})
                  if n.startswith("reward/")}
        run.rd.write_json(f"{rel_dir}/traces/{c.id}.json", traces)
        per_cand.append(dict(id=c.id, stopped=stopped.get(k), final=last))
    check_training(phase, list(stopped.values()), len(cands), run.rd.root / rel_dir / "ppo" / "checkpoints")
    return dict(iterations=res.iterations, env_steps=res.env_steps, train_s_this_call=res.train_s,
                first_chunk_s=res.first_chunk_s, candidates=per_cand, stopped=list(stopped.values()))


# ----------------------------------------------------------------------------------- evaluation

def _summary_arrays(summary) -> dict:
    return dict(contacts=summary.contacts, base_height=summary.base_height, roll=summary.roll, pitch=summary.pitch)


def _save_eval(run: Run, rel: str, ce) -> None:
    s = ce.summary
    atomic_savez(run.rd.path(rel + ".npz"), **_summary_arrays(s))
    run.rd.write_json(rel + ".json", dict(ce.to_dict(), summary=dict(
        dt=s.dt, falls=s.falls, episodes=s.episodes, forward_speed=s.forward_speed,
        grid=str(s.grid) if isinstance(s.grid, (str, os.PathLike)) else None, keypoint_dtw=s.keypoint_dtw)))


def _load_summary(run: Run, rel: str, candidate_id: str):
    from maroesl_jax.roles import RolloutSummary

    meta = run.rd.read_json(rel + ".json")
    arr = np.load(run.rd.path(rel + ".npz"))
    s = meta["summary"]
    return meta, RolloutSummary(candidate_id=candidate_id, contacts=arr["contacts"], dt=s["dt"],
                                base_height=arr["base_height"], roll=arr["roll"], pitch=arr["pitch"],
                                falls=s["falls"], episodes=s["episodes"], forward_speed=s["forward_speed"],
                                grid=s.get("grid"), keypoint_dtw=s.get("keypoint_dtw"))


def _evaluate_and_judge(run: Run, cands, policy_dirs: list[Path], rel_dir: str, key) -> dict:
    """Roll out every candidate (each stored on its own, so a resumed run skips finished ones) and rank."""
    from maroesl_jax.design.offline_judge import OfflineJudge
    from maroesl_jax.env import go2
    from maroesl_jax.iql.evaluate import evaluate_policies

    summaries, evals = [], []
    for c, pdir in zip(cands, policy_dirs):
        rel = f"{rel_dir}/eval/{c.id}"
        if not run.rd.path(rel + ".json").exists():
            t0 = time.perf_counter()
            with waiting(f"[eval] {c.id}: {run.cfg.eval.n_envs} rollouts of {run.cfg.eval.episode_s:g} s in MJX "
                         "for the judge (the first one compiles)"):
                out = evaluate_policies([load_trained_policy(pdir)], run.eval_env, key, run.demo.spec,
                                        judge=OfflineJudge(), candidate_ids=[c.id], cfg=run.cfg.eval,
                                        task=go2.task_from_gait(candidate_gait_spec(run, c)),
                                        out_dir=str(run.rd.path(rel_dir, "eval")))
            _save_eval(run, rel, out.candidates[0])
            run.rd.saved("candidate_evaluated", candidate=c.id, wall_s=time.perf_counter() - t0,
                         falls=out.candidates[0].falls, gait_match=out.candidates[0].gait_match)
        meta, summary = _load_summary(run, rel, c.id)
        summaries.append(summary)
        evals.append(meta)
    ranking = run.judge.rank(run.demo, summaries)
    run.rd.write_json(f"{rel_dir}/ranking.json", ranking.to_dict())
    best = int(ranking.best_index)
    n_envs = run.cfg.eval.n_envs  # `episodes` counts each env's unfinished last episode too
    fell_everywhere = all(e["falls"] >= max(n_envs, e["episodes"] - n_envs) for e in evals)
    scores = [float(x) for x in ranking.scores]
    say(f"[judge] {rel_dir}: " + ", ".join(f"{c.id} {s:.1f}" for c, s in zip(cands, scores))
         + f" -> best {cands[best].id}")
    return dict(best_id=cands[best].id, best_score=scores[best], scores=dict(zip([c.id for c in cands], scores)),
                fell_everywhere=fell_everywhere,
                evals={e["candidate_id"]: {k: e[k] for k in ("falls", "episodes", "forward_speed", "gait_match",
                                                              "gait_class_fraction", "wall_s")} for e in evals})


# ----------------------------------------------------------------------------------- phases

def _phase1(run: Run) -> list[dict]:
    cfg = run.cfg
    results = []
    for r in range(cfg.design.phase1_rounds):
        d = candidate_dir("phase1", r)
        run.stage(f"phase1_round{r}_design", lambda: propose(run, "phase1", r, cfg.design.phase1_candidates))
        cands = load_candidates(run, "phase1", r)
        train = run.stage(f"phase1_round{r}_train",
                          lambda: _train_population(run, cands, cfg.phase1, d, "phase1", run.subkey(f"p1r{r}")))
        alive = [c for c, pc in zip(cands, train["candidates"]) if pc["stopped"] is None]
        judged = run.stage(f"phase1_round{r}_judge", lambda: _evaluate_and_judge(
            run, alive, [policy_dir(run, "phase1", r, c.id) for c in alive], d, run.subkey(f"eval-p1r{r}")))
        check_falls(judged, f"phase-1 round {r}", run.rd.root / d / "policies", run.rd.root / "analysis.json")
        send_feedback(run, "phase1", r, judged, f"{d}/traces")
        results.append(judged)
    return results


def _phase1_dataset(run: Run):
    from maroesl_jax.ppo import concat_datasets, load_run_dataset

    rounds = [candidate_dir("phase1", r) for r in range(run.cfg.design.phase1_rounds)]
    parts = [run.datasets.pop(d) if d in run.datasets else load_run_dataset(str(run.rd.path(d, "ppo"))) for d in rounds]
    parts = [p for p in parts if p is not None]
    if not parts:
        raise PipelineError("phase 1 collected no transitions; set phase1.dataset.collect=true")
    return concat_datasets(parts, tag_sources=True) if len(parts) > 1 else parts[0]


def _phase2_round(run: Run, r: int, dataset, task_spec: GaitSpec) -> dict:
    from maroesl_jax.iql.export import export_candidate
    from maroesl_jax.pipeline.phase2 import pick_round_best, run_phase2
    from maroesl_jax.rewards import compile_reward

    d = candidate_dir("phase2", r)
    cands = load_candidates(run, "phase2", r)
    fns = [compile_reward(c.source) for c in cands]
    iql_cfg = run.cfg.iql
    if iql_cfg.devices:
        from maroesl_jax.sharding import usable_devices

        iql_cfg = dataclasses.replace(iql_cfg, devices=usable_devices(len(cands), iql_cfg.devices))
    from maroesl_jax.env import go2

    # Judged under the phase-1 best's task: the dataset's gait clock and command, which is all
    # an offline policy can have learned; phase 3 and the final evaluation keep it.
    p2 = run_phase2(dataset, fns, run.eval_env, run.subkey(f"p2r{r}"), run.demo.spec,
                    candidate_ids=[c.id for c in cands], cfg=iql_cfg, eval_cfg=run.cfg.eval, judge=run.judge,
                    task=go2.task_from_gait(task_spec), out_dir=str(run.rd.path(d, "eval")), demo=run.demo)
    for k, c in enumerate(cands):
        export_candidate(str(run.rd.path(d, "warm", c.id)), p2.learner, p2.result.states, p2.stats, k,
                         metadata=_policy_meta(run, c, "phase2"))
    summary = p2.to_dict()
    run.rd.write_json(f"{d}/phase2.json", summary)
    run.rd.write_json(f"{d}/ranking.json", p2.evaluation.ranking.to_dict())
    scores = p2.evaluation.scores()
    best, picked_by = pick_round_best(run.cfg.design.phase2_pick, p2.best_id, scores, p2.reward_agreement["rho"])
    say(f"[judge] {d}: " + ", ".join(f"{i} {s:.1f}" for i, s in scores.items()) + f" -> best {best} ({picked_by})")
    return dict(best_id=best, best_score=float(scores[best]), picked_by=picked_by, scores=scores, timings=p2.timings,
                iql_steps_per_s=p2.result.steps_per_s, per_candidate_s=p2.per_candidate_s,
                action_spread_ratio=p2.action_spread["ratio"], near_copies=p2.action_spread["same_policy"],
                reward_agreement=p2.reward_agreement["rho"],
                task_spec=task_spec.to_dict())


def _phase2(run: Run, p1: list[dict]) -> list[dict]:
    cfg = run.cfg
    if cfg.design.phase2_rounds == 0:
        return []
    # Read once, inside the first IQL stage that runs, so its time is counted.
    dataset = functools.cache(lambda: _phase1_dataset(run))

    _, c1 = _phase1_best(run, p1)
    task_spec = candidate_gait_spec(run, c1)
    run.ctx = dataclasses.replace(run.ctx, fixed_task=task_spec)  # the clock and command of the data
    results = []
    for r in range(cfg.design.phase2_rounds):
        run.stage(f"phase2_round{r}_design", lambda: propose(run, "phase2", r, cfg.design.phase2_candidates))
        judged = run.stage(f"phase2_round{r}_iql", lambda: _phase2_round(run, r, dataset(), task_spec))
        send_feedback(run, "phase2", r, judged, None)
        results.append(judged)
    return results


def _best_overall(run: Run, p1: list[dict], p2: list[dict]) -> tuple[Any, str, str, GaitSpec]:
    """(candidate, phase, round dir, task spec) of the final candidate: phase 2's best, else phase 1's."""
    pool = [("phase2", r, j) for r, j in enumerate(p2)] or [("phase1", r, j) for r, j in enumerate(p1)]
    phase, r, judged = max(pool, key=lambda t: t[2]["best_score"])
    cand = candidate(run, phase, r, judged["best_id"])
    spec = GaitSpec.from_dict(judged["task_spec"]) if "task_spec" in judged else candidate_gait_spec(run, cand)
    return cand, phase, candidate_dir(phase, r), spec


def _handoff(run: Run, warm, p1: list[dict]) -> tuple[Any, dict]:
    """The IQL warm start with its std capped as cfg.handoff_std says, and what was done."""
    from maroesl_jax.iql import policy_std, with_max_std

    mode = run.cfg.handoff_std
    iql_std = policy_std(warm.policy)
    if mode == "phase1":
        r1, c1 = _phase1_best(run, p1)
        warm = with_max_std(warm, policy_std(load_trained_policy(policy_dir(run, "phase1", r1, c1.id))))
    elif mode != "iql":
        warm = with_max_std(warm, float(mode))
    return warm, dict(handoff_std=mode, iql_std=iql_std.tolist(), start_std=policy_std(warm.policy).tolist())


def _phase3(run: Run, cand, phase: str, rdir: str, task_spec: GaitSpec, p1: list[dict]) -> dict:
    from maroesl_jax.iql.export import load_warm_start
    from maroesl_jax.ppo import WarmStart

    handoff = {}
    if phase == "phase2":
        warm, _ = load_warm_start(str(run.rd.path(rdir, "warm", cand.id)))
        warm, handoff = _handoff(run, warm, p1)
    else:
        warm = WarmStart(policy=load_trained_policy(run.rd.path(rdir, "policies", cand.id)))
    out = _train_population(run, [dataclasses.replace(cand, spec=task_spec)], run.cfg.finetune, "phase3", "phase3",
                            run.subkey("p3"), warm_start=warm)
    return dict(out, candidate=cand.id, from_phase=phase, **handoff)


def _phase3_pick(run: Run, cand, task_spec: GaitSpec, p1: list[dict]) -> dict:
    """Judge the fine-tuned policy beside the best phase-1 policy (same task, starts and judge) and
    name the better one (ties: the fine-tune). Why: phase 3 trains under a reward that was only ever
    judged offline, and the offline ranking can pick a flawed reward whose fine-tune then drifts
    (H200, session 5: a pick without velocity tracking slowed from 0.59 to 0.27 m/s in 300 iterations)."""
    r1, c1 = _phase1_best(run, p1)
    tuned = dataclasses.replace(cand, id=f"finetuned-{cand.id}", spec=task_spec)
    start = dataclasses.replace(c1, id=f"phase1-{c1.id}", spec=task_spec)
    dirs = {tuned.id: run.rd.path("phase3", "policies", cand.id),
            start.id: policy_dir(run, "phase1", r1, c1.id)}
    judged = _evaluate_and_judge(run, [tuned, start], list(dirs.values()), "phase3/pick", run.subkey("pick"))
    keep_tuned = judged["scores"][tuned.id] >= judged["scores"][start.id]
    kept, other = (tuned, start) if keep_tuned else (start, tuned)
    a, b = judged["scores"][tuned.id], judged["scores"][start.id]
    note = (f"fine-tuned policy kept (judge {a:.2f} against {b:.2f} for the phase-1 best)" if keep_tuned else
            f"the fine-tune judged lower ({a:.2f}) than the phase-1 best {c1.id} ({b:.2f}): keeping the phase-1 policy")
    say(f"[maroesl] phase 3: {note}")
    return dict(judged, final_policy_from="phase3" if keep_tuned else "phase1", policy=str(dirs[kept.id]),
                candidate=cand.id if keep_tuned else c1.id, phase1_round=r1, note=note, compared_with=other.id)


# ----------------------------------------------------------------------------------- entry points

def _setup(video: str | os.PathLike, out: str | os.PathLike, cfg: LearnConfig, mode: str, gait_hint: str | None,
           task_hint: str) -> Run:
    from maroesl_jax.design import make_roles
    from maroesl_jax.env import go2
    from maroesl_jax.env.params import no_randomization

    from maroesl_jax.video.io import VideoNotFoundError

    video = Path(video)
    if not video.exists():  # before the run dir is made: nothing to keep or resume
        raise VideoNotFoundError(video, "no such file; give the path of a video (mp4, avi, mov, ...), or make demo "
                                        "clips with `maroesl demo-clips --out demos`")
    gait_hint, params, vlm = _validate_inputs(cfg, gait_hint)
    rd = RunDir(writable_dir(out))
    init_run_dir(rd, video, cfg, mode, gait_hint, task_hint)
    run = Run(rd=rd, cfg=cfg, video=video, mode=mode, gait_hint=gait_hint, task_hint=task_hint,
              key=jax.random.PRNGKey(cfg.seed))
    run.stage("analyze", lambda: analyze_video(run))
    run.analysis = analysis_view(rd)
    with waiting(f"[{mode}] building the MJX envs (training and evaluation)"):
        run.env = go2.make_env(params)
        # Judge and final rollouts: the training model (feet-only collisions) without randomization;
        # the stricter full-collision CPU check is maroesl_jax.evaluation.sim2sim.
        run.eval_env = go2.make_env(no_randomization(params))
    run.designer, run.judge = make_roles(vlm, run_dir=str(rd.path("design")), seed=cfg.seed,
                                         vlm_designer=cfg.design.designer == "vlm",
                                         vlm_judge=cfg.design.judge == "vlm")
    from maroesl_jax.design import context_from_analysis
    from maroesl_jax.design.prompts import env_description_from_params
    from maroesl_jax.roles import DemoReference

    # SDS shows its designer 64 uniformly sampled frames; MA-ROESL the motion-aware selection.
    # (With the offline designer the frames are not read, only the gait analysis.)
    grid = rd.path("frames", "grid_sds64.png" if mode == "sds" else "grid_motion.png")
    run.ctx = context_from_analysis(run.analysis, grid=str(grid), task_hint=task_hint,
                                    env_description=env_description_from_params(params))
    run.demo = DemoReference(spec=run.analysis.gait_spec, grid=str(grid),
                             gait_confidence=run.analysis.gait_confidence)
    return run


def _finish(run: Run, final_dir: Path, cand, extra: dict) -> dict:
    final = run.stage("final_eval", lambda: final_eval(run, final_dir, cand))
    if run.cfg.sim2sim:
        for model, key in (("ours", "sim2sim"), ("menagerie", "sim2sim_menagerie")):
            extra = dict(extra, **{key: run.stage(SIM2SIM_STAGES[model][0],
                                                  lambda m=model: final_sim2sim(run, final_dir, cand, m))})
    from maroesl_jax.pipeline.report import write_report

    summary = dict(extra, final=final, stage_times=run.rd.stage_times(), stage_profile=run.rd.stage_profile(),
                   resumed_stages=run.rd.resumed_stages(),
                   run_dir=str(run.rd.root),
                   policy=str(final_dir), policy_rel=os.path.relpath(final_dir, run.rd.root), candidate=cand.id,
                   video=str(run.video), demo_spec=run.demo.spec.to_dict(),
                   device=str(jax.devices()[0].device_kind))
    run.rd.write_json("summary.json", summary)
    write_report(run.rd.root)
    run.rd.event("done")
    return summary


def learn(video: str | os.PathLike, out: str | os.PathLike, cfg: LearnConfig, *, gait_hint: str | None = None,
          task_hint: str = "") -> dict:
    """Run (or resume) MA-ROESL on one video; returns the summary also written to summary.json."""
    run = _setup(video, out, cfg, "maroesl", gait_hint, task_hint)
    p1 = _phase1(run)
    p2 = _phase2(run, p1)
    cand, phase, rdir, task_spec = _best_overall(run, p1, p2)
    tuned = run.stage("phase3_finetune", lambda: _phase3(run, cand, phase, rdir, task_spec, p1))
    final_dir, final_cand, pick = run.rd.path("phase3", "policies", cand.id), cand, None
    if run.cfg.design.final_guard:
        pick = run.stage("phase3_pick", lambda: _phase3_pick(run, cand, task_spec, p1))
        if pick["final_policy_from"] == "phase1":  # rebuilt, not read: the run dir may have moved
            final_dir = policy_dir(run, "phase1", pick["phase1_round"], pick["candidate"])
            final_cand = candidate(run, "phase1", pick["phase1_round"], pick["candidate"])
    return _finish(run, final_dir, dataclasses.replace(final_cand, spec=task_spec),
                   dict(mode="maroesl", phase1=p1, phase2=p2, finetune_from=phase,
                        handoff={k: tuned[k] for k in ("handoff_std", "iql_std", "start_std") if k in tuned},
                        final_policy_from=pick["final_policy_from"] if pick else "phase3",
                        final_pick_note=pick["note"] if pick else "fine-tune final (design.final_guard off)"))


def baseline_sds(video: str | os.PathLike, out: str | os.PathLike, cfg: LearnConfig, *,
                 gait_hint: str | None = None, task_hint: str = "") -> dict:
    """SDS-style loop: uniform frames; every candidate of every round is trained online with PPO.

    Rounds: phase1_rounds + phase2_rounds, with phase1_candidates then phase2_candidates per
    round, so both methods see the same number of candidates. PPO per round as in phase 1."""
    run = _setup(video, out, cfg, "sds", gait_hint, task_hint)
    d = cfg.design
    counts = [d.phase1_candidates] * d.phase1_rounds + [d.phase2_candidates] * d.phase2_rounds
    cfg_ppo = dataclasses.replace(cfg.phase1, dataset=dataclasses.replace(cfg.phase1.dataset, collect=False))
    rounds = []
    for r, k in enumerate(counts):
        rel = candidate_dir("sds", r)
        run.stage(f"sds_round{r}_design", lambda: propose(run, "sds", r, k))
        cands = load_candidates(run, "sds", r)
        train = run.stage(f"sds_round{r}_train",
                          lambda: _train_population(run, cands, cfg_ppo, rel, "sds", run.subkey(f"sds{r}")))
        alive = [c for c, pc in zip(cands, train["candidates"]) if pc["stopped"] is None]
        judged = run.stage(f"sds_round{r}_judge", lambda: _evaluate_and_judge(
            run, alive, [policy_dir(run, "sds", r, c.id) for c in alive], rel, run.subkey(f"eval-sds{r}")))
        send_feedback(run, "sds", r, judged, f"{rel}/traces")
        rounds.append(judged)
    r_best, judged = max(enumerate(rounds), key=lambda t: t[1]["best_score"])
    cand = candidate(run, "sds", r_best, judged["best_id"])
    return _finish(run, policy_dir(run, "sds", r_best, cand.id), cand,
                   dict(mode="sds", rounds=rounds))
