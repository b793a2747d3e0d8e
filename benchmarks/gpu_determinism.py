"""Is PPO on the GPU bit-reproducible, and what does XLA's deterministic mode cost?

    python benchmarks/gpu_determinism.py            # the three child processes below, then a summary line
    python benchmarks/gpu_determinism.py --tiny     # CPU smoke sizes

A child process trains PPO (K = 1, the trot template, domain randomization on) twice from
PRNGKey(0) with one compiled program and prints a digest of each run's final training state
(parameters, optimizer, normalizer, env states, keys), whether the two are identical, the largest
difference and steps/s. The parent runs a child with the default flags, one with XLA's
deterministic GPU ops, and the default again (another process, programs from the persistent
compilation cache: reproducible across processes?), one JSON line each, then a summary.
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import json
import os
import subprocess
import sys
import time

DETERMINISTIC_FLAGS = (
    "--xla_gpu_deterministic_ops=true",
    "--xla_gpu_exclude_nondeterministic_ops=true --xla_gpu_enable_scatter_determinism_expander=true",
)


def _state_arrays(state) -> list:
    import jax
    import numpy as np

    out = []
    for x in jax.tree.leaves(state):
        if hasattr(x, "dtype") and jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key):
            x = jax.random.key_data(x)
        out.append(np.asarray(x))
    return out


def child(args) -> dict:
    import jax
    import numpy as np

    from maroesl_jax.compile_cache import enable_compilation_cache
    from maroesl_jax.env import go2
    from maroesl_jax.env.params import EnvParams
    from maroesl_jax.gait import GaitSpec
    from maroesl_jax.ppo import NetworkConfig, PPOConfig, make_train
    from maroesl_jax.rewards import compile_reward, reward_source

    enable_compilation_cache()
    net = NetworkConfig(actor_hidden=(32, 32), critic_hidden=(32, 32)) if args.tiny else NetworkConfig()
    cfg = PPOConfig(
        num_envs=args.num_envs,
        unroll_length=args.unroll,
        chunk_iters=args.chunk_iters,
        num_iterations=args.chunks * args.chunk_iters,
        num_epochs=1 if args.tiny else 5,
        num_minibatches=2 if args.tiny else 4,
        network=net,
    )
    with contextlib.redirect_stdout(sys.stderr):
        fns = [compile_reward(reward_source(GaitSpec.for_gait("trot")), isolate=not args.tiny)]
    trainer = make_train(cfg, go2.make_env(EnvParams()), fns, go2)
    runs = []
    for _ in range(2):
        t0 = time.perf_counter()
        state = trainer.init(jax.random.PRNGKey(0))
        for _ in range(args.chunks):
            state, metrics, _ = trainer.train_chunk(state)
        jax.block_until_ready((state, metrics))
        arrays = _state_arrays(state)
        digest = hashlib.sha256(b"".join(a.tobytes() for a in arrays)).hexdigest()[:16]
        runs.append(dict(seconds=time.perf_counter() - t0, digest=digest, arrays=arrays))
    a, b = runs[0]["arrays"], runs[1]["arrays"]
    diffs = [
        float(np.max(np.abs(x.astype(np.float64) - y.astype(np.float64))))
        for x, y in zip(a, b)
        if x.size and np.issubdtype(x.dtype, np.floating)
    ]
    steps = trainer.env_steps_per_iteration() * cfg.num_iterations
    return dict(
        device=str(jax.devices()[0].device_kind),
        xla_flags=os.environ.get("XLA_FLAGS", ""),
        num_envs=args.num_envs,
        iterations=cfg.num_iterations,
        digests=[r["digest"] for r in runs],
        identical_in_process=runs[0]["digest"] == runs[1]["digest"],
        max_abs_diff=max(diffs, default=0.0),
        first_run_s=round(runs[0]["seconds"], 2),
        second_run_s=round(runs[1]["seconds"], 2),
        steps_per_s=round(steps / runs[1]["seconds"]),
    )


def _run_child(argv: list[str], xla_flags: str, timeout: float) -> dict:
    env = dict(os.environ)
    env.pop("XLA_FLAGS", None)
    if xla_flags:
        env["XLA_FLAGS"] = xla_flags
    try:
        p = subprocess.run(
            [sys.executable, __file__, "--child", *argv],
            env=env,
            capture_output=True,
            text=True,
            timeout=timeout,
        )
    except subprocess.TimeoutExpired:
        return dict(xla_flags=xla_flags, error=f"timed out after {timeout:.0f} s")
    lines = [ln for ln in p.stdout.splitlines() if ln.startswith("{")]
    if p.returncode != 0 or not lines:
        return dict(xla_flags=xla_flags, error=f"exit {p.returncode}", stderr_tail=p.stderr[-1500:])
    return json.loads(lines[-1])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--num-envs", type=int, default=2048)
    ap.add_argument("--unroll", type=int, default=24)
    ap.add_argument("--chunk-iters", type=int, default=10)
    ap.add_argument("--chunks", type=int, default=6)
    ap.add_argument("--child-timeout", type=float, default=150.0, help="seconds per child process")
    ap.add_argument("--tiny", action="store_true", help="CPU smoke sizes")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.tiny:
        args.num_envs, args.unroll, args.chunk_iters, args.chunks = 8, 4, 1, 2
    if args.child:
        print(json.dumps(child(args)), flush=True)
        return 0
    sizes = [
        "--num-envs",
        str(args.num_envs),
        "--unroll",
        str(args.unroll),
        "--chunk-iters",
        str(args.chunk_iters),
        "--chunks",
        str(args.chunks),
    ] + (["--tiny"] if args.tiny else [])
    results = {}

    def measured(name: str, flags: str) -> dict:
        r = dict(bench="gpu_determinism", part=name, **_run_child(sizes, flags, args.child_timeout))
        print(json.dumps(r), flush=True)
        return r

    results["default"] = measured("default", "")
    for flags in DETERMINISTIC_FLAGS:  # the first this XLA knows
        results["deterministic"] = measured("deterministic", flags)
        if "error" not in results["deterministic"]:
            break
    results["default_again"] = measured("default_again", "")
    d, det, again = results["default"], results["deterministic"], results["default_again"]
    ok = [r for r in (d, det, again) if "error" not in r]
    summary = dict(
        bench="gpu_determinism",
        part="summary",
        device=ok[0]["device"] if ok else None,
        default_identical_in_process=d.get("identical_in_process"),
        default_identical_across_processes=(
            d["digests"][0] == again["digests"][0] if "error" not in d and "error" not in again else None
        ),
        deterministic_flags=det.get("xla_flags"),
        deterministic_identical_in_process=det.get("identical_in_process"),
        deterministic_speed_ratio=(
            round(det["steps_per_s"] / d["steps_per_s"], 3)
            if "error" not in d and "error" not in det
            else None
        ),
    )
    print(json.dumps(summary), flush=True)
    return 0 if len(ok) == 3 else 1


if __name__ == "__main__":
    sys.exit(main())
