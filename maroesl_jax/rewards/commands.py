"""`maroesl` subcommands of the reward package: check-reward, reward-doc, reward-template."""

from __future__ import annotations

import argparse
import sys


def _read_source(path: str) -> str:
    if path == "-":
        return sys.stdin.read()
    with open(path, encoding="utf-8") as f:
        return f.read()


def check_reward(args: argparse.Namespace) -> int:
    from maroesl_jax.progress import waiting
    from maroesl_jax.rewards.compiler import RewardCompileError, compile_reward

    try:
        source = _read_source(args.file)
    except OSError as e:
        print(f"cannot read reward file {args.file!r}: {e.strerror or e}", file=sys.stderr)
        return 2
    try:
        with waiting("checking the reward: validating its code, then a first run in a sandboxed worker"):
            fn = compile_reward(source, timeout_s=args.timeout)
    except RewardCompileError as e:
        print(str(e), file=sys.stderr)
        return 1
    print(f"reward OK ({fn.name}): {len(fn.component_names)} components")
    for name in fn.component_names:
        print(f"  {name}")
    if args.gait:
        return _print_reference_check(fn, args.gait)
    return 0


def _print_reference_check(fn, gait: str) -> int:
    """Score the reward on kinematic reference gaits; exit 1 when another motion beats the target."""
    from maroesl_jax.rewards.reference_rewards import reference_returns
    from maroesl_jax.gait import GaitSpec
    from maroesl_jax.progress import waiting

    try:
        spec = GaitSpec.for_gait(gait)
    except ValueError as e:
        print(str(e), file=sys.stderr)
        return 2
    try:
        with waiting(
            f"scoring the reward on kinematic reference gaits and standing still ({spec.name} clock "
            f"{spec.stride_hz:g} Hz; compiling first)"
        ):
            returns = reference_returns(fn, spec)
    except Exception as e:  # noqa: BLE001 - the reward compiled but fails on these states
        print(f"the reward fails on kinematic reference states: {type(e).__name__}: {e}", file=sys.stderr)
        return 1
    print(
        f"reward per second on kinematic references ({spec.name} clock {spec.stride_hz:g} Hz, "
        f"command {spec.forward_speed:g} m/s):"
    )
    for name, value in sorted(returns.items(), key=lambda kv: -kv[1]):
        print(f"  {name:6s} {value:8.3f}{'  <- target' if name == spec.name else ''}")
    best = max(returns, key=returns.get)
    if best != spec.name:
        print(f"warning: this reward prefers {best!r} to the {spec.name} it should teach", file=sys.stderr)
        return 1
    return 0


def reward_doc(args: argparse.Namespace) -> int:
    from maroesl_jax.rewards.compiler import reward_prompt_doc

    print(reward_prompt_doc())
    return 0


def reward_template(args: argparse.Namespace) -> int:
    from maroesl_jax.gait import GaitSpec
    from maroesl_jax.rewards.templates import reward_source

    overrides = {
        k: v
        for k, v in (("stride_hz", args.stride_hz), ("duty", args.duty), ("forward_speed", args.speed))
        if v is not None
    }
    try:
        spec = GaitSpec.for_gait(args.gait, **overrides)
    except ValueError as e:
        print(str(e), file=sys.stderr)
        return 2
    sys.stdout.write(reward_source(spec))
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "check-reward",
        help="compile a reward source file and list its components",
        description="Compile one reward source (the format a VLM writes) through the sandboxed "
        "compiler. Prints the component names and exits 0, or prints why the "
        "source was rejected and exits 1.",
    )
    p.add_argument(
        "file", help="reward source file, or - for stdin (a model reply with a ``` block works too)"
    )
    p.add_argument(
        "--timeout", type=float, default=None, help="wall-clock limit of the sandboxed check, seconds"
    )
    p.add_argument(
        "--gait",
        default=None,
        help="also score the reward on kinematic reference gaits (trot, pace, "
        "bound, pronk, walk) and standing still; exit 1 if GAIT is not the one it prefers",
    )
    p.set_defaults(handler=check_reward)

    p = subparsers.add_parser(
        "reward-doc", help="print the reward format and RewardState documentation shown to a VLM"
    )
    p.set_defaults(handler=reward_doc)

    p = subparsers.add_parser("reward-template", help="print the built-in reward source for a gait")
    p.add_argument("gait", help="trot, pace, bound, pronk or walk (aliases like hop work)")
    p.add_argument("--stride-hz", type=float, default=None)
    p.add_argument("--duty", type=float, default=None)
    p.add_argument("--speed", type=float, default=None, help="forward speed, m/s")
    p.set_defaults(handler=reward_template)
