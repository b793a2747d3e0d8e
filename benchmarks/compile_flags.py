"""What XLA's GPU flags cost in compile time and buy in run time, for learn's largest program (issue 23).

    python benchmarks/compile_flags.py                          # the settings below, one process each
    python benchmarks/compile_flags.py --setting none --setting autotune0
    python benchmarks/compile_flags.py --tiny --setting none    # CPU smoke run

The program is phase 1's PPO chunk of the default preset (K = 3 trot templates, 2048 envs each,
10 iterations with dataset collection), built the way `learn` builds it. Each setting runs in a
fresh process with the persistent compilation cache off, so every compile is a cold one: the
first skill on a fresh machine. Per setting: init's wall time (its compile included), the chunk's
trace + lowering, its XLA compile, and env steps/s of two compiled calls after a warm one.
One JSON line per setting as it finishes (a call cut off by a time limit keeps what it got).

XLA_FLAGS from the environment is kept, less the flags that a setting names itself.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

SETTINGS = {
    "none": "",
    "triton_any": "--xla_gpu_triton_gemm_any=True",  # MJX's docs suggest it for run time
    "autotune0": "--xla_gpu_autotune_level=0",
    "triton_any_autotune0": "--xla_gpu_triton_gemm_any=True --xla_gpu_autotune_level=0",
}
OWN_FLAGS = ("--xla_gpu_triton_gemm_any", "--xla_gpu_autotune_level")


def _flags_for(setting: str) -> str:
    kept = [f for f in os.environ.get("XLA_FLAGS", "").split() if not f.startswith(OWN_FLAGS)]
    return " ".join([*kept, SETTINGS[setting]]).strip()


def child(setting: str, tiny: bool, repeats: int) -> dict:
    import jax

    from maroesl_jax.env import go2
    from maroesl_jax.env.params import make_params
    from maroesl_jax.gait import GaitSpec
    from maroesl_jax.pipeline.config import preset
    from maroesl_jax.ppo import make_train
    from maroesl_jax.rewards import compile_reward
    from maroesl_jax.rewards.templates import reward_source

    cfg = preset("tiny" if tiny else "default")
    ppo = cfg.phase1
    k = cfg.design.phase1_candidates
    spec = GaitSpec.for_gait("trot")
    env = go2.make_env(make_params(cfg.env))
    trainer = make_train(ppo, env, [compile_reward(reward_source(spec))] * k)
    t0 = time.perf_counter()
    state = jax.block_until_ready(trainer.init(jax.random.PRNGKey(0), [go2.task_from_gait(spec)] * k))
    init_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    lowered = trainer._chunk.lower(trainer.env, state, trainer.reward_constants)
    lower_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    compiled = lowered.compile()
    compile_s = time.perf_counter() - t0

    def call(s):
        s, stats, _ = compiled(trainer.env, s, trainer.reward_constants)
        return jax.block_until_ready(s), stats

    state, _ = call(state)  # the first call also moves the buffers
    t0 = time.perf_counter()
    for _ in range(repeats):
        state, stats = call(state)
    run_s = time.perf_counter() - t0
    steps = trainer.env_steps_per_iteration() * ppo.chunk_iters * repeats
    return dict(
        setting=setting,
        xla_flags=os.environ.get("XLA_FLAGS", ""),
        device=str(jax.devices()[0].device_kind),
        candidates=k,
        num_envs=ppo.num_envs,
        chunk_iters=ppo.chunk_iters,
        init_s=round(init_s, 1),
        trace_lower_s=round(lower_s, 1),
        compile_s=round(compile_s, 1),
        steps_per_s=round(steps / run_s),
        chunk_s=round(run_s / repeats, 2),
        finite=bool(jax.numpy.isfinite(stats["loss"]).all()),
    )


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--setting", action="append", choices=sorted(SETTINGS), help="default: all")
    ap.add_argument("--repeats", type=int, default=2, help="timed chunk calls after a warm one")
    ap.add_argument("--timeout", type=float, default=240.0, help="seconds per setting")
    ap.add_argument("--tiny", action="store_true", help="the tiny preset (CPU smoke run)")
    ap.add_argument("--child", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        print(json.dumps(child(args.child, args.tiny, args.repeats)), flush=True)
        return 0
    failed = 0
    for setting in args.setting or list(SETTINGS):
        env = dict(os.environ, XLA_FLAGS=_flags_for(setting), MAROESL_XLA_CACHE="off")
        cmd = [sys.executable, __file__, "--child", setting, "--repeats", str(args.repeats)]
        cmd += ["--tiny"] if args.tiny else []
        t0 = time.perf_counter()
        try:
            done = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=args.timeout)
        except subprocess.TimeoutExpired:
            print(json.dumps(dict(setting=setting, error=f"over {args.timeout:.0f} s")), flush=True)
            failed += 1
            continue
        lines = [ln for ln in done.stdout.splitlines() if ln.startswith("{")]
        if done.returncode or not lines:
            tail = (done.stderr or done.stdout).strip().splitlines()[-3:]
            print(json.dumps(dict(setting=setting, error=" | ".join(tail))), flush=True)
            failed += 1
            continue
        row = json.loads(lines[-1])
        row["process_s"] = round(time.perf_counter() - t0, 1)
        print(json.dumps(row), flush=True)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
