"""What `learn`'s final evaluation costs, program by program, with cold compiles.

    python benchmarks/final_eval_cost.py POLICY_DIR [--episodes 10 --episode-s 20 --steps 400]

Times the first call (compile + run) and a second call (run only) of the MJX evaluation
(episodes x episode_s) and of the separate 1-env rollout that the final evaluation drew its
plots and video from until session 8 (it now slices the evaluation's first episode), then the
CPU MuJoCo sim-to-sim check. Run it without the persistent compilation cache (no
MAROESL_XLA_CACHE is set up here), so the first calls compile. Prints one JSON line.
"""

from __future__ import annotations

import argparse
import json
import time

import jax


def _timed(fn):
    t0 = time.perf_counter()
    out = jax.block_until_ready(fn())
    return out, time.perf_counter() - t0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("policy", help="a save_policy directory (e.g. a run's phase1/round0/policies/<id>)")
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument("--episode-s", type=float, default=20.0)
    ap.add_argument("--steps", type=int, default=400, help="length of the separate rollout (session 7: 400)")
    ap.add_argument("--tiny", action="store_true", help="CPU smoke test: 2 episodes x 1 s, a 20-step rollout")
    args = ap.parse_args(argv)
    if args.tiny:
        args.episodes, args.episode_s, args.steps = 2, 1.0, 20

    from maroesl_jax.env import go2
    from maroesl_jax.env.params import nominal_dynamics
    from maroesl_jax.evaluation import sim2sim as S
    from maroesl_jax.evaluation.final_eval import evaluate
    from maroesl_jax.ppo import rollout

    policy, policy_fn, info = S.load_policy_any(args.policy)
    params, spec = info["env_params"], info["gait_spec"]
    env = go2.make_env(nominal_dynamics(params))
    task = go2.task_from_gait(spec)
    key = jax.random.PRNGKey(0)
    out = dict(
        policy=args.policy,
        device=str(jax.devices()[0].device_kind),
        episodes=args.episodes,
        episode_s=args.episode_s,
        rollout_steps=args.steps,
    )

    def run_eval():
        return evaluate(
            policy,
            env,
            key,
            gait_spec=spec,
            task=task,
            n_episodes=args.episodes,
            episode_s=args.episode_s,
            return_trajectory=True,
        )[1].done

    def run_rollout():
        return rollout(policy, env, 1, args.steps, key, task=task).done

    for name, fn in (("evaluate", run_eval), ("rollout_1env", run_rollout)):
        _, first = _timed(fn)
        _, second = _timed(fn)
        out[f"{name}_first_s"], out[f"{name}_second_s"] = round(first, 2), round(second, 2)
        out[f"{name}_compile_s"] = round(first - second, 2)
    cfg = S.Sim2SimConfig(n_episodes=args.episodes, episode_s=args.episode_s)
    t0 = time.perf_counter()
    rep, _ = S.run_cpu(policy_fn, params, spec, cfg)
    out["sim2sim_cpu_s"] = round(time.perf_counter() - t0, 2)
    out["sim2sim_falls"] = rep.falls
    print(json.dumps(out), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
