"""Does the hand-off std alone make an IQL policy fall? Falls of one IQL warm start in the training
env (randomization and pushes on), acting with its mean action, with the std IQL fit, and with
that std capped, as PPO's first fine-tune iterations would act.

    python experiments/handoff_noise.py RUN/phase2/round0/warm/CANDIDATE --envs 64 --seconds 20 --caps 0.3 0.15

The warm start's metadata names its task (gait_spec); `--gait` overrides it. The env is the
training env of the `learn` run that holds the warm start (its config's `env` overrides, from the
nearest run.json above it), else the default one. Prints one line per setting, then one JSON line
with all of them.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import jax


def _run_env_overrides(warm_start: Path) -> tuple[dict, Path | None]:
    """The `env` overrides of the learn run whose directory holds this warm start ({} and None
    when it is not inside one)."""
    for d in [warm_start, *warm_start.resolve().parents]:
        if (d / "run.json").exists():
            return dict(
                json.loads((d / "run.json").read_text()).get("config", {}).get("env") or {}
            ), d / "run.json"
    return {}, None


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument(
        "warm_start", help="a warm-start directory (learn's phase2/roundN/warm/ID, or an experiment's)"
    )
    ap.add_argument("--envs", type=int, default=64, help="parallel episodes per setting")
    ap.add_argument("--seconds", type=float, default=20.0, help="episode length")
    ap.add_argument("--caps", type=float, nargs="*", default=[0.3, 0.15], help="std caps to try")
    ap.add_argument("--gait", default=None, help="task gait, when the metadata has no gait_spec")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)

    from maroesl_jax.env import go2
    from maroesl_jax.env.params import make_params
    from maroesl_jax.gait import GaitSpec
    from maroesl_jax.iql import load_warm_start, policy_std, with_max_std
    from maroesl_jax.evaluation.final_eval import evaluate

    warm, meta = load_warm_start(args.warm_start)
    if args.gait:
        spec = GaitSpec.for_gait(args.gait)
    elif meta.get("gait_spec"):
        spec = GaitSpec.from_dict(meta["gait_spec"])
    else:
        print(f"{args.warm_start}: its metadata names no gait_spec; pass --gait", file=sys.stderr)
        return 2
    overrides, run_json = _run_env_overrides(Path(args.warm_start))
    env, task = go2.make_env(make_params(overrides)), go2.task_from_gait(spec)  # randomization + pushes on
    settings = [("mean action", warm, True), ("std as IQL fit it", warm, False)]
    settings += [(f"std capped at {c:g}", with_max_std(warm, c), False) for c in args.caps]
    out = dict(
        warm_start=args.warm_start,
        gait=spec.name,
        envs=args.envs,
        episode_s=args.seconds,
        env_overrides=overrides,
        env_from=str(run_json) if run_json else "default training env",
        iql_std=[round(float(x), 3) for x in policy_std(warm.policy)],
        device=str(jax.devices()[0].device_kind),
    )
    for label, w, deterministic in settings:
        t0 = time.perf_counter()
        r = evaluate(
            w.policy,
            env,
            jax.random.PRNGKey(args.seed),
            gait_spec=spec,
            task=task,
            n_episodes=args.envs,
            episode_s=args.seconds,
            deterministic=deterministic,
        )
        out[label] = dict(
            falls=r.falls,
            episodes=r.episodes,
            fall_free_episodes=r.fall_free_episodes,
            forward_speed=round(float(r.mean_forward_speed), 3),
            mean_std=round(float(policy_std(w.policy).mean()), 3),
            wall_s=round(time.perf_counter() - t0, 1),
        )
        print(label, out[label], flush=True)
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
