"""Phase 3 test: PPO warm-started from the chosen IQL policy vs PPO from scratch, same reward.

    python experiments/finetune_from_iql.py --out runs/finetune --from-ranking runs/ranking   # GPU
    python experiments/finetune_from_iql.py --out /tmp/ft --tiny                              # CPU smoke

The warm start is the one offline_vs_online_ranking.py exported (<ranking>/offline/warm_start:
actor, dataset obs normalizer, V in PPO reward units, privileged normalizer) together with the
chosen candidate's reward source. Without --from-ranking the ranking experiment's phase1 and
offline stages run first, into <out>/ranking.

Both runs use the same reward, env, task and seeds. The warm run keeps the normalizers frozen
at the dataset statistics, raises the std to at least --min-std, trains only the critic for
--value-warmup iterations and starts the actor's (adaptive) learning rate at --warm-lr. Every
--eval-every iterations (and at iteration 0) the policy is evaluated by the phase-2 loop.

Reported: env steps until the gait bar is first met (gait_match >= --bar-gait-match, fall
rate <= --bar-fall-rate, speed error <= --bar-speed-error), for both runs; the per-iteration
mean step reward and episode return of the first 20 iterations, and whether the warm run
collapsed (its worst of those 20 iterations lost more than a quarter of its head start over
scratch's first iteration).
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
from maroesl_jax.fileio import append_jsonl, atomic_write_text, read_jsonl
from maroesl_jax.gait import GaitSpec
from maroesl_jax.ppo.logging import read_metrics

HERE = os.path.dirname(os.path.abspath(__file__))


def _write(path, obj):
    atomic_write_text(path, json.dumps(obj, indent=1, default=repr))


def ensure_warm_start(args) -> str:
    ranking = args.from_ranking
    if ranking is None:
        sys.path.insert(0, HERE)
        import offline_vs_online_ranking as rk

        ranking = os.path.join(args.out, "ranking")
        for stage in ("phase1", "offline"):
            argv = ["--out", ranking, "--stage", stage, "--gait", args.gait, "--seed", str(args.seed)]
            rk.main(argv + (["--tiny"] if args.tiny else ["--num-envs", str(args.num_envs)]))
    path = os.path.join(ranking, "offline", "warm_start")
    if not os.path.exists(os.path.join(path, "warm_start.json")):
        raise SystemExit(
            f"no exported warm start at {path}; run offline_vs_online_ranking.py --stage offline first"
        )
    return path


def meets_bar(ev: dict, args) -> bool:
    return (
        ev["gait_match"] >= args.bar_gait_match
        and ev["fall_rate"] <= args.bar_fall_rate
        and ev["speed_error"] <= args.bar_speed_error
    )


def run_one(name: str, args, cfg: ppo.PPOConfig, env, spec, reward_fn, warm, eval_cfg) -> dict:
    from maroesl_jax.env import go2

    run_dir = os.path.join(args.out, name)
    os.makedirs(run_dir, exist_ok=True)
    evals_path = os.path.join(run_dir, "evals.jsonl")
    trainer = ppo.make_train(cfg, env, [reward_fn], go2)
    task = go2.task_from_gait(spec)
    eval_key = jax.random.PRNGKey(args.seed + 7)
    steps_per_iter = cfg.num_envs * cfg.unroll_length

    def evaluate(iteration, state):
        ev = evaluate_policies(
            [trainer.policy(state, 0)],
            env,
            eval_key,
            spec,
            judge=OfflineJudge(),
            candidate_ids=[name],
            cfg=eval_cfg,
        )
        c = ev.candidates[0]
        rec = dict(
            iteration=int(iteration),
            env_steps=int(iteration) * steps_per_iter,
            score=c.score,
            gait_match=c.gait_match,
            gait_class_fraction=c.gait_class_fraction,
            fall_rate=c.fall_rate,
            forward_speed=c.forward_speed,
            speed_error=c.speed_error,
            eval_s=c.wall_s,
        )
        rec["meets_bar"] = meets_bar(rec, args)
        append_jsonl(evals_path, rec)
        print(
            f"[finetune] {name} it {iteration}: score {c.score:.1f} gait_match {c.gait_match:.2f} "
            f"falls {c.fall_rate:.2f} speed {c.forward_speed:.2f}",
            file=sys.stderr,
            flush=True,
        )

    if not os.path.exists(evals_path):  # iteration 0: the starting policy (the IQL policy for the warm run)
        evaluate(0, trainer.init(jax.random.PRNGKey(args.seed), tasks=task, warm_start=warm))

    def on_chunk(iteration, metrics, state):
        if iteration % args.eval_every == 0:
            evaluate(iteration, state)

    t0 = time.perf_counter()
    res = ppo.run(
        trainer,
        jax.random.PRNGKey(args.seed),
        run_dir=run_dir,
        tasks=task,
        warm_start=warm,
        progress=True,
        on_chunk=on_chunk,
        metadata=dict(run=name, gait_spec=spec.to_dict()),
    )
    wall = time.perf_counter() - t0
    by_it = {}
    for rec in read_jsonl(evals_path):
        by_it[rec["iteration"]] = rec  # a resumed run re-evaluates: keep the newest
    evals = [by_it[i] for i in sorted(by_it)]
    hist = read_metrics(run_dir, 0)
    first = hist[:20]
    bar = next((e for e in evals if e["meets_bar"]), None)
    return dict(
        run=name,
        iterations=res.iterations,
        wall_s_this_call=wall,
        evals=evals,
        bar_iteration=bar["iteration"] if bar else None,
        bar_env_steps=bar["env_steps"] if bar else None,
        first20_step_reward=[h["step_reward"] for h in first],
        first20_episode_return=[h["episode_return"] for h in first],
        # Counts, not fall_rate: before the first 1000-step timeout only falls end episodes,
        # so falls per ended episode reads 1.0 whenever any robot fell (GPU run, session 5).
        first20_falls=[int(h["falls"]) for h in first],
        final_eval=evals[-1] if evals else None,
    )


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", required=True)
    ap.add_argument("--from-ranking", default=None, help="directory of offline_vs_online_ranking.py")
    ap.add_argument("--gait", default="trot")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--num-envs", type=int, default=4096)
    ap.add_argument("--iterations", type=int, default=1000)
    ap.add_argument("--eval-every", type=int, default=20, help="a multiple of 10 (the chunk size)")
    ap.add_argument("--eval-envs", type=int, default=16)
    ap.add_argument("--eval-seconds", type=float, default=10.0)
    ap.add_argument(
        "--min-std", type=float, default=0.2, help="floor of the warm actor's std (0: keep IQL's)"
    )
    ap.add_argument("--value-warmup", type=int, default=10, help="critic-only iterations of the warm run")
    ap.add_argument("--warm-lr", type=float, default=1e-4, help="initial actor learning rate of the warm run")
    ap.add_argument("--bar-gait-match", type=float, default=0.7)
    ap.add_argument("--bar-fall-rate", type=float, default=0.1)
    ap.add_argument("--bar-speed-error", type=float, default=0.3)
    ap.add_argument("--tiny", action="store_true")
    args = ap.parse_args(argv)
    from maroesl_jax.compile_cache import enable_compilation_cache

    enable_compilation_cache()  # rebuilt programs load from disk instead of compiling again

    from maroesl_jax.env import go2
    from maroesl_jax.env.params import EnvParams
    from maroesl_jax.rewards.compiler import compile_reward

    os.makedirs(args.out, exist_ok=True)
    warm_path = ensure_warm_start(args)
    warm, meta = iql.load_warm_start(warm_path)
    if args.min_std > 0:
        warm = iql.with_min_std(warm, args.min_std)
    spec = GaitSpec.from_dict(meta["gait_spec"]) if "gait_spec" in meta else GaitSpec.for_gait(args.gait)
    reward_fn = compile_reward(meta["source"])

    if args.tiny:
        base = ppo.PPOConfig.tiny(
            num_envs=8, unroll_length=8, num_iterations=4, chunk_iters=2, checkpoint_every=2
        )
        env_params = EnvParams(episode_length=50)
        eval_cfg = EvalConfig(n_envs=2, episode_s=1.2, warmup_s=0.2, render=False)
        args.eval_every, args.value_warmup = 2, 1
    else:
        base = dataclasses.replace(
            ppo.PPOConfig(),
            num_envs=args.num_envs,
            num_iterations=args.iterations,
            chunk_iters=10,
            checkpoint_every=50,
        )
        env_params = EnvParams()
        eval_cfg = EvalConfig(n_envs=args.eval_envs, episode_s=args.eval_seconds, render=False)
    if args.eval_every % base.chunk_iters:
        raise SystemExit(f"--eval-every must be a multiple of {base.chunk_iters} (iterations per chunk)")
    iql_net = ppo.NetworkConfig(
        **{k: tuple(v) if isinstance(v, list) else v for k, v in meta["iql"]["network"].items()}
    )
    if (
        iql_net != base.network
        or meta["gamma"] != base.gamma
        or meta["termination_penalty"] != base.termination_penalty
    ):
        raise SystemExit(
            f"the warm start was trained for network {iql_net}, gamma {meta['gamma']}, termination "
            f"penalty {meta['termination_penalty']}; this PPO uses {base.network}, {base.gamma}, "
            f"{base.termination_penalty}"
        )
    warm_cfg = dataclasses.replace(
        base, value_warmup_iters=args.value_warmup, learning_rate=max(args.warm_lr, base.lr_min)
    )
    env = go2.make_env(env_params)

    runs = {}
    for name, cfg, ws in (("warm", warm_cfg, warm), ("scratch", base, None)):
        runs[name] = run_one(name, args, cfg, env, spec, reward_fn, ws, eval_cfg)
    w, s = runs["warm"], runs["scratch"]
    head = w["first20_step_reward"][0] - s["first20_step_reward"][0]
    worst = min(w["first20_step_reward"])
    collapsed = worst < w["first20_step_reward"][0] - 0.25 * abs(head) if head > 0 else None
    faster = None
    if w["bar_env_steps"] is not None:
        faster = s["bar_env_steps"] is None or w["bar_env_steps"] < s["bar_env_steps"]
    # Hand-off sanity: at iteration 0 the warm run is the IQL policy, so its evaluation must match
    # the phase-2 score of the same candidate (same evaluation loop, settings and reset keys).
    phase2_score = None
    offline_json = os.path.join(os.path.dirname(os.path.dirname(warm_path)), "offline.json")
    if os.path.exists(offline_json):
        with open(offline_json) as f:
            phase2_score = json.load(f)["scores"].get(meta.get("candidate_id"))
    report = dict(
        experiment="finetune_from_iql",
        device=str(jax.devices()[0].device_kind),
        candidate=meta.get("candidate_id"),
        warm_start=warm_path,
        min_std=args.min_std,
        value_warmup=args.value_warmup,
        warm_lr=args.warm_lr,
        bar=dict(
            gait_match=args.bar_gait_match, fall_rate=args.bar_fall_rate, speed_error=args.bar_speed_error
        ),
        warm_bar_env_steps=w["bar_env_steps"],
        scratch_bar_env_steps=s["bar_env_steps"],
        warm_reaches_bar_faster=faster,
        warm_iteration0=w["evals"][0] if w["evals"] else None,
        phase2_score=phase2_score,
        warm_first20_step_reward=w["first20_step_reward"],
        scratch_first20_step_reward=s["first20_step_reward"],
        warm_first20_episode_return=w["first20_episode_return"],
        scratch_first20_episode_return=s["first20_episode_return"],
        warm_first20_falls=w["first20_falls"],
        scratch_first20_falls=s["first20_falls"],
        head_start_step_reward=head,
        warm_collapsed=collapsed,
        warm_final=w["final_eval"],
        scratch_final=s["final_eval"],
        tiny=bool(args.tiny),
    )
    _write(os.path.join(args.out, "report.json"), dict(report, runs=runs))
    print(json.dumps(report), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
