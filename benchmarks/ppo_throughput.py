"""PPO throughput (env steps/s including learning) vs env-only throughput, in one process.

    python benchmarks/ppo_throughput.py --num-envs 8192                 # K = 1
    python benchmarks/ppo_throughput.py --num-envs 4096 --candidates 4 --compare-sequential
    python benchmarks/ppo_throughput.py --tiny                          # CPU smoke run

Env-only: the same Go2 env (same params, domain randomization on), the same total number of
envs (K x num_envs), random actions, unroll_length steps per jitted call, no policy, no reward.
PPO: full iterations (rollout with the policy, the built-in trot reward template, GAE,
num_epochs x num_minibatches Adam steps), chunk_iters iterations per jitted call.
--compare-sequential also times K = 1 with num_envs envs: K sequential runs of that size give
the same steps/s, so "population >= sequential" means population steps/s >= K=1 steps/s.
Prints one JSON line per part as it finishes (env_only, ppo, sequential; a run cut off by a time
limit keeps what it measured), then the summary line.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
import time

import jax
import jax.numpy as jnp


def _reward_fns(k: int, tiny: bool):
    from maroesl_jax.gait import GaitSpec
    from maroesl_jax.rewards import compile_reward, reward_source

    gaits = ["trot", "bound", "pronk", "pace"]
    return [
        compile_reward(reward_source(GaitSpec.for_gait(gaits[i % 4])), isolate=not tiny) for i in range(k)
    ]


def time_env_only(env, n_envs: int, unroll: int, repeats: int) -> dict:
    from maroesl_jax.env import go2

    state = jax.jit(jax.vmap(go2.reset, in_axes=(None, 0)))(
        env, jax.random.split(jax.random.PRNGKey(0), n_envs)
    )
    v_step = jax.vmap(go2.step, in_axes=(None, 0, 0))

    @jax.jit
    def steps(env, carry):
        def body(c, _):
            s, key = c
            key, k = jax.random.split(key)
            a = jax.random.uniform(k, (n_envs, go2.ACTION_SIZE), minval=-1.0, maxval=1.0)
            return (v_step(env, s, a), key), None

        return jax.lax.scan(body, carry, None, length=unroll)[0]

    carry = (state, jax.random.PRNGKey(1))
    t0 = time.perf_counter()
    carry = jax.block_until_ready(steps(env, carry))
    compile_s = time.perf_counter() - t0
    carry = jax.block_until_ready(steps(env, carry))
    t0 = time.perf_counter()
    for _ in range(repeats):
        carry = steps(env, carry)
    jax.block_until_ready(carry)
    dt = time.perf_counter() - t0
    return dict(steps_per_s=n_envs * unroll * repeats / dt, first_call_s=compile_s, timed_s=dt)


def time_ppo(cfg, env, fns, repeats: int) -> dict:
    from maroesl_jax.env import go2
    from maroesl_jax.ppo import make_train

    trainer = make_train(cfg, env, fns, go2)
    state = trainer.init(jax.random.PRNGKey(0))
    t0 = time.perf_counter()
    state, metrics, _ = trainer.train_chunk(state)
    jax.block_until_ready(metrics)
    compile_s = time.perf_counter() - t0
    state, metrics, _ = trainer.train_chunk(state)  # one more warm call
    jax.block_until_ready(metrics)
    t0 = time.perf_counter()
    for _ in range(repeats):
        state, metrics, _ = trainer.train_chunk(state)
    jax.block_until_ready(metrics)
    dt = time.perf_counter() - t0
    steps = trainer.env_steps_per_iteration() * cfg.chunk_iters * repeats
    return dict(
        steps_per_s=steps / dt,
        first_call_s=compile_s,
        timed_s=dt,
        iteration_ms=1e3 * dt / (repeats * cfg.chunk_iters),
        finite=bool(jnp.all(jnp.isfinite(metrics["loss"]))),
    )


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--num-envs", type=int, default=8192, help="envs per candidate")
    ap.add_argument("--candidates", type=int, default=1, help="K reward candidates in one program")
    ap.add_argument("--unroll", type=int, default=24)
    ap.add_argument("--epochs", type=int, default=5)
    ap.add_argument("--minibatches", type=int, default=4)
    ap.add_argument("--chunk-iters", type=int, default=5)
    ap.add_argument("--repeats", type=int, default=3, help="timed calls (after compile + one warm call)")
    ap.add_argument("--hidden", type=int, nargs="+", default=[512, 256, 128])
    ap.add_argument("--compare-sequential", action="store_true", help="also time K=1 with --num-envs envs")
    ap.add_argument("--no-randomization", action="store_true")
    ap.add_argument("--tiny", action="store_true", help="CPU smoke sizes")
    args = ap.parse_args(argv)
    from maroesl_jax.compile_cache import enable_compilation_cache

    enable_compilation_cache()  # rebuilt programs load from disk instead of compiling again
    if args.tiny:
        args.num_envs, args.unroll, args.chunk_iters, args.repeats = 8, 4, 1, 1
        args.epochs, args.minibatches, args.hidden = 1, 2, [32, 32]

    from maroesl_jax.env import go2
    from maroesl_jax.env.params import EnvParams, no_randomization
    from maroesl_jax.ppo import NetworkConfig, PPOConfig

    params = no_randomization(EnvParams()) if args.no_randomization else EnvParams()
    env = go2.make_env(params)
    k = args.candidates
    cfg = PPOConfig(
        num_envs=args.num_envs,
        unroll_length=args.unroll,
        num_epochs=args.epochs,
        num_minibatches=args.minibatches,
        chunk_iters=args.chunk_iters,
        num_iterations=args.chunk_iters,
        donate_state=True,
        network=NetworkConfig(actor_hidden=tuple(args.hidden), critic_hidden=tuple(args.hidden)),
    )
    head = dict(
        benchmark="ppo_throughput",
        device=str(jax.devices()[0].device_kind),
        backend=jax.default_backend(),
        jax=jax.__version__,
        num_envs_per_candidate=args.num_envs,
        candidates=k,
        total_envs=k * args.num_envs,
        unroll=args.unroll,
        epochs=args.epochs,
        minibatches=args.minibatches,
        hidden=args.hidden,
        randomization=not args.no_randomization,
    )

    def measured(part: str, result: dict) -> dict:
        print(json.dumps(dict(head, part=part, **result)), flush=True)
        return result

    with contextlib.redirect_stdout(sys.stderr):
        fns = _reward_fns(k, args.tiny)
    env_only = measured(
        "env_only", time_env_only(env, k * args.num_envs, args.unroll, args.repeats * args.chunk_iters)
    )
    with contextlib.redirect_stdout(sys.stderr):
        ppo = time_ppo(cfg, env, fns, args.repeats)
    measured("ppo", ppo)
    sequential = None
    if args.compare_sequential and k > 1:
        with contextlib.redirect_stdout(sys.stderr):
            sequential = time_ppo(cfg, env, fns[:1], args.repeats)
        measured("sequential_k1", sequential)
    out = dict(
        head,
        part="summary",
        env_only_steps_per_s=round(env_only["steps_per_s"]),
        ppo_steps_per_s=round(ppo["steps_per_s"]),
        ratio=round(ppo["steps_per_s"] / env_only["steps_per_s"], 3),
        ratio_target=0.6,
        ratio_ok=ppo["steps_per_s"] >= 0.6 * env_only["steps_per_s"],
        ppo_iteration_ms=round(ppo["iteration_ms"], 2),
        ppo_compile_s=round(ppo["first_call_s"], 1),
        env_compile_s=round(env_only["first_call_s"], 1),
        finite=ppo["finite"],
    )
    if sequential is not None:
        out.update(
            sequential_k1_steps_per_s=round(sequential["steps_per_s"]),
            population_vs_sequential=round(ppo["steps_per_s"] / sequential["steps_per_s"], 3),
            population_ok=ppo["steps_per_s"] >= sequential["steps_per_s"],
        )
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
