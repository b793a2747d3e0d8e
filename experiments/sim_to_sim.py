"""Sim-to-sim check of one policy: MJX (training simulator) vs CPU MuJoCo (full collisions,
strict solver), same protocol, one JSON line on stdout.

    python experiments/sim_to_sim.py runs/trot                 # a run folder: its final policy
    python experiments/sim_to_sim.py runs/trot/export --demo demos/trot.json --figures out/
    python experiments/sim_to_sim.py POLICY --tiny          # CPU smoke test (2 x 2.5 s)

POLICY: a save_policy folder, a run folder (a finished run's final policy, or the one policy in it), an export folder (deploy.json +
policy_weights.npz) or its policy_weights.npz. Protocol (defaults): 10 episodes x 20 s with
the training randomization (friction, masses, COM, gains, motor strength, latency) and
pushes in both simulators; CPU MuJoCo at dt 0.002, 100 solver iterations, elliptic cone, on
the full-collision Go2 (trunk/hip/thigh-floor contact counts as a fall). Reported per
simulator: falls, fall-free episodes, forward speed vs command, gait-match score (contact
pattern vs the GaitSpec), measured gait class, and keypoint DTW to a demo clip's ground truth
when --demo is given. "markdown_row" is a line for benchmarks/RESULTS.md.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time


def _parse(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("policy", metavar="POLICY_DIR_OR_FILE")
    p.add_argument("--gait", default=None, help="gait name (GaitSpec defaults); default: the run's stored GaitSpec")
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--episode-s", type=float, default=20.0)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--sim-dt", type=float, default=0.002, help="CPU MuJoCo timestep")
    p.add_argument("--iterations", type=int, default=100, help="CPU MuJoCo solver iterations")
    p.add_argument("--no-randomize", action="store_true", help="nominal physics in both simulators")
    p.add_argument("--no-pushes", action="store_true")
    p.add_argument("--no-noise", action="store_true", help="no observation noise")
    p.add_argument("--demo", default=None, help="demo clip ground truth (.json next to the clip): adds keypoint DTW")
    p.add_argument("--figures", default=None, metavar="DIR", help="write contact-pattern and thigh-joint PNGs")
    p.add_argument("--skip-mjx", action="store_true", help="CPU MuJoCo only")
    p.add_argument("--tiny", action="store_true", help="2 episodes x 2.5 s (CPU smoke test)")
    return p.parse_args(argv)


def _env_params_from_deploy(spec: dict):
    from maroesl_jax.env.params import EnvParams

    ctl = spec["control"]
    return EnvParams(ctrl_dt=ctl["ctrl_dt"], sim_dt=ctl["pd_dt"], kp=ctl["kp"], kd=ctl["kd"],
                     action_scale=ctl["action_scale"], action_clip=ctl["action_clip"],
                     torque_limits=tuple(ctl["torque_limits"]), gait_hz=spec["gait_clock"]["hz"])


def main(argv=None) -> int:
    args = _parse(argv)
    from maroesl_jax.compile_cache import enable_compilation_cache
    enable_compilation_cache()  # rebuilt programs load from disk instead of compiling again
    import jax
    import numpy as np

    from maroesl_jax.evaluation import sim2sim as S
    from maroesl_jax.gait import GaitSpec

    if args.tiny:
        args.episodes, args.episode_s = 2, 2.5
    try:
        policy, policy_fn, info = S.load_policy_any(args.policy)
    except (FileNotFoundError, ValueError) as e:
        print(f"sim_to_sim: {e}", file=sys.stderr)
        return 2
    if info["kind"] == "export":
        env_params = _env_params_from_deploy(info["deploy_spec"])
        stored = info["deploy_spec"].get("gait_spec")
        spec = GaitSpec.from_dict(stored) if stored else None
    else:
        env_params, spec = info["env_params"], info["gait_spec"]
    if args.gait:
        spec = GaitSpec.for_gait_like(args.gait, spec)
    if spec is None:
        print("sim_to_sim: no GaitSpec stored with the policy; pass --gait NAME for the gait-match score",
              file=sys.stderr)
    cfg = S.Sim2SimConfig(n_episodes=args.episodes, episode_s=args.episode_s, seed=args.seed, sim_dt=args.sim_dt,
                          iterations=args.iterations, randomize=not args.no_randomize, pushes=not args.no_pushes,
                          obs_noise=not args.no_noise)
    truth = None
    if args.demo:
        with open(args.demo) as f:
            truth = json.load(f)

    results: dict = dict(policy=os.path.abspath(args.policy), gait=spec.name if spec else None,
                         protocol=dataclasses.asdict(cfg), env_params=dict(kp=env_params.kp, kd=env_params.kd,
                         action_scale=env_params.action_scale, ctrl_dt=env_params.ctrl_dt, train_sim_dt=env_params.sim_dt),
                         device=str(jax.devices()[0]))
    rollouts = {}
    runs = [] if args.skip_mjx else ["mjx"]
    runs.append("cpu_mujoco")
    for sim in runs:
        t0 = time.perf_counter()
        if sim == "mjx":
            rep, arr = S.run_mjx(policy, env_params, spec, cfg, jax.random.PRNGKey(args.seed))
        else:
            rep, arr = S.run_cpu(policy_fn, env_params, spec, cfg)
        if truth is not None:
            rep.dtw_to_demo = S.demo_dtw(arr, truth, warmup_s=cfg.warmup_s)
        out = rep.to_dict()
        out["wall_s"] = round(time.perf_counter() - t0, 2)
        results[sim] = out
        rollouts[sim] = arr

    if "mjx" in results:
        a, b = results["mjx"], results["cpu_mujoco"]
        results["comparison"] = dict(
            falls=[a["falls"], b["falls"]], fall_free_episodes=[a["fall_free_episodes"], b["fall_free_episodes"]],
            gait_score=[a["gait_score"], b["gait_score"]],
            forward_speed=[a["mean_forward_speed"], b["mean_forward_speed"]],
            speed_ratio_cpu_over_mjx=(b["mean_forward_speed"] / a["mean_forward_speed"]
                                      if abs(a["mean_forward_speed"]) > 1e-6 else None),
            dtw_to_demo=[a["dtw_to_demo"], b["dtw_to_demo"]])
        f = lambda v, p=2: "n/a" if v is None else f"{v:.{p}f}"  # noqa: E731
        results["markdown_row"] = (
            f"| {results['gait'] or '?'} | {a['falls']} / {b['falls']} | {f(a['gait_score'])} / {f(b['gait_score'])} | "
            f"{f(a['mean_forward_speed'])} / {f(b['mean_forward_speed'])} (cmd {f(a['commanded_speed'])}) | "
            f"{f(a['dtw_to_demo'], 3)} / {f(b['dtw_to_demo'], 3)} |")
        results["markdown_header"] = (f"| skill | falls per {a['episodes']} x {a['episode_s']:g} s (MJX / CPU) | "
                                      "gait match (MJX / CPU) | speed m/s (MJX / CPU) | DTW to demo (MJX / CPU) |")

    if args.figures:
        from maroesl_jax.evaluation.plots import plot_dtw_bars, write_rollout_figures

        figs = {}
        for sim, arr in rollouts.items():
            k = S.stable_slot(arr)
            figs[sim] = write_rollout_figures(args.figures, sim, arr.qpos[:, k], arr.contacts[:, k],
                                              arr.terminated[:, k], arr.dt, warmup_s=cfg.warmup_s)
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
