"""CLI: `maroesl learn`, `maroesl baseline-sds`, `maroesl eval`, `maroesl report`."""

from __future__ import annotations

import json
import os
import sys


def _add_common(p) -> None:
    p.add_argument("video", help="input video (mp4, avi, mov, ...)")
    p.add_argument("--out", required=True, help="run directory; rerunning on it resumes the run")
    p.add_argument(
        "--gait",
        default=None,
        help="gait hint (trot, pace, bound, pronk, walk): overrides the class "
        "read from the video, keeps its measured frequency",
    )
    p.add_argument("--task", default="", help="words for the designer, e.g. 'trot forward at 0.6 m/s'")
    p.add_argument("--designer", choices=("offline", "vlm"), default=None)
    p.add_argument("--judge", choices=("offline", "vlm"), default=None)
    p.add_argument("--vlm-config", default=None, help="VLMConfig JSON (see docs/vlm.md)")
    p.add_argument(
        "--preset",
        choices=("default", "tiny"),
        default="default",
        help="default: one GPU; tiny: the whole pipeline on a CPU in minutes (does not walk)",
    )
    p.add_argument(
        "--config", default=None, help='JSON file of overrides, e.g. {"phase1": {"num_envs": 1024}}'
    )
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="SECTION.FIELD=VALUE",
        help="override one setting, e.g. --set phase1.num_iterations=300 (repeatable)",
    )
    p.add_argument("--seed", type=int, default=None)


def register(sub) -> None:
    p = sub.add_parser("learn", help="learn a Go2 skill from a video (MA-ROESL, three phases)")
    _add_common(p)
    p.set_defaults(handler=lambda a: _run(a, "learn"))
    p = sub.add_parser("baseline-sds", help="SDS-style baseline: every candidate trained online with PPO")
    _add_common(p)
    p.set_defaults(handler=lambda a: _run(a, "sds"))
    p = sub.add_parser("eval", help="evaluate a saved policy in MJX (falls, speed, gait)")
    p.add_argument(
        "policy",
        help="a policy directory (policy.json + params/), or a learn / baseline-sds run "
        "directory (its final policy)",
    )
    p.add_argument(
        "--gait", default=None, help="gait to compare with (default: the one stored with the policy)"
    )
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--episode-s", type=float, default=20.0)
    p.set_defaults(handler=_eval)
    p = sub.add_parser(
        "report",
        help="(re)write RUN_DIR/report.html from what the run directory holds",
        description="Write RUN_DIR/report.html, one self-contained page (images and video inlined), "
        "from what a learn or baseline-sds run directory holds; a run in progress gets "
        "the part done so far. Prints the page's path.",
    )
    p.add_argument("run_dir", metavar="RUN_DIR", help="a learn or baseline-sds --out directory")
    p.set_defaults(handler=_report)


def _config_from_args(args):
    """The run's config: preset, config file and --set overrides (--seed as one more), designer, judge."""
    from maroesl_jax.pipeline.config import resolve_config

    sets = list(args.set)
    if args.seed is not None:
        sets.append(f"seed={args.seed}")
    return resolve_config(
        args.preset,
        args.config,
        sets,
        designer=args.designer,
        judge=args.judge,
        vlm_config=args.vlm_config,
    )


def _runtime_error(e: RuntimeError, out: str) -> int:
    """Says what failed (an accelerator out of memory gets its fixes) and where the finished work is; 1."""
    if _out_of_memory(e):
        first = str(e).strip().splitlines()[0][:300]
        print(f"error: the accelerator ran out of memory ({first})", file=sys.stderr)
        print(
            f"{_kept(out)}. Use fewer envs per candidate with a new --out, e.g. "
            "--set phase1.num_envs=1024 --set finetune.num_envs=2048 (IQL: iql.batch_size), or spread "
            "the candidates over several GPUs with --set phase1.devices=N; other programs holding the "
            "GPU's memory also cause this (XLA_PYTHON_CLIENT_MEM_FRACTION)",
            file=sys.stderr,
        )
        return 1
    print(f"error: {e}", file=sys.stderr)
    print(f"{_kept(out)}; if the settings changed, use a new --out", file=sys.stderr)
    return 1


def _print_run_summary(summary: dict) -> None:
    """The finished run's headline numbers as one JSON line on stdout, and where its report is."""
    final = summary["final"]
    gait = (final.get("gait") or {}).get("majority_class")
    print(
        json.dumps(
            dict(
                run_dir=summary["run_dir"],
                policy=summary["policy"],
                gait=gait,
                falls=final["falls"],
                episodes=final["episodes"],
                forward_speed=final["mean_forward_speed"],
                gait_score=final.get("gait_score"),
                sim2sim_falls=(summary.get("sim2sim") or {}).get("falls"),
                sim2sim_menagerie_falls=(summary.get("sim2sim_menagerie") or {}).get("falls"),
                stage_minutes={k: round(v / 60, 3) for k, v in summary["stage_times"].items()},
            )
        )
    )
    print(f"report: {summary['run_dir']}/report.html", file=sys.stderr)


def _run(args, mode: str) -> int:
    print(f"[{'maroesl' if mode == 'learn' else 'sds'}] loading JAX and MuJoCo", file=sys.stderr, flush=True)
    from maroesl_jax.pipeline.learn import PipelineError, baseline_sds, learn
    from maroesl_jax.pipeline.rundir import RunDirError
    from maroesl_jax.design.vlm_client import VLMError
    from maroesl_jax.video.io import VideoError

    try:
        cfg = _config_from_args(args)
        fn = learn if mode == "learn" else baseline_sds
        summary = fn(args.video, args.out, cfg, gait_hint=args.gait, task_hint=args.task)
    except VideoError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except RunDirError as e:  # the run dir was refused (other arguments): the message says what to do
        print(f"error: {e}", file=sys.stderr)
        return 1
    except PipelineError as e:
        print(f"error: {e}", file=sys.stderr)
        print(_kept(args.out), file=sys.stderr)
        return 1
    except VLMError as e:
        print(f"error: the VLM could not be used: {e}", file=sys.stderr)
        print(
            "check the VLM settings (docs/vlm.md, `maroesl vlm-check`), or use --designer offline --judge offline; "
            + _kept(args.out),
            file=sys.stderr,
        )
        return 1
    except ValueError as e:  # configuration
        print(f"error: {e}", file=sys.stderr)
        return 2
    except OSError as e:
        hint = " (disk full: free space, then rerun the same command to resume)" if e.errno == 28 else ""
        print(f"error: {e}{hint}", file=sys.stderr)
        return 1
    except RuntimeError as e:  # XLA's out-of-memory, or a checkpoint that does not fit the current setup
        return _runtime_error(e, args.out)
    _print_run_summary(summary)
    return 0


def _kept(out: str) -> str:
    """Where the finished work is, for the error paths (a run that failed before its dir was made has none)."""
    if os.path.exists(os.path.join(out, "run.json")):
        return f"what finished is kept in {out} (rerun the same command to resume)"
    return f"nothing was written to {out}"


def _out_of_memory(e: BaseException) -> bool:
    text = str(e)
    lower = text.lower()
    return "RESOURCE_EXHAUSTED" in text or "out of memory" in lower or "out_of_memory" in lower


def _eval(args) -> int:
    print("[eval] loading JAX, MuJoCo and the policy", file=sys.stderr, flush=True)
    import jax

    from maroesl_jax.env import go2
    from maroesl_jax.env.params import EnvParams, make_params, nominal_dynamics
    from maroesl_jax.gait import GaitSpec
    from maroesl_jax.evaluation.final_eval import evaluate
    from maroesl_jax.ppo import load_policy
    from maroesl_jax.progress import waiting

    from maroesl_jax.evaluation.export import find_policy_dir

    try:
        policy_dir = find_policy_dir(args.policy)
        policy, meta = load_policy(policy_dir)
    except (FileNotFoundError, ValueError, RuntimeError) as e:
        print(f"error: could not load a policy from {args.policy}: {e}", file=sys.stderr)
        return 2
    spec = GaitSpec.from_dict(meta["gait_spec"]) if "gait_spec" in meta else None
    if args.gait:
        try:
            spec = GaitSpec.for_gait_like(args.gait, spec)
        except ValueError as e:
            print(f"error: --gait: {e}", file=sys.stderr)
            return 2
    spec = spec or GaitSpec.for_gait("trot")
    params = (
        make_params(
            {k: v for k, v in meta.get("env_params", {}).items() if k not in ("randomization", "obs_noise")}
        )
        if meta.get("env_params")
        else EnvParams()
    )
    env = go2.make_env(nominal_dynamics(params))
    with waiting(f"[eval] {args.episodes} x {args.episode_s:g} s in MJX (compiling the rollout first)"):
        report = evaluate(
            policy,
            env,
            jax.random.PRNGKey(0),
            gait_spec=spec,
            task=go2.task_from_gait(spec),
            n_episodes=args.episodes,
            episode_s=args.episode_s,
        )
    out = dict(policy=policy_dir, gait_compared=spec.name, **report.to_dict())
    out.pop("gait_per_episode", None)
    print(json.dumps(out))
    return 0


def _report(args) -> int:
    from pathlib import Path

    from maroesl_jax.pipeline.report import write_report

    if not (Path(args.run_dir) / "run.json").exists():
        print(f"error: {args.run_dir} is not a run directory (no run.json)", file=sys.stderr)
        return 2
    print(write_report(args.run_dir))
    return 0
