"""Sim-to-sim check of one policy: MJX (training simulator) vs CPU MuJoCo (full collisions,
strict solver), same protocol, one JSON line on stdout.

    python experiments/sim_to_sim.py runs/trot                 # a run folder: its final policy
    python experiments/sim_to_sim.py runs/trot/export --demo demos/trot.json --figures out/
    python experiments/sim_to_sim.py POLICY --tiny          # CPU smoke test (2 x 2.5 s)
    python experiments/sim_to_sim.py POLICY --model ours,menagerie   # also on MuJoCo Menagerie's Go2
    python experiments/sim_to_sim.py POLICY --model menagerie --ablate no_frictionloss --skip-mjx

POLICY: a save_policy folder, a run folder (a finished run's final policy, or the one policy in
it), an export folder (deploy.json + policy_weights.npz) or its policy_weights.npz. Protocol
(defaults): 10 episodes x 20 s with
the training randomization (friction, masses, COM, gains, motor strength, latency) and
pushes in both simulators; CPU MuJoCo at dt 0.002, 100 solver iterations, elliptic cone, on
the full-collision Go2 (trunk/hip/thigh-floor contact counts as a fall). Reported per
simulator: falls, fall-free episodes, forward speed vs command, gait-match score (contact
pattern vs the GaitSpec), measured gait class, and keypoint DTW to a demo clip's ground truth
when --demo is given. "markdown_row" is a line for benchmarks/RESULTS.md.

--model picks the CPU models: "ours" (env/go2_model.py, key cpu_mujoco) and/or "menagerie"
(MuJoCo Menagerie's Go2, a model we did not write, key cpu_mujoco_menagerie): read from
--target-model PATH, else $MAROESL_MENAGERIE_GO2, else ../shared/reference/menagerie_go2/
beside the repo. Same loop, PD law and randomization; joints, motors and feet by name.
--ablate applies evaluation.cpu_models.ABLATIONS to the Menagerie model (one difference at a time).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time


SIM_NAMES = {"mjx": "MJX", "cpu_mujoco": "CPU", "cpu_mujoco_menagerie": "CPU Menagerie"}


def _parse(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("policy", metavar="POLICY_DIR_OR_FILE")
    p.add_argument(
        "--gait", default=None, help="gait name (GaitSpec defaults); default: the run's stored GaitSpec"
    )
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--episode-s", type=float, default=20.0)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--sim-dt", type=float, default=0.002, help="CPU MuJoCo timestep")
    p.add_argument("--iterations", type=int, default=100, help="CPU MuJoCo solver iterations")
    p.add_argument("--no-randomize", action="store_true", help="nominal physics in both simulators")
    p.add_argument("--no-pushes", action="store_true")
    p.add_argument("--no-noise", action="store_true", help="no observation noise")
    p.add_argument(
        "--demo", default=None, help="demo clip ground truth (.json next to the clip): adds keypoint DTW"
    )
    p.add_argument(
        "--figures", default=None, metavar="DIR", help="write contact-pattern and thigh-joint PNGs"
    )
    p.add_argument("--skip-mjx", action="store_true", help="CPU MuJoCo only")
    p.add_argument("--tiny", action="store_true", help="2 episodes x 2.5 s (CPU smoke test)")
    p.add_argument(
        "--model", default="ours", help="CPU models, comma-separated: ours, menagerie (default: ours)"
    )
    p.add_argument(
        "--target-model",
        default=None,
        metavar="PATH",
        help="the Menagerie Go2 MJCF (or its folder) to use; implies --model ...,menagerie",
    )
    p.add_argument(
        "--ablate", default="", help="comma-separated cpu_models.ABLATIONS for the Menagerie model"
    )
    p.add_argument(
        "--workers",
        type=int,
        default=None,
        help="processes the CPU episodes are spread over (default: one per core for 20 simulated seconds "
        "or more, else 1; the result does not depend on it)",
    )
    return p.parse_args(argv)


def _workers(args) -> int:
    from maroesl_jax.evaluation import sim2sim as S

    if args.workers is not None:
        return max(1, args.workers)  # run_cpu_rollout uses at most one per episode
    return S.auto_workers(args.episodes, args.episode_s, S.usable_cores())


def main(argv=None) -> int:
    args = _parse(argv)
    from maroesl_jax.compile_cache import enable_compilation_cache

    enable_compilation_cache()  # rebuilt programs load from disk instead of compiling again
    import jax
    import numpy as np

    from maroesl_jax.evaluation import sim2sim as S
    from maroesl_jax.gait import GaitSpec

    from maroesl_jax.evaluation import cpu_models

    if args.tiny:
        args.episodes, args.episode_s = 2, 2.5
    models = [m for m in args.model.split(",") if m]
    if args.target_model and "menagerie" not in models:
        models.append("menagerie")
    unknown = sorted(set(models) - set(S.CPU_MODELS))
    ablate = tuple(a for a in args.ablate.split(",") if a)
    if unknown or not models:
        print(f"sim_to_sim: --model takes {', '.join(S.CPU_MODELS)}, got {args.model!r}", file=sys.stderr)
        return 2
    if "menagerie" in models:
        try:
            model_path = cpu_models.menagerie_path(args.target_model)
            cpu_models.menagerie_plant(
                model_path, ablate=ablate
            )  # refuse a bad model or ablation before MJX runs
        except (FileNotFoundError, ValueError) as e:
            print(f"sim_to_sim: {e}", file=sys.stderr)
            return 2
    elif ablate:
        print("sim_to_sim: --ablate applies to --model menagerie", file=sys.stderr)
        return 2
    try:
        policy, policy_fn, info = S.load_policy_any(args.policy)
    except (FileNotFoundError, ValueError) as e:
        print(f"sim_to_sim: {e}", file=sys.stderr)
        return 2
    env_params, spec = S.policy_setting(info)
    if args.gait:
        spec = GaitSpec.for_gait_like(args.gait, spec)
    if spec is None:
        print(
            "sim_to_sim: no GaitSpec stored with the policy; pass --gait NAME for the gait-match score",
            file=sys.stderr,
        )
    cfg = S.Sim2SimConfig(
        n_episodes=args.episodes,
        episode_s=args.episode_s,
        seed=args.seed,
        sim_dt=args.sim_dt,
        iterations=args.iterations,
        randomize=not args.no_randomize,
        pushes=not args.no_pushes,
        obs_noise=not args.no_noise,
        workers=_workers(args),
    )
    truth = None
    if args.demo:
        with open(args.demo) as f:
            truth = json.load(f)

    results: dict = dict(
        policy=os.path.abspath(args.policy),
        gait=spec.name if spec else None,
        protocol={k: v for k, v in dataclasses.asdict(cfg).items() if k != "workers"},  # host, not protocol
        env_params=dict(
            kp=env_params.kp,
            kd=env_params.kd,
            action_scale=env_params.action_scale,
            ctrl_dt=env_params.ctrl_dt,
            train_sim_dt=env_params.sim_dt,
        ),
        device=str(jax.devices()[0]),
    )
    rollouts = {}
    cpu_cfgs = {S.cpu_result_key("ours"): cfg} if "ours" in models else {}
    if "menagerie" in models:
        cpu_cfgs["cpu_mujoco_menagerie"] = dataclasses.replace(
            cfg, model="menagerie", model_path=model_path, ablate=ablate
        )
        results["menagerie_model"] = model_path
    runs = ([] if args.skip_mjx else ["mjx"]) + list(cpu_cfgs)
    for sim in runs:
        t0 = time.perf_counter()
        if sim == "mjx":
            rep, arr = S.run_mjx(policy, env_params, spec, cfg, jax.random.PRNGKey(args.seed))
        else:
            rep, arr = S.run_cpu(policy_fn, env_params, spec, cpu_cfgs[sim])
        if truth is not None:
            rep.dtw_to_demo = S.demo_dtw(arr, truth, warmup_s=cfg.warmup_s)
        out = rep.to_dict()
        out["wall_s"] = round(time.perf_counter() - t0, 2)
        results[sim] = out
        rollouts[sim] = arr

    if len(runs) > 1:
        rs = [results[sim] for sim in runs]
        col = lambda k: [r[k] for r in rs]  # noqa: E731
        mjx_v = results["mjx"]["mean_forward_speed"] if "mjx" in results else None
        results["comparison"] = dict(
            simulators=runs,
            falls=col("falls"),
            fall_free_episodes=col("fall_free_episodes"),
            gait_score=col("gait_score"),
            gait_class=col("majority_class"),
            forward_speed=col("mean_forward_speed"),
            speed_ratio_over_mjx=(
                [r["mean_forward_speed"] / mjx_v for r in rs[1:]]
                if mjx_v is not None and abs(mjx_v) > 1e-6
                else None
            ),
            dtw_to_demo=col("dtw_to_demo"),
        )
        f = lambda v, p=2: "n/a" if v is None else f"{v:.{p}f}"  # noqa: E731
        j = lambda vals: " / ".join(vals)  # noqa: E731
        names = j(SIM_NAMES.get(sim, sim) for sim in runs)
        results["markdown_row"] = (
            f"| {results['gait'] or '?'} | {j(str(r['falls']) for r in rs)} | "
            f"{j(str(r['majority_class']) for r in rs)} | "
            f"{j(f(r['gait_score']) for r in rs)} | {j(f(r['mean_forward_speed']) for r in rs)} "
            f"(cmd {f(rs[0]['commanded_speed'])}) | {j(f(r['dtw_to_demo'], 3) for r in rs)} |"
        )
        results["markdown_header"] = (
            f"| skill | falls per {rs[0]['episodes']} x {rs[0]['episode_s']:g} s ({names}) | "
            f"gait class ({names}) | gait match ({names}) | speed m/s ({names}) | "
            f"DTW to demo ({names}) |"
        )

    if args.figures:
        from maroesl_jax.evaluation.plots import plot_dtw_bars, write_rollout_figures

        figs = {}
        for sim, arr in rollouts.items():
            k = S.stable_slot(arr)
            figs[sim] = write_rollout_figures(
                args.figures,
                sim,
                arr.qpos[:, k],
                arr.contacts[:, k],
                arr.terminated[:, k],
                arr.dt,
                warmup_s=cfg.warmup_s,
            )
        if truth is not None:
            name = spec.name if spec else "skill"
            path = os.path.join(args.figures, "dtw_to_demo.png")
            plot_dtw_bars({sim: {name: results[sim]["dtw_to_demo"]} for sim in rollouts}, path)
            figs["dtw"] = path
        results["figures"] = figs

    print(json.dumps(results, default=lambda o: o.tolist() if isinstance(o, np.ndarray) else str(o)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
