"""Does the offline (IQL) ranking of reward candidates predict their online (PPO) ranking?

    python experiments/offline_vs_online_ranking.py --out runs/ranking            # GPU, all stages
    python experiments/offline_vs_online_ranking.py --out runs/ranking --stage online
    python experiments/offline_vs_online_ranking.py --out /tmp/rank --tiny        # CPU smoke run

Stages (each writes <out>/<stage>.json; a rerun skips finished stages, and the PPO stages
resume from their newest checkpoint, so a run cut off by a time limit continues where it was):
1. phase1: PPO (one vmapped program) on 2-4 built-in template rewards for the demo gait,
   collecting the offline dataset (every `--collect-every`-th iteration, a fraction of envs).
2. offline: 6-8 NEW candidates (template variants of differing quality: good ones, a weak gait
   term, no gait terms, a wrong gait's phase offsets, no velocity tracking, over-regularised)
   relabeled on that dataset, K IQL learners in one program, each policy rolled out in MJX,
   measured and ranked by the offline judge (`maroesl_jax.pipeline.phase2.run_phase2`). The best
   candidate's warm start is exported to <out>/offline/warm_start for finetune_from_iql.py.
3. online: the same candidates trained from scratch with full PPO (one vmapped program), each
   final policy evaluated with the same evaluation loop, judge and seeds.
4. report: Spearman's rho between the offline and online scores, top-1 agreement and regret,
   and the wall time of both (printed as one JSON line, also <out>/report.json).

Investigating a low rho (issue 6): `--tag T` writes the offline stage and its report as
offline_T.json / report_T.json, so offline variants (`--iql-beta`, `--iql-steps`) share one
online stage; `--phase1-mix` builds the dataset from the demo gait and two other gaits' phase
offsets (a more varied behaviour policy; use its own --out and `--online-from` the first one's).
Every offline stage records `action_spread` (how far its K IQL policies' actions are apart) and
`reward_agreement` (each reward's rank agreement with a judge proxy on the dataset, no IQL), and
the report ranks by both.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time

import jax

from maroesl_jax import iql, ppo
from maroesl_jax.design.offline_judge import OfflineJudge
from maroesl_jax.evaluation.judge_rollouts import EvalConfig, evaluate_policies
from maroesl_jax.fileio import atomic_write_text
from maroesl_jax.gait import GaitSpec
from maroesl_jax.pipeline.phase2 import run_phase2
from maroesl_jax.ppo.dataset import dataset_counts
from maroesl_jax.ranks import rank_agreement
from maroesl_jax.rewards.templates import DEFAULT_WEIGHTS, RewardWeights, reward_source

STAGES = ("phase1", "offline", "online", "report")


# --- candidates ----------------------------------------------------------------------------------


def _w(**changes) -> RewardWeights:
    return DEFAULT_WEIGHTS.replace(**changes)


def _other_gait(spec: GaitSpec, name: str) -> GaitSpec:
    """The demo spec (clock, speed, height) with another gait's phase offsets."""
    return dataclasses.replace(spec, name=name, offsets=GaitSpec.for_gait(name).offsets)


def phase1_candidates(spec: GaitSpec) -> list[dict]:
    """Rewards whose PPO runs make the dataset: three reasonable designs for the demo gait."""
    return [
        dict(id="p1_default", why="template defaults", spec=spec, weights=DEFAULT_WEIGHTS),
        dict(
            id="p1_gait_heavy",
            why="gait terms doubled",
            spec=spec,
            weights=_w(gait_contact=3.0, gait_swing_force=-2.0, gait_stance_vel=-2.0),
        ),
        dict(
            id="p1_fast_smooth",
            why="stronger tracking, smoother actions",
            spec=spec,
            weights=_w(tracking_lin_vel=2.0, action_rate=-0.05),
        ),
        dict(
            id="p1_clearance",
            why="higher swing-clearance weight",
            spec=spec,
            weights=_w(feet_clearance=-40.0),
        ),
    ]


def phase1_mixed_candidates(spec: GaitSpec) -> list[dict]:
    """A more varied dataset: the demo gait's defaults, then the same weights with other gaits'
    phase offsets (in MA-ROESL the first round's designs need not agree on the gait either)."""
    others = [g for g in ("pace", "bound", "trot", "pronk") if g != spec.name]
    return [
        dict(id="p1_default", why="template defaults", spec=spec, weights=DEFAULT_WEIGHTS),
        *(
            dict(id=f"p1_{g}", why=f"{g}'s phase offsets", spec=_other_gait(spec, g), weights=DEFAULT_WEIGHTS)
            for g in others
        ),
    ]


def _phase1_for(args, s: "Settings", spec: GaitSpec) -> list[dict]:
    """The phase-1 candidates these arguments ask for."""
    return (phase1_mixed_candidates if args.phase1_mix else phase1_candidates)(spec)[: s.n_phase1]


def ranking_candidates(spec: GaitSpec) -> list[dict]:
    """New candidates, ordered so that the first 6 already span good to poor."""
    return [
        dict(
            id="balanced",
            why="good: gait and tracking slightly up",
            spec=spec,
            weights=_w(gait_contact=2.0, tracking_lin_vel=1.2),
        ),
        dict(
            id="weak_gait",
            why="medium: gait terms at a fifth",
            spec=spec,
            weights=_w(gait_contact=0.3, gait_swing_force=-0.2, gait_stance_vel=-0.2),
        ),
        dict(
            id="no_gait_terms",
            why="poor: no contact-schedule or clearance terms",
            spec=spec,
            weights=_w(gait_contact=0.0, gait_swing_force=0.0, gait_stance_vel=0.0, feet_clearance=0.0),
        ),
        dict(
            id="pace_offsets",
            why="poor: a pace's phase offsets for a trot demo",
            spec=_other_gait(spec, "pace"),
            weights=DEFAULT_WEIGHTS,
        ),
        dict(
            id="no_tracking",
            why="poor: no velocity tracking",
            spec=spec,
            weights=_w(tracking_lin_vel=0.0, tracking_ang_vel=0.0),
        ),
        dict(
            id="over_regularised",
            why="poor: action, torque and posture penalties x20",
            spec=spec,
            weights=_w(action_rate=-0.2, torques=-4e-3, orientation=-100.0, lin_vel_z=-40.0),
        ),
        dict(
            id="gait_strong",
            why="good: gait terms doubled, clearance up",
            spec=spec,
            weights=_w(gait_contact=3.0, gait_swing_force=-2.0, gait_stance_vel=-2.0, feet_clearance=-30.0),
        ),
        dict(
            id="bound_offsets",
            why="poor: a bound's phase offsets for a trot demo",
            spec=_other_gait(spec, "bound"),
            weights=DEFAULT_WEIGHTS,
        ),
    ]


def compile_candidates(cands: list[dict]) -> list:
    from maroesl_jax.rewards.compiler import compile_reward

    for c in cands:
        c["source"] = reward_source(c["spec"], c["weights"])
    return [compile_reward(c["source"]) for c in cands]


def describe(cands: list[dict]) -> list[dict]:
    return [
        dict(
            id=c["id"],
            why=c["why"],
            spec=c["spec"].to_dict(),
            weights=c["weights"].terms(),
            source=c.get("source"),
        )
        for c in cands
    ]


# --- settings ------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Settings:
    env_params: object
    phase1_ppo: ppo.PPOConfig
    online_ppo: ppo.PPOConfig
    iql: iql.IQLConfig
    eval: EvalConfig
    n_phase1: int
    n_candidates: int


def settings(args) -> Settings:
    from maroesl_jax.env.params import EnvParams

    if args.tiny:
        collect = ppo.DatasetConfig(collect=True, every=1)
        p1 = ppo.PPOConfig.tiny(
            num_envs=8, unroll_length=8, num_iterations=4, chunk_iters=2, checkpoint_every=2, dataset=collect
        )
        on = ppo.PPOConfig.tiny(
            num_envs=8, unroll_length=8, num_iterations=4, chunk_iters=2, checkpoint_every=2
        )
        return Settings(
            env_params=EnvParams(episode_length=50),
            phase1_ppo=p1,
            online_ppo=on,
            iql=iql.IQLConfig.tiny(
                num_steps=100,
                chunk_steps=50,
                network=p1.network,
                termination_penalty=p1.termination_penalty,
                actor_init=args.iql_actor_init,
                **({} if args.iql_beta is None else dict(beta=args.iql_beta)),
                **({} if args.iql_expectile is None else dict(expectile=args.iql_expectile)),
            ),
            eval=EvalConfig(n_envs=2, episode_s=1.2, warmup_s=0.2, render=False),
            n_phase1=min(args.phase1_candidates, 2),
            n_candidates=min(args.candidates, 3),
        )
    base = ppo.PPOConfig()
    collect = ppo.DatasetConfig(collect=True, every=args.collect_every, env_fraction=args.collect_fraction)
    common = dict(chunk_iters=10, checkpoint_every=50)
    p1 = dataclasses.replace(
        base,
        num_iterations=args.phase1_iterations,
        dataset=collect,
        num_envs=args.phase1_envs or args.num_envs,
        **common,
    )
    on = dataclasses.replace(base, num_iterations=args.online_iterations, num_envs=args.num_envs, **common)
    steps = args.iql_steps or iql.IQLConfig().num_steps
    beta = iql.IQLConfig().beta if args.iql_beta is None else args.iql_beta
    cfg = iql.IQLConfig(
        num_steps=steps,
        beta=beta,
        network=base.network,
        gamma=base.gamma,
        termination_penalty=base.termination_penalty,
        actor_init=args.iql_actor_init,
        **({} if args.iql_expectile is None else dict(expectile=args.iql_expectile)),
    )
    return Settings(
        env_params=EnvParams(),
        phase1_ppo=p1,
        online_ppo=on,
        iql=cfg,
        eval=EvalConfig(n_envs=args.eval_envs, episode_s=args.eval_seconds, render=not args.no_render),
        n_phase1=args.phase1_candidates,
        n_candidates=args.candidates,
    )


def _tagged(name: str, tag: str | None) -> str:
    return f"{name}_{tag}" if tag else name


def _write(path: str, obj) -> None:
    atomic_write_text(path, json.dumps(obj, indent=1, default=repr))


def _read(path: str):
    with open(path) as f:
        return json.load(f)


# --- stages --------------------------------------------------------------------------------------


def stage_phase1(args, s: Settings, env, spec, out: str) -> dict:
    from maroesl_jax.env import go2

    cands = _phase1_for(args, s, spec)
    fns = compile_candidates(cands)
    trainer = ppo.make_train(s.phase1_ppo, env, fns, go2)
    t0 = time.perf_counter()
    res = ppo.run(
        trainer,
        jax.random.PRNGKey(args.seed),
        run_dir=os.path.join(out, "phase1"),
        tasks=go2.task_from_gait(spec),
        progress=True,
        metadata=dict(gait_spec=spec.to_dict(), candidates=[c["id"] for c in cands]),
    )
    for k, c in enumerate(cands):  # the offline stage's --iql-actor-init phase1 starts from the first
        ppo.save_policy(os.path.join(out, "phase1", "policies", c["id"]), trainer.policy(res.state, k), {})
    counts = dataset_counts(res.dataset)
    return dict(
        candidates=describe(cands),
        dataset=counts,
        iterations=res.iterations,
        env_steps=res.env_steps,
        wall_s=time.perf_counter() - t0,
        train_s_this_call=res.train_s,
        final_step_reward=res.metrics["step_reward"][-1].tolist() if res.metrics else None,
    )


def _evaluate_ppo(trainer, state, env, spec, s: Settings, ids, out_dir, seed):
    policies = [trainer.policy(state, k) for k in range(trainer.num_candidates)]
    return evaluate_policies(
        policies,
        env,
        jax.random.PRNGKey(seed + 7),
        spec,
        judge=OfflineJudge(),
        candidate_ids=ids,
        cfg=s.eval,
        out_dir=out_dir,
    )


def stage_offline(args, s: Settings, env, spec, out: str) -> dict:
    ds = ppo.load_run_dataset(os.path.join(out, "phase1"))
    if ds is None:
        raise SystemExit(f"no phase-1 dataset under {out}/phase1/dataset; run --stage phase1 first")
    cands = ranking_candidates(spec)[: s.n_candidates]
    fns = compile_candidates(cands)
    ids = [c["id"] for c in cands]
    offline_dir = os.path.join(out, _tagged("offline", args.tag))
    init_policy, actor_start = None, "scratch"
    if s.iql.actor_init == "phase1":  # the demo gait's default-weight phase-1 policy, the data's main mode
        p1_id = _phase1_for(args, s, spec)[0]["id"]
        actor_start = os.path.join(out, "phase1", "policies", p1_id)
        if not os.path.exists(os.path.join(actor_start, "policy.json")):
            raise SystemExit(
                f"no phase-1 policy at {actor_start}; rerun --stage phase1 --force (older runs saved none)"
            )
        init_policy = ppo.load_policy(actor_start)[0]
    p2 = run_phase2(
        ds,
        fns,
        env,
        jax.random.PRNGKey(args.seed + 1),
        spec,
        judge=OfflineJudge(),
        candidate_ids=ids,
        cfg=s.iql,
        eval_cfg=s.eval,
        out_dir=offline_dir,
        progress=True,
        eval_key=jax.random.PRNGKey(args.seed + 7),
        init_policy=init_policy,
    )  # the online stage's evaluation key
    best = p2.best_index
    iql.export_candidate(
        os.path.join(offline_dir, "warm_start"),
        p2.learner,
        p2.result.states,
        p2.stats,
        best,
        metadata=dict(candidate_id=ids[best], source=cands[best]["source"], gait_spec=spec.to_dict()),
    )
    p1_json = os.path.join(out, "phase1.json")
    p1_ids = [c["id"] for c in _read(p1_json)["candidates"]] if os.path.exists(p1_json) else None
    return dict(
        candidates=describe(cands),
        dataset_transitions=len(ds),
        iql_beta=s.iql.beta,
        iql_steps=s.iql.num_steps,
        iql_expectile=s.iql.expectile,
        iql_actor_start=actor_start,
        phase1_candidates=p1_ids,
        phase2=p2.to_dict(),
        scores=p2.evaluation.scores(),
        best_id=ids[best],
        warm_start=os.path.join(offline_dir, "warm_start"),
    )


def stage_online(args, s: Settings, env, spec, out: str) -> dict:
    from maroesl_jax.env import go2

    cands = ranking_candidates(spec)[: s.n_candidates]
    fns = compile_candidates(cands)
    ids = [c["id"] for c in cands]
    trainer = ppo.make_train(s.online_ppo, env, fns, go2)
    t0 = time.perf_counter()
    res = ppo.run(
        trainer,
        jax.random.PRNGKey(args.seed + 2),
        run_dir=os.path.join(out, "online"),
        tasks=go2.task_from_gait(spec),
        progress=True,
        metadata=dict(gait_spec=spec.to_dict(), candidates=ids),
    )
    train_wall = time.perf_counter() - t0
    ev = _evaluate_ppo(
        trainer, res.state, env, spec, s, ids, os.path.join(out, "online", "frames"), args.seed
    )
    return dict(
        candidates=describe(cands),
        iterations=res.iterations,
        env_steps=res.env_steps,
        train_wall_s=train_wall,
        train_s_this_call=res.train_s,
        stopped=[dataclasses.asdict(x) for x in res.stopped],
        scores={c.candidate_id: c.score for c in ev.candidates},
        evaluation=ev.to_dict(),
    )


def stage_report(args, s: Settings, env, spec, out: str) -> dict:
    off_path = os.path.join(out, _tagged("offline", args.tag) + ".json")
    on_path = os.path.join(args.online_from or out, "online.json")
    for path, stage in ((off_path, "offline"), (on_path, "online")):
        if not os.path.exists(path):
            raise SystemExit(f"no {path}: run --stage {stage} first (or copy its JSON there)")
    off, on = _read(off_path), _read(on_path)
    ids = [c["id"] for c in off["candidates"]]
    if ids != [c["id"] for c in on["candidates"]]:
        raise SystemExit(
            "offline and online stages used different candidates; rerun one of them with --force"
        )
    a = [off["scores"][i] for i in ids]
    b = [on["scores"][i] for i in ids]
    agree = rank_agreement(ids, a, b)
    p2_off = off.get("phase2") or {}
    # A second offline predictor that needs no IQL: each reward's agreement with the judge on the data.
    rho = (p2_off.get("reward_agreement") or {}).get("rho") or {}
    by_agreement = (
        rank_agreement(ids, [rho[i] for i in ids], b)
        if ids and all(rho.get(i) is not None for i in ids)
        else None
    )
    p2 = off["phase2"]["timings"]
    return dict(
        experiment="offline_vs_online_ranking",
        device=str(jax.devices()[0].device_kind),
        gait=spec.name,
        candidates=ids,
        offline_scores=dict(zip(ids, a)),
        online_scores=dict(zip(ids, b)),
        **agree,
        phase2_s=p2["total_s"],
        phase2_parts_s=p2,
        online_ppo_train_s_all_candidates=on["train_wall_s"],
        online_iterations=on["iterations"],
        dataset_transitions=off["dataset_transitions"],
        tag=args.tag,
        iql_beta=off.get("iql_beta"),
        iql_steps=off.get("iql_steps"),
        phase1_candidates=off.get("phase1_candidates"),
        action_spread_ratio=(p2_off.get("action_spread") or {}).get("ratio"),
        reward_agreement=rho or None,
        reward_agreement_vs_online=by_agreement,
        tiny=bool(args.tiny),
    )


def _check_same_settings(name: str, done: dict, path: str, args, s: Settings, spec: GaitSpec) -> None:
    """A finished stage is reused only if it was made with the settings asked for now."""
    wanted = {}
    if name == "phase1":
        wanted["candidates"] = (
            [c["id"] for c in _phase1_for(args, s, spec)],
            [c["id"] for c in done.get("candidates", [])],
        )
    elif name == "offline":
        wanted["iql_beta"] = (s.iql.beta, done.get("iql_beta", s.iql.beta))
        wanted["iql_steps"] = (s.iql.num_steps, done.get("iql_steps", s.iql.num_steps))
        wanted["iql_expectile"] = (s.iql.expectile, done.get("iql_expectile", 0.7))
        wanted["iql_actor_init"] = (
            s.iql.actor_init,
            "scratch" if done.get("iql_actor_start", "scratch") == "scratch" else "phase1",
        )
    for key, (now, then) in wanted.items():
        if now != then:
            raise SystemExit(
                f"{path} was made with {key} {then}, not {now}: pass --force to redo it, or use another "
                f"--out (phase1) or --tag (offline)"
            )


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", required=True, help="experiment directory (reruns resume here)")
    ap.add_argument("--stage", choices=("all",) + STAGES, default="all")
    ap.add_argument("--force", action="store_true", help="rerun the chosen stage(s) even if finished")
    ap.add_argument("--gait", default="trot")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--phase1-candidates", type=int, default=3, choices=(2, 3, 4))
    ap.add_argument("--candidates", type=int, default=8, choices=(6, 7, 8))
    ap.add_argument("--num-envs", type=int, default=4096, help="PPO envs per candidate (online stage)")
    ap.add_argument(
        "--phase1-envs",
        type=int,
        default=None,
        help="PPO envs per candidate in phase 1 (default: --num-envs)",
    )
    ap.add_argument("--phase1-iterations", type=int, default=1000)
    ap.add_argument("--online-iterations", type=int, default=1000)
    ap.add_argument(
        "--collect-every", type=int, default=10, help="keep every n-th phase-1 iteration's rollout"
    )
    ap.add_argument("--collect-fraction", type=float, default=0.125, help="fraction of envs kept")
    ap.add_argument("--iql-steps", type=int, default=None, help="IQL gradient steps (default IQLConfig's)")
    ap.add_argument(
        "--iql-beta", type=float, default=None, help="IQL inverse temperature (default IQLConfig's)"
    )
    ap.add_argument("--iql-expectile", type=float, default=None, help="IQL expectile (default IQLConfig's)")
    ap.add_argument(
        "--iql-actor-init",
        choices=iql.ACTOR_INITS,
        default="scratch",
        help="phase1: every IQL actor starts as the first phase-1 candidate's policy (IQLConfig.actor_init)",
    )
    ap.add_argument(
        "--phase1-mix",
        action="store_true",
        help="phase-1 dataset from the demo gait and other gaits' phase offsets (more varied data)",
    )
    ap.add_argument("--tag", default=None, help="name the offline stage and report offline_TAG / report_TAG")
    ap.add_argument("--online-from", default=None, help="experiment dir whose online.json the report uses")
    ap.add_argument("--eval-envs", type=int, default=16)
    ap.add_argument("--eval-seconds", type=float, default=10.0)
    ap.add_argument("--no-render", action="store_true")
    ap.add_argument("--tiny", action="store_true", help="CPU smoke run: tiny PPO, IQL and evaluation")
    args = ap.parse_args(argv)
    from maroesl_jax.compile_cache import enable_compilation_cache

    enable_compilation_cache()  # rebuilt programs load from disk instead of compiling again

    from maroesl_jax.env import go2

    s = settings(args)
    spec = GaitSpec.for_gait(args.gait)
    os.makedirs(args.out, exist_ok=True)
    env = go2.make_env(s.env_params)
    stages = STAGES if args.stage == "all" else (args.stage,)
    fns = dict(phase1=stage_phase1, offline=stage_offline, online=stage_online, report=stage_report)
    result = None
    for name in stages:
        path = os.path.join(
            args.out, (_tagged(name, args.tag) if name in ("offline", "report") else name) + ".json"
        )
        if os.path.exists(path) and not args.force:
            print(f"[ranking] {name}: done already ({path}); --force reruns it", file=sys.stderr, flush=True)
            result = _read(path)
            _check_same_settings(name, result, path, args, s, spec)
            continue
        print(f"[ranking] {name} ...", file=sys.stderr, flush=True)
        result = fns[name](args, s, env, spec, args.out)
        _write(path, result)
    if result is not None and (args.stage in ("all", "report")):
        print(json.dumps(result), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
