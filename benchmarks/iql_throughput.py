"""IQL gradient steps/s for K vmapped candidates, the cost of phase 2, and one PPO candidate.

    python benchmarks/iql_throughput.py                      # K = 1 and 8, phase 2 vs PPO, on the GPU
    python benchmarks/iql_throughput.py --k 1 4 8 16 32 --independent
    python benchmarks/iql_throughput.py --tiny               # CPU smoke run

Parts (each prints one JSON line; a last line sums up):
1. phase2: `run_phase2` end to end, as `learn` calls it, for K = max(--k) at the default
   IQLConfig on a synthetic dataset of --transitions rows: relabel of K built-in template
   rewards, device data, IQL with its compile, rollouts + gait metrics + judge at the default
   EvalConfig, the reward-judge agreement. Measured, not summed; run first, so that its compiles
   are its own and not served by the persistent cache from part 2.
2. iql: the default IQLConfig learner (PPO-sized actor and V, 2 x 256 twin Q, batch 256) on a
   synthetic Go2-sized dataset (obs 47, privileged obs 81, action 12) held on the device; one
   compile chunk, then timed chunks, for each K and each --unroll (IQLConfig.scan_unroll).
   steps_per_s counts lockstep steps (each updates all K learners); candidate_steps_per_s =
   K * steps_per_s.
3. ppo: one phase-1 PPO candidate (default PPOConfig, trot template reward) on the same card:
   the compile chunk, then timed chunks; time per iteration x num_iterations.
Target: phase 2 for 8 candidates < one PPO candidate.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import time

import jax
import jax.numpy as jnp
import numpy as np


def _device() -> str:
    return str(jax.devices()[0].device_kind)


def _peak_bytes() -> int | None:
    try:
        stats = jax.devices()[0].memory_stats()
    except Exception:  # noqa: BLE001 - CPU has none
        return None
    return None if not stats else int(stats.get("peak_bytes_in_use", 0))


def synthetic_device_data(n: int, k: int, obs: int, priv: int, act: int, seed: int = 0):
    from maroesl_jax.iql.data import DeviceData

    keys = jax.random.split(jax.random.PRNGKey(seed), 6)
    normal = lambda key, shape: jax.random.normal(key, shape, jnp.float32)  # noqa: E731
    return DeviceData(
        obs=normal(keys[0], (n, obs)),
        privileged_obs=normal(keys[1], (n, priv)),
        action=normal(keys[2], (n, act)),
        next_privileged_obs=normal(keys[3], (n, priv)),
        mask=(jax.random.uniform(keys[4], (n,)) > 0.001).astype(jnp.float32),
        rewards=0.3 * normal(keys[5], (k, n)),
    )


def bench_iql(k: int, cfg, n: int, obs: int, priv: int, act: int, timed_chunks: int) -> dict:
    from maroesl_jax.iql.learner import make_learner

    learner = make_learner(cfg, obs, priv, act)
    data = synthetic_device_data(n, k, obs, priv, act)
    states = learner.init(jax.random.split(jax.random.PRNGKey(1), k))
    t0 = time.perf_counter()
    states, m = learner.train_chunk(states, data, jax.random.PRNGKey(2))
    jax.block_until_ready((states, m))
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    for c in range(timed_chunks):
        states, m = learner.train_chunk(states, data, jax.random.PRNGKey(3 + c))
    jax.block_until_ready((states, m))
    dt = time.perf_counter() - t0
    steps = timed_chunks * cfg.chunk_steps
    sps = steps / dt
    finite = bool(np.all(np.isfinite(np.asarray(m["q_loss"]))))
    return dict(
        bench="iql_throughput",
        part="iql",
        device=_device(),
        K=k,
        batch=cfg.batch_size,
        shared_indices=cfg.shared_indices,
        transitions=n,
        chunk_steps=cfg.chunk_steps,
        first_chunk_s=compile_s,
        ms_per_step=1e3 * dt / steps,
        steps_per_s=sps,
        candidate_steps_per_s=k * sps,
        minutes_per_1M_steps=1e6 / sps / 60.0,
        finite=finite,
        peak_gpu_bytes=_peak_bytes(),
    )


def template_rewards(k: int):
    """k distinct built-in trot template rewards (weight variants), compiled."""
    from maroesl_jax.gait import GaitSpec
    from maroesl_jax.rewards.compiler import compile_reward
    from maroesl_jax.rewards.templates import DEFAULT_WEIGHTS, reward_source

    spec = GaitSpec.for_gait("trot")
    fns = []
    for i in range(k):
        w = DEFAULT_WEIGHTS.replace(gait_contact=DEFAULT_WEIGHTS.gait_contact * (1.0 + 0.1 * i))
        fns.append(compile_reward(reward_source(spec, w)))
    return fns


def synthetic_dataset(n: int, obs: int, priv: int, act: int):
    from maroesl_jax.env.reward_state import random_reward_state
    from maroesl_jax.ppo.dataset import Dataset

    r = np.random.default_rng(0)
    f = lambda *s: r.standard_normal(size=s, dtype=np.float32)  # noqa: E731
    term = (r.random(n) < 0.002).astype(np.float32)
    rs = jax.tree.map(np.asarray, random_reward_state(jax.random.PRNGKey(0), n))
    return Dataset(
        obs=f(n, obs),
        privileged_obs=f(n, priv),
        action=f(n, act),
        next_obs=f(n, obs),
        next_privileged_obs=f(n, priv),
        reward=f(n),
        done=term,
        terminated=term,
        truncated=np.zeros(n, np.float32),
        reward_state=rs,
        candidate_id=np.zeros(n, np.int32),
        iteration=np.zeros(n, np.int32),
        source_id=np.zeros(n, np.int32),
    )


def bench_phase2(k: int, cfg, n: int, eval_cfg, episode_length: int, obs: int, priv: int, act: int) -> dict:
    """Phase 2 as `learn` runs it (`run_phase2`: relabel, device data, IQL, rollouts + judge, the
    reward-judge agreement), timed end to end on a synthetic dataset of n transitions. The
    reward compiles belong to the design step and are done before the clock starts."""
    from maroesl_jax.design.offline_judge import OfflineJudge
    from maroesl_jax.env import go2
    from maroesl_jax.env.params import EnvParams
    from maroesl_jax.gait import GaitSpec
    from maroesl_jax.pipeline.phase2 import run_phase2

    fns = template_rewards(k)
    ds = synthetic_dataset(n, obs, priv, act)
    env = go2.make_env(EnvParams(episode_length=episode_length))
    t0 = time.perf_counter()
    p2 = run_phase2(
        ds,
        fns,
        env,
        jax.random.PRNGKey(0),
        GaitSpec.for_gait("trot"),
        judge=OfflineJudge(),
        cfg=cfg,
        eval_cfg=eval_cfg,
        progress=False,
    )
    total = time.perf_counter() - t0
    per = [c.wall_s for c in p2.evaluation.candidates]
    return dict(
        bench="iql_throughput",
        part="phase2",
        device=_device(),
        K=k,
        transitions=n,
        num_steps=cfg.num_steps,
        scan_unroll=cfg.scan_unroll,
        phase2_s=total,
        timings=p2.timings,
        iql_first_chunk_s=p2.result.first_chunk_s,
        iql_steps_per_s=p2.result.steps_per_s,
        eval_first_candidate_s=per[0],
        eval_later_candidate_s=float(np.mean(per[1:])) if k > 1 else None,
        render=eval_cfg.render,
        n_envs=eval_cfg.n_envs,
        episode_s=eval_cfg.episode_s,
        peak_gpu_bytes=_peak_bytes(),
    )


def bench_ppo(ppo_cfg, timed_chunks: int) -> dict:
    from maroesl_jax import ppo
    from maroesl_jax.env import go2
    from maroesl_jax.env.params import EnvParams
    from maroesl_jax.gait import GaitSpec

    env = go2.make_env(EnvParams())
    spec = GaitSpec.for_gait("trot")
    trainer = ppo.make_train(ppo_cfg, env, template_rewards(1), go2)
    state = trainer.init(jax.random.PRNGKey(0), tasks=go2.task_from_gait(spec))
    t0 = time.perf_counter()
    state, m, _ = trainer.train_chunk(state)
    jax.block_until_ready(m)
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    for _ in range(timed_chunks):
        state, m, _ = trainer.train_chunk(state)
    jax.block_until_ready(m)
    per_iter = (time.perf_counter() - t0) / (timed_chunks * ppo_cfg.chunk_iters)
    total = compile_s + per_iter * (ppo_cfg.num_iterations - ppo_cfg.chunk_iters)
    return dict(
        bench="iql_throughput",
        part="ppo_candidate",
        device=_device(),
        num_envs=ppo_cfg.num_envs,
        unroll_length=ppo_cfg.unroll_length,
        num_iterations=ppo_cfg.num_iterations,
        first_chunk_s=compile_s,
        s_per_iteration=per_iter,
        env_steps_per_s=ppo_cfg.num_envs * ppo_cfg.unroll_length / per_iter,
        ppo_candidate_s=total,
    )


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--k", type=int, nargs="+", default=[1, 8], help="numbers of candidates to time")
    ap.add_argument("--transitions", type=int, default=4_000_000, help="dataset size on the device")
    ap.add_argument("--batch", type=int, default=None, help="minibatch (default: IQLConfig's, 256)")
    ap.add_argument("--independent", action="store_true", help="per-candidate minibatch indices")
    ap.add_argument("--chunk-steps", type=int, default=2000)
    ap.add_argument("--timed-chunks", type=int, default=3)
    ap.add_argument(
        "--num-steps", type=int, default=None, help="phase-2 gradient steps (default: IQLConfig's)"
    )
    ap.add_argument(
        "--unroll",
        type=int,
        nargs="+",
        default=[1, 4, 8],
        help="IQLConfig.scan_unroll values to time; phase 2 runs with the fastest",
    )
    ap.add_argument("--ppo-timed-chunks", type=int, default=2)
    ap.add_argument("--skip-phase2", action="store_true", help="time the gradient steps only")
    ap.add_argument("--skip-ppo", action="store_true")
    ap.add_argument("--no-render", action="store_true", help="evaluate without frame grids")
    ap.add_argument("--tiny", action="store_true", help="CPU smoke: small data, networks, envs")
    args = ap.parse_args()
    from maroesl_jax.compile_cache import enable_compilation_cache

    enable_compilation_cache()  # rebuilt programs load from disk instead of compiling again

    from maroesl_jax.env import go2
    from maroesl_jax.iql.config import IQLConfig
    from maroesl_jax.evaluation.judge_rollouts import EvalConfig
    from maroesl_jax.ppo.config import PPOConfig

    obs, priv, act = go2.OBS_SIZE, go2.PRIVILEGED_OBS_SIZE, go2.ACTION_SIZE
    base = IQLConfig.tiny() if args.tiny else IQLConfig()
    ppo_cfg = PPOConfig.tiny(chunk_iters=2, num_iterations=4) if args.tiny else PPOConfig()
    eval_cfg = EvalConfig(render=not args.no_render)
    episode_length = 1000
    if args.tiny:
        args.k = sorted({min(k, 2) for k in args.k} | {1})
        args.transitions, args.chunk_steps, args.timed_chunks, args.unroll = 4000, 20, 1, [1]
        args.ppo_timed_chunks = 1
        eval_cfg = EvalConfig(n_envs=2, episode_s=1.2, warmup_s=0.2, render=False)
        episode_length = 100
    num_steps = args.num_steps or base.num_steps
    chunk = min(args.chunk_steps, num_steps)
    cfg = dataclasses.replace(
        base,
        chunk_steps=chunk,
        num_steps=chunk * max(1, num_steps // chunk),
        batch_size=args.batch or base.batch_size,
        shared_indices=not args.independent,
        donate_state=True,
    )
    k_phase2 = max(args.k)

    # Phase 2 first, so that its compiles are its own (the sweep below builds the same IQL program,
    # and the persistent compilation cache would hand it over).
    p2 = None
    if not args.skip_phase2:
        p2 = bench_phase2(k_phase2, cfg, args.transitions, eval_cfg, episode_length, obs, priv, act)
        print(json.dumps(p2), flush=True)
    rows = {}
    for k in args.k:
        for u in args.unroll:
            rows[k, u] = bench_iql(
                k,
                dataclasses.replace(cfg, scan_unroll=u),
                args.transitions,
                obs,
                priv,
                act,
                args.timed_chunks,
            )
            rows[k, u]["scan_unroll"] = u
            print(json.dumps(rows[k, u]), flush=True)
    best_u = min(args.unroll, key=lambda u: rows[k_phase2, u]["ms_per_step"])
    ppo_row = None
    if not args.skip_ppo:
        ppo_row = bench_ppo(ppo_cfg, args.ppo_timed_chunks)
        print(json.dumps(ppo_row), flush=True)

    it = rows[k_phase2, cfg.scan_unroll] if (k_phase2, cfg.scan_unroll) in rows else rows[k_phase2, best_u]
    phase2_s = p2["phase2_s"] if p2 else None
    ppo_s = ppo_row["ppo_candidate_s"] if ppo_row else None
    summary = dict(
        bench="iql_throughput",
        part="summary",
        device=_device(),
        K=k_phase2,
        num_steps=num_steps,
        steps_per_s={f"K{k}_unroll{u}": r["steps_per_s"] for (k, u), r in rows.items()},
        best_unroll=best_u,
        cost_k_vs_1=(it["ms_per_step"] / rows[1, best_u]["ms_per_step"]) if (1, best_u) in rows else None,
        phase2_s=phase2_s,
        ppo_candidate_s=ppo_s,
        phase2_over_ppo=(phase2_s / ppo_s) if (p2 and ppo_row) else None,
        target_met=(phase2_s < ppo_s) if (p2 and ppo_row) else None,
        # IQL steps at which phase 2 would cost exactly one PPO candidate (compiles included).
        breakeven_num_steps=(
            max(0, int(cfg.num_steps + (ppo_s - phase2_s) * it["steps_per_s"])) if (p2 and ppo_row) else None
        ),
        iql_1M_steps_min=(1e6 / it["steps_per_s"]) / 60.0,
        tiny=args.tiny,
    )
    if any(not math.isfinite(v) for v in summary["steps_per_s"].values()):
        summary["error"] = "non-finite timing"
    print(json.dumps(summary), flush=True)


if __name__ == "__main__":
    main()
