"""Candidate-population throughput on 1, 2, 4 and 8 GPUs of one host (the `devices` option).

    python benchmarks/multi_gpu_scaling.py                          # weak scaling, PPO + IQL, all visible GPUs
    python benchmarks/multi_gpu_scaling.py --algo ppo --devices 1 2 4
    python benchmarks/multi_gpu_scaling.py --mode strong --candidates 8
    python benchmarks/multi_gpu_scaling.py --tiny                   # CPU smoke: 4 fake CPU devices, toy env

For each device count n (counts above jax.device_count() are skipped and listed), the same
population program runs with PPOConfig.devices = n / IQLConfig.devices = n; n = 1 is the plain
single-device program (devices=None), the baseline.
- weak (default): K = candidates_per_device * n, the per-device work is fixed;
- strong: K = --candidates for every n (K must be a multiple of each n).
Throughput: PPO env steps/s of the whole population (rollout + learning, chunk_iters iterations
per jitted call); IQL candidate gradient steps/s (K x lockstep steps/s) on a synthetic dataset
held on every device. Each count: one compile call and one warm call, then --repeats timed calls.
scaling_efficiency(n) = (throughput(n) / n) / (throughput(base) / base), base = the smallest count.
The candidates never communicate, so the ideal is 1.0; the gap is launch overhead, the small
gather of the metrics to every device, and host-side dispatch of n programs.

Several hosts: start one process per host with --distributed, which calls
jax.distributed.initialize() (SLURM / Open MPI / TPU are auto-detected; else pass --coordinator
host0:1234 --num-processes 2 --process-id i). Only counts that give every process a device run,
and process 0 prints. Prints one JSON line.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import sys
import time

# Go2 sizes of the IQL inputs (policy obs, privileged obs, action); the dataset is synthetic.
GO2_OBS, GO2_PRIV, GO2_ACT = 47, 81, 12


def _parse(argv):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--devices", type=int, nargs="+", default=[1, 2, 4, 8], help="device counts to time")
    ap.add_argument("--mode", choices=("weak", "strong"), default="weak")
    ap.add_argument("--candidates-per-device", type=int, default=2, help="weak scaling: K = this x devices")
    ap.add_argument("--candidates", type=int, default=8, help="strong scaling: K for every device count")
    ap.add_argument("--algo", choices=("ppo", "iql", "both"), default="both")
    ap.add_argument(
        "--env",
        choices=("go2", "toy"),
        default=None,
        help="go2 (MJX Go2, default) or toy (tests/ppo_toy_env.py point mass; default with --tiny)",
    )
    ap.add_argument("--num-envs", type=int, default=4096, help="PPO envs per candidate")
    ap.add_argument("--unroll", type=int, default=24)
    ap.add_argument("--epochs", type=int, default=5)
    ap.add_argument("--minibatches", type=int, default=4)
    ap.add_argument("--chunk-iters", type=int, default=5, help="PPO iterations per jitted call")
    ap.add_argument("--hidden", type=int, nargs="+", default=[512, 256, 128])
    ap.add_argument(
        "--iql-transitions", type=int, default=2_000_000, help="synthetic dataset size (on every device)"
    )
    ap.add_argument("--iql-chunk-steps", type=int, default=1000)
    ap.add_argument("--iql-batch", type=int, default=256)
    ap.add_argument(
        "--repeats", type=int, default=3, help="timed calls per count (after compile + one warm call)"
    )
    ap.add_argument(
        "--fake-cpu-devices",
        type=int,
        default=None,
        help="run on N fake CPU devices (XLA_FLAGS=--xla_force_host_platform_device_count=N)",
    )
    ap.add_argument(
        "--distributed", action="store_true", help="multi-host: jax.distributed.initialize() first"
    )
    ap.add_argument(
        "--coordinator", default=None, help="with --distributed: host:port of process 0 (else auto-detected)"
    )
    ap.add_argument("--num-processes", type=int, default=None, help="with --distributed (else auto-detected)")
    ap.add_argument("--process-id", type=int, default=None, help="with --distributed (else auto-detected)")
    ap.add_argument("--tiny", action="store_true", help="CPU smoke: 4 fake CPU devices, toy env, tiny sizes")
    args = ap.parse_args(argv)
    if args.tiny:
        args.fake_cpu_devices = args.fake_cpu_devices or 4
        args.env = args.env or "toy"
        args.devices = [d for d in args.devices if d <= args.fake_cpu_devices]
        args.candidates_per_device, args.candidates = 1, 4
        args.num_envs, args.unroll, args.epochs, args.minibatches, args.chunk_iters = 8, 4, 1, 2, 2
        args.hidden, args.repeats = [32, 32], 1
        args.iql_transitions, args.iql_chunk_steps, args.iql_batch = 1024, 20, 32
    args.env = args.env or "go2"
    if min(args.devices) < 1 or min(args.candidates_per_device, args.candidates) < 1:
        ap.error("--devices, --candidates and --candidates-per-device must be >= 1")
    return args


def _setup_jax(args):
    """XLA reads its flags once, at the first jax import: set them before that."""
    if args.fake_cpu_devices:
        os.environ["JAX_PLATFORMS"] = "cpu"
        flags = os.environ.get("XLA_FLAGS", "")
        os.environ["XLA_FLAGS"] = (
            f"{flags} --xla_force_host_platform_device_count={args.fake_cpu_devices}".strip()
        )
    import jax

    if args.distributed:
        jax.distributed.initialize(
            coordinator_address=args.coordinator, num_processes=args.num_processes, process_id=args.process_id
        )
    return jax


def _env_and_rewards(kind: str, k: int):
    from maroesl_jax.gait import GaitSpec
    from maroesl_jax.rewards import compile_reward, reward_source

    if kind == "toy":
        sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), os.pardir, "tests"))
        import ppo_toy_env as spec  # noqa: E402

        env = spec.make_env()
    else:
        from maroesl_jax.env import go2 as spec
        from maroesl_jax.env.params import EnvParams

        env = spec.make_env(EnvParams())
    gaits = ["trot", "bound", "pronk", "pace"]
    fns = [compile_reward(reward_source(GaitSpec.for_gait(gaits[i % 4])), isolate=False) for i in range(k)]
    return env, spec, fns


def _timed(call, state, repeats: int):
    """(state, first_call_s, timed_s): one compile call, one warm call, `repeats` timed calls."""
    import jax

    t0 = time.perf_counter()
    state, out = call(state)
    jax.block_until_ready((state, out))
    first = time.perf_counter() - t0
    state, out = call(state)
    jax.block_until_ready((state, out))
    t0 = time.perf_counter()
    for _ in range(repeats):
        state, out = call(state)
    jax.block_until_ready((state, out))
    return state, out, first, time.perf_counter() - t0


def bench_ppo(args, n: int, k: int) -> dict:
    import jax
    import numpy as np

    from maroesl_jax.ppo import NetworkConfig, PPOConfig, make_train

    env, spec, fns = _env_and_rewards(args.env, k)
    hidden = tuple(args.hidden)
    cfg = PPOConfig(
        num_envs=args.num_envs,
        unroll_length=args.unroll,
        num_epochs=args.epochs,
        num_minibatches=args.minibatches,
        chunk_iters=args.chunk_iters,
        num_iterations=args.chunk_iters,
        donate_state=True,
        devices=None if n == 1 else n,
        network=NetworkConfig(actor_hidden=hidden, critic_hidden=hidden),
    )
    trainer = make_train(cfg, env, fns, spec)
    state = trainer.init(jax.random.PRNGKey(0))

    def call(st):
        st, metrics, _ = trainer.train_chunk(st)
        return st, metrics["loss"]

    _, loss, first, dt = _timed(call, state, args.repeats)
    steps = trainer.env_steps_per_iteration() * cfg.chunk_iters * args.repeats
    return dict(
        devices=n,
        candidates=k,
        steps_per_s=steps / dt,
        iteration_ms=1e3 * dt / (args.repeats * cfg.chunk_iters),
        first_call_s=first,
        finite=bool(np.all(np.isfinite(np.asarray(loss)))),
    )


def bench_iql(args, n: int, k: int) -> dict:
    import jax
    import jax.numpy as jnp
    import numpy as np

    from maroesl_jax.iql import DeviceData, IQLConfig, make_learner
    from maroesl_jax.ppo import NetworkConfig

    hidden = tuple(args.hidden)
    cfg = IQLConfig(
        chunk_steps=args.iql_chunk_steps,
        num_steps=args.iql_chunk_steps,
        batch_size=args.iql_batch,
        devices=None if n == 1 else n,
        q_hidden=(256, 256) if not args.tiny else (32, 32),
        network=NetworkConfig(actor_hidden=hidden, critic_hidden=hidden),
    )
    learner = make_learner(cfg, GO2_OBS, GO2_PRIV, GO2_ACT)
    m = args.iql_transitions
    keys = jax.random.split(jax.random.PRNGKey(0), 6)
    normal = lambda key, shape: jax.random.normal(key, shape, jnp.float32)  # noqa: E731
    data = learner.place_data(
        DeviceData(
            obs=normal(keys[0], (m, GO2_OBS)),
            privileged_obs=normal(keys[1], (m, GO2_PRIV)),
            action=normal(keys[2], (m, GO2_ACT)),
            next_privileged_obs=normal(keys[3], (m, GO2_PRIV)),
            mask=(jax.random.uniform(keys[4], (m,)) > 0.002).astype(jnp.float32),
            rewards=0.3 * normal(keys[5], (k, m)),
        )
    )
    states = learner.init(jax.random.split(jax.random.PRNGKey(1), k))
    counter = iter(range(10**9))

    def call(st):
        return learner.train_chunk(st, data, jax.random.PRNGKey(next(counter)))

    _, metrics, first, dt = _timed(call, states, args.repeats)
    sps = cfg.chunk_steps * args.repeats / dt
    return dict(
        devices=n,
        candidates=k,
        candidate_steps_per_s=k * sps,
        steps_per_s=sps,
        first_call_s=first,
        finite=bool(np.all(np.isfinite(np.asarray(metrics["q_loss"])))),
    )


def _with_efficiency(rows: list[dict], key: str) -> list[dict]:
    if not rows:
        return rows
    base = rows[0]
    per_device0 = base[key] / base["devices"]
    for r in rows:
        r["per_device"] = r[key] / r["devices"]
        r["scaling_efficiency"] = round(r["per_device"] / per_device0, 3)
        r["speedup"] = round(r[key] / base[key], 3)
    return rows


def main(argv=None) -> int:
    args = _parse(argv)
    jax = _setup_jax(args)
    from maroesl_jax.sharding import candidate_mesh

    counts, skipped = [], []
    for n in sorted(set(args.devices)):
        k = args.candidates_per_device * n if args.mode == "weak" else args.candidates
        try:
            if n > 1:
                candidate_mesh(n, k)
            elif jax.process_count() > 1:
                raise ValueError("devices=1 cannot span several processes")
        except ValueError as e:
            skipped.append(dict(devices=n, reason=str(e)))
            continue
        counts.append((n, k))
    results = {}
    with contextlib.redirect_stdout(sys.stderr):
        for algo, bench, key in (
            ("ppo", bench_ppo, "steps_per_s"),
            ("iql", bench_iql, "candidate_steps_per_s"),
        ):
            if args.algo in (algo, "both"):
                rows = []
                for n, k in counts:
                    rows.append(bench(args, n, k))
                    print(f"[scaling] {algo} devices={n} K={k}: {rows[-1][key]:.4g}/s", flush=True)
                results[algo] = _with_efficiency(rows, key)
    for rows in results.values():
        for r in rows:
            for name, value in r.items():
                if isinstance(value, float):
                    r[name] = round(value, 3) if value < 1e3 else round(value)
    out = dict(
        benchmark="multi_gpu_scaling",
        device=str(jax.devices()[0].device_kind),
        backend=jax.default_backend(),
        jax=jax.__version__,
        visible_devices=jax.device_count(),
        processes=jax.process_count(),
        mode=args.mode,
        env=args.env,
        num_envs_per_candidate=args.num_envs,
        unroll=args.unroll,
        epochs=args.epochs,
        minibatches=args.minibatches,
        hidden=args.hidden,
        iql_transitions=args.iql_transitions,
        iql_batch=args.iql_batch,
        tiny=args.tiny,
        fake_cpu_devices=args.fake_cpu_devices,
        **results,
        skipped=skipped,
    )
    if jax.process_index() == 0:
        print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
