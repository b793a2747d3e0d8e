"""`maroesl export RUN_DIR` (a deployable NumPy policy, + ONNX, from a training run) and
`maroesl demo-clips --out DIR` (synthetic Go2 clips with ground truth)."""

from __future__ import annotations

import argparse
import json
import sys


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--size wants WIDTHxHEIGHT, e.g. 320x240, got {text!r}") from None
    return w, h


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "export",
        help="write a deployable policy: NumPy module + weights + deploy.json (+ ONNX)",
        description="Find the saved policy in RUN_DIR (a save_policy folder; in a finished learn / baseline-sds "
        "run, its final policy; else the one policy below it) and write "
        "policy_numpy.py, policy_weights.npz, deploy.json and, when the onnx package is installed, "
        "policy.onnx. Inference needs only numpy.",
    )
    p.add_argument("run_dir", metavar="RUN_DIR", help="training run folder or saved-policy folder")
    p.add_argument("--out", default=None, help="output folder (default: RUN_DIR/export)")
    p.add_argument(
        "--policy",
        default=None,
        metavar="SUBDIR",
        help="which saved policy inside RUN_DIR, when it holds several",
    )
    p.add_argument(
        "--gait",
        default=None,
        help="gait whose defaults set the gait clock and command, when the run did not store its GaitSpec",
    )
    onnx = p.add_mutually_exclusive_group()
    onnx.add_argument("--no-onnx", action="store_true", help="do not write policy.onnx")
    onnx.add_argument("--require-onnx", action="store_true", help="fail when ONNX cannot be written")
    p.set_defaults(handler=_export)

    d = subparsers.add_parser(
        "demo-clips",
        help="render synthetic Go2 clips (trot, pace, bound, pronk) with ground truth",
        description="Render side-view clips of the Go2 playing kinematic reference gaits, each "
        "with a JSON ground truth (gait spec, contacts, swing phases, 2D keypoints).",
    )
    d.add_argument("--out", required=True, help="output directory")
    d.add_argument(
        "--gaits", default="trot,pace,bound,pronk", help="comma-separated gaits (default %(default)s)"
    )
    d.add_argument("--seconds", type=float, default=5.0, help="clip length, s (default %(default)s)")
    d.add_argument("--fps", type=float, default=30.0, help="frames per second (default %(default)s)")
    d.add_argument("--size", type=_size, default=(320, 240), help="WIDTHxHEIGHT (default 320x240)")
    d.add_argument("--pan", action="store_true", help="pan the camera to follow the robot (default: static)")
    d.add_argument(
        "--noise", type=float, default=2.0, help="Gaussian pixel noise, 0-255 units (default %(default)s)"
    )
    d.add_argument("--seed", type=int, default=0, help="seed of the noise and backdrop (default %(default)s)")
    d.set_defaults(handler=run_demo_clips)


def _export(args) -> int:
    from maroesl_jax.evaluation.export import export_run
    from maroesl_jax.fileio import writable_dir

    onnx = "no" if args.no_onnx else "yes" if args.require_onnx else "auto"
    try:
        if args.out:
            writable_dir(args.out)
        res = export_run(args.run_dir, args.out, policy_name=args.policy, onnx=onnx, gait=args.gait)
    except (FileNotFoundError, ValueError, RuntimeError) as e:
        print(f"maroesl export: {e}", file=sys.stderr)
        return 2
    print(
        json.dumps(
            dict(
                directory=res.directory,
                module=res.module,
                weights=res.weights,
                deploy_spec=res.spec,
                onnx=res.onnx,
                onnx_note=res.onnx_note,
            ),
            indent=1,
        )
    )
    return 0


def run_demo_clips(args) -> int:
    from maroesl_jax.evaluation import demo_clips
    from maroesl_jax.gait import canonical_gait
    from maroesl_jax.fileio import writable_dir
    from maroesl_jax.progress import waiting

    try:
        gaits = [canonical_gait(g) for g in args.gaits.split(",") if g.strip()]
        writable_dir(args.out)
        with waiting(
            f"rendering {len(gaits)} demo clip(s) ({', '.join(gaits)}; {args.seconds:g} s at "
            f"{args.fps:g} fps, {args.size[0]}x{args.size[1]}) into {args.out}"
        ):
            out = demo_clips.write_demo_clips(
                args.out,
                gaits=gaits,
                seconds=args.seconds,
                size=args.size,
                seed=args.seed,
                pan=args.pan,
                noise=args.noise,
                fps=args.fps,
            )
    except (ValueError, RuntimeError) as e:
        print(f"maroesl demo-clips: {e}", file=sys.stderr)
        return 2
    for gait, paths in out.items():
        print(f"{gait}: {paths['video']}  (ground truth {paths['truth']})")
    return 0
