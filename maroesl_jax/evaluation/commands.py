"""`maroesl export RUN_DIR`: write a deployable NumPy policy (+ ONNX) from a training run."""

from __future__ import annotations

import json
import sys


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "export", help="write a deployable policy: NumPy module + weights + deploy.json (+ ONNX)",
        description="Find the saved policy in RUN_DIR (a save_policy folder; in a finished learn / baseline-sds "
                    "run, its final policy; else the one policy below it) and write "
                    "policy_numpy.py, policy_weights.npz, deploy.json and, when the onnx package is installed, "
                    "policy.onnx. Inference needs only numpy.")
    p.add_argument("run_dir", metavar="RUN_DIR", help="training run folder or saved-policy folder")
    p.add_argument("--out", default=None, help="output folder (default: RUN_DIR/export)")
    p.add_argument("--policy", default=None, metavar="SUBDIR",
                   help="which saved policy inside RUN_DIR, when it holds several")
    p.add_argument("--gait", default=None, help="gait whose defaults set the gait clock and command, when the "
                                                "run did not store its GaitSpec")
    onnx = p.add_mutually_exclusive_group()
    onnx.add_argument("--no-onnx", action="store_true", help="do not write policy.onnx")
    onnx.add_argument("--require-onnx", action="store_true", help="fail when ONNX cannot be written")
    p.set_defaults(handler=_export)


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
    print(json.dumps(dict(directory=res.directory, module=res.module, weights=res.weights, deploy_spec=res.spec,
                          onnx=res.onnx, onnx_note=res.onnx_note), indent=1))
    return 0
