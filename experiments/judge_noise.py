"""The judge's seed noise: the two policies that `learn`'s final pick compared (the fine-tune and the
best phase-1 policy), each judged again with N rollout seeds, so that a difference between two
policies can be told from the noise of judging one.

    python experiments/judge_noise.py runs/learn_bound --seeds 3   # GPU, after `gpu_pending.sh learn-bound`
    python experiments/judge_noise.py /tmp/tiny_run --seeds 2      # CPU, a tiny run

Each seed is one call of the judge's rollouts (evaluation.judge_rollouts.evaluate_policies) with
the run's eval settings and env, both policies under the task the pick judged them on (the
fine-tune's) and the offline judge. Prints one JSON line per policy (score per seed, mean, std,
range) and a last line with the gap between their means beside the larger std.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path


def pick_policies(run_dir: Path) -> dict[str, Path]:
    """{candidate id as the pick named it: policy dir} of the run's final pick."""
    pick = json.loads((run_dir / "stages" / "phase3_pick.json").read_text())
    out = {}
    for cid in pick["scores"]:
        if cid.startswith("finetuned-"):
            out[cid] = run_dir / "phase3" / "policies" / cid.removeprefix("finetuned-")
        else:
            out[cid] = (
                run_dir / "phase1" / f"round{pick['phase1_round']}" / "policies" / cid.removeprefix("phase1-")
            )
    return out


def judge_seeds(run_dir: Path, seeds: int) -> dict[str, list[float]]:
    """{candidate id: judge score per seed} of the pick's two policies."""
    import jax

    from maroesl_jax.design.offline_judge import OfflineJudge
    from maroesl_jax.env import go2
    from maroesl_jax.env.params import make_params, nominal_dynamics
    from maroesl_jax.evaluation.judge_rollouts import evaluate_policies
    from maroesl_jax.gait import GaitSpec
    from maroesl_jax.pipeline.config import config_from_dict
    from maroesl_jax.ppo import load_policy

    cfg = config_from_dict(json.loads((run_dir / "run.json").read_text())["config"])
    demo_spec = GaitSpec.from_dict(json.loads((run_dir / "summary.json").read_text())["demo_spec"])
    dirs = pick_policies(run_dir)
    loaded = {cid: load_policy(str(d)) for cid, d in dirs.items()}
    tuned = next(cid for cid in loaded if cid.startswith("finetuned-"))
    task = go2.task_from_gait(GaitSpec.from_dict(loaded[tuned][1]["gait_spec"]))
    env = go2.make_env(nominal_dynamics(make_params(cfg.env)))
    eval_cfg = dataclasses.replace(cfg.eval, render=False)
    scores = {cid: [] for cid in loaded}
    for seed in range(seeds):
        out = evaluate_policies(
            [p for p, _ in loaded.values()],
            env,
            jax.random.PRNGKey(seed),
            demo_spec,
            judge=OfflineJudge(),
            candidate_ids=list(loaded),
            cfg=eval_cfg,
            task=task,
        )
        for c in out.candidates:
            scores[c.candidate_id].append(float(c.score))
        print(
            f"[judge-noise] seed {seed}: "
            + ", ".join(f"{c.candidate_id} {c.score:.2f}" for c in out.candidates),
            file=sys.stderr,
            flush=True,
        )
    return scores


def summarize(scores: dict[str, list[float]]) -> list[dict]:
    """One line per policy and the gap line (see the module doc)."""
    import numpy as np

    lines = [
        dict(
            policy=cid,
            scores=[round(s, 3) for s in xs],
            mean=round(float(np.mean(xs)), 3),
            std=round(float(np.std(xs, ddof=1)), 3) if len(xs) > 1 else None,
            range=round(float(np.ptp(xs)), 3),
        )
        for cid, xs in scores.items()
    ]
    stds = [ln["std"] for ln in lines if ln["std"] is not None]
    a, b = lines
    gap = abs(a["mean"] - b["mean"])
    noise = max(stds) if stds else None
    lines.append(
        dict(
            gap=round(gap, 3),
            higher=a["policy"] if a["mean"] >= b["mean"] else b["policy"],
            noise_std=noise,
            beyond_noise=None if noise is None else bool(gap > 2 * noise),
        )
    )
    return lines


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("run_dir", help="a finished `maroesl learn` run directory (with the final pick)")
    ap.add_argument("--seeds", type=int, default=3, help="rollout seeds per policy (>= 2 for a std)")
    args = ap.parse_args(argv)
    run_dir = Path(args.run_dir)
    if not (run_dir / "stages" / "phase3_pick.json").exists() or not (run_dir / "summary.json").exists():
        print(
            f"{run_dir}: no stages/phase3_pick.json or summary.json; give a finished `maroesl learn` run "
            "with the final pick (design.final_guard on, the default)",
            file=sys.stderr,
        )
        return 2
    if args.seeds < 1:
        print("--seeds must be at least 1", file=sys.stderr)
        return 2
    for line in summarize(judge_seeds(run_dir, args.seeds)):
        print(json.dumps(line), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
