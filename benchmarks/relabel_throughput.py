"""Relabeling throughput: K compiled reward candidates over a stored RewardState dataset.

    python benchmarks/relabel_throughput.py                       # 10M transitions, K = 8 (GPU)
    python benchmarks/relabel_throughput.py --bandwidth 4.8e12    # H200 bandwidth for the bound
    python benchmarks/relabel_throughput.py --tiny                # CPU smoke run

The dataset is a random RewardState batch of --transitions rows created on the device; the K
candidates are built-in templates of different gaits and weights (the sources the offline
designer emits). Each mode is one `relabel` call (one jitted program), timed after a warm-up
call that compiles it:

- totals: only the [K, T] totals are written (what IQL needs);
- components: totals plus every component, [K, T] each (zeros where a candidate lacks it).

The memory-bandwidth bound is (bytes of the RewardState fields that some candidate reads
+ bytes written) / bandwidth: the time to stream the inputs once and write the outputs once.
Prints one JSON line.
"""

from __future__ import annotations

import argparse
import json
import time

import jax
import jax.numpy as jnp

from maroesl_jax.env.reward_state import random_reward_state
from maroesl_jax.gait import GAIT_NAMES, GaitSpec
from maroesl_jax.rewards.compiler import compile_reward
from maroesl_jax.rewards.relabel import choose_chunk_size, input_bytes_read, relabel, stack_rewards
from maroesl_jax.rewards.templates import DEFAULT_WEIGHTS, reward_source

H100_SXM_BANDWIDTH = 3.35e12  # bytes/s


def candidate_sources(k: int) -> list[str]:
    """K distinct template sources: cycle through the gaits, vary the weights on repeats."""
    sources = []
    for i in range(k):
        gait = GAIT_NAMES[i % len(GAIT_NAMES)]
        round_ = i // len(GAIT_NAMES)
        weights = DEFAULT_WEIGHTS.replace(
            gait_contact=DEFAULT_WEIGHTS.gait_contact * (1 + 0.5 * round_),
            feet_clearance=DEFAULT_WEIGHTS.feet_clearance * (1 - 0.25 * round_),
        )
        sources.append(reward_source(GaitSpec.for_gait(gait), weights))
    return sources


def time_mode(states, stacked, with_components: bool, chunk: int, repeats: int) -> dict:
    def run():
        out = relabel(states, stacked, with_components=with_components, chunk_size=chunk)
        jax.block_until_ready(out)
        return out

    t0 = time.perf_counter()
    out = run()
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    for _ in range(repeats):
        out = run()
    seconds = (time.perf_counter() - t0) / repeats
    finite = bool(jnp.all(jnp.isfinite(out.totals)))
    return {
        "seconds": seconds,
        "first_call_s": compile_s,
        "outputs_finite": finite,
        "n_components": len(out.components),
    }


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--transitions", type=int, default=10_000_000)
    parser.add_argument("--k", type=int, default=8, help="number of reward candidates")
    parser.add_argument(
        "--bandwidth",
        type=float,
        default=H100_SXM_BANDWIDTH,
        help="device memory bandwidth in bytes/s (default H100 SXM, 3.35e12)",
    )
    parser.add_argument("--chunk", type=int, default=None, help="transitions per chunk (default: automatic)")
    parser.add_argument(
        "--max-temp-gb",
        type=float,
        default=2.0,
        help="temporary-memory budget that sets the automatic chunk size (GiB)",
    )
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument(
        "--tiny", action="store_true", help="20k transitions, K = 2, 1 repeat (CPU smoke run)"
    )
    args = parser.parse_args(argv)
    if args.tiny:
        args.transitions, args.k, args.repeats = 20_000, 2, 1
    if args.transitions < 1 or args.k < 1:
        parser.error("--transitions and --k must be positive")

    fns = [compile_reward(src) for src in candidate_sources(args.k)]
    stacked = stack_rewards(fns)
    states = jax.jit(random_reward_state, static_argnums=1)(jax.random.PRNGKey(0), args.transitions)
    jax.block_until_ready(states)

    t = args.transitions
    read = input_bytes_read(stacked, t)
    result = {
        "benchmark": "relabel_throughput",
        "device": str(jax.devices()[0]),
        "backend": jax.default_backend(),
        "transitions": t,
        "k": args.k,
        "bandwidth_bytes_per_s": args.bandwidth,
        "bytes_read": read,
        "modes": {},
    }
    for mode, with_components in (("totals", False), ("components", True)):
        chunk = args.chunk or choose_chunk_size(stacked, t, with_components, int(args.max_temp_gb * 2**30))
        timing = time_mode(states, stacked, with_components, chunk, args.repeats)
        n_out = 1 + (timing["n_components"] if with_components else 0)
        written = 4 * args.k * t * n_out
        bound = (read + written) / args.bandwidth
        result["modes"][mode] = {
            **timing,
            "chunk_size": chunk,
            "bytes_written": written,
            "transitions_per_s": t / timing["seconds"],
            "candidate_transitions_per_s": args.k * t / timing["seconds"],
            "bandwidth_bound_s": bound,
            "bound_transitions_per_s": t / bound,
            "fraction_of_bound": bound / timing["seconds"],
            "achieved_bytes_per_s": (read + written) / timing["seconds"],
        }
    print(json.dumps(result))
    return result


if __name__ == "__main__":
    main()
