"""The final policy's sim-to-sim checks in CPU MuJoCo (final/sim2sim*.json), on our full model and
on MuJoCo Menagerie's Go2.

A default-size check (10 x 20 s per model) is a few seconds of CPU work per episode. `start`
launches the checks still to do in worker processes before the MJX final evaluation, so that they
run beside it on the host's other cores; each check's stage then only collects its result.
"""

from __future__ import annotations

import concurrent.futures as cf
import os
import sys
from pathlib import Path

from maroesl_jax.pipeline.run import Run, candidate_gait_spec, final_warmup_s
from maroesl_jax.progress import waiting

# CPU model -> (stage, file) of its check, and its key in summary.json
STAGES = {
    "ours": ("final_sim2sim", "final/sim2sim.json"),
    "menagerie": ("final_sim2sim_menagerie", "final/sim2sim_menagerie.json"),
}
SUMMARY_KEYS = {"ours": "sim2sim", "menagerie": "sim2sim_menagerie"}
# Simulated seconds (episodes x length) below which spawning workers costs more than it saves
# (each imports numpy, MuJoCo and JAX: ~2 s).
PARALLEL_MIN_S = 20.0


def check_config(run: Run, model: str):
    """The protocol of `model`'s check: final_episodes x final_episode_s, training randomization,
    the run's seed; spread over half the host's cores when it is big enough to gain."""
    from maroesl_jax.evaluation import sim2sim as S

    n, length = run.cfg.final_episodes, run.cfg.final_episode_s
    workers = 1 if n * length < PARALLEL_MIN_S else max(1, min(n, (os.cpu_count() or 2) // 2))
    return S.Sim2SimConfig(
        n_episodes=n,
        episode_s=length,
        seed=run.cfg.seed,
        model=model,
        workers=workers,
        warmup_s=final_warmup_s(length),
    )


def start(run: Run, final_dir: Path, cand) -> dict[str, cf.Future]:
    """The checks still to do, started now in a background thread (and from there in worker
    processes): {model: future of (plant, rollout arrays)}. Checks under PARALLEL_MIN_S simulated
    seconds (the tiny preset's) run in their stage instead."""
    from maroesl_jax.evaluation import sim2sim as S

    todo = {
        m: check_config(run, m)
        for m, (stage, _) in STAGES.items()
        if run.cfg.sim2sim and not run.rd.stage_done(stage)
    }
    todo = {m: cfg for m, cfg in todo.items() if cfg.n_episodes * cfg.episode_s >= PARALLEL_MIN_S}
    if not todo:
        return {}
    try:
        _, policy_fn, _ = S.load_policy_any(str(final_dir))  # here: loading may touch JAX
    except Exception:  # noqa: BLE001 - the stage itself reports it
        return {}
    pool = cf.ThreadPoolExecutor(max_workers=len(todo), thread_name_prefix="sim2sim")
    spec = candidate_gait_spec(run, cand)
    jobs = {m: pool.submit(_rollout, policy_fn, run.env.params, spec, cfg) for m, cfg in todo.items()}
    pool.shutdown(wait=False)
    return jobs


def _rollout(policy_fn, env_params, gait_spec, cfg):
    from maroesl_jax.evaluation import sim2sim as S

    plant = S.cpu_plant(cfg)
    return plant, S.run_cpu_rollout(policy_fn, env_params, gait_spec, cfg, plant=plant)


def final_sim2sim(
    run: Run, final_dir: Path, cand, model: str = "ours", started: cf.Future | None = None
) -> dict:
    """The final policy in CPU MuJoCo on a full-collision model, with the training env's
    randomization and pushes (the deployment loop of `maroesl export`), final_episodes x
    final_episode_s: does the skill survive a stricter simulator? Scored against the demo's gait.
    `started`: the same check already running (`start`).

    model "ours": our full model (final/sim2sim.json); "menagerie": MuJoCo Menagerie's Go2, a
    model we did not write (final/sim2sim_menagerie.json; skipped, saying where it looked, when
    ../shared/reference/menagerie_go2/ or $MAROESL_MENAGERIE_GO2 does not hold it)."""
    from maroesl_jax.evaluation import cpu_models
    from maroesl_jax.evaluation import sim2sim as S

    stage, path = STAGES[model]
    cfg = check_config(run, model)
    sim = S.cpu_result_key(model)
    try:
        with waiting(
            f"[sim2sim] the final policy in CPU MuJoCo ({model} model, full collisions): {cfg.n_episodes} x "
            f"{cfg.episode_s:g} s" + (f", {cfg.workers} processes" if cfg.workers > 1 else "")
        ):
            plant, arr = started.result() if started is not None else _rollout_here(final_dir, run, cand, cfg)
    except cpu_models.ModelNotFoundError as e:
        out = dict(simulator=sim, skipped=str(e))
        print(f"[sim2sim] {model}: skipped ({e})", file=sys.stderr, flush=True)
        run.rd.write_json(path, out)
        return out
    except Exception as e:  # noqa: BLE001 - a check after training: say why, keep the run finishable
        out = dict(
            simulator=sim,
            error=f"{type(e).__name__}: {e}",
            hint=f"experiments/sim_to_sim.py {final_dir} --model {model} runs it alone; delete "
            f"{run.rd.root / 'stages' / (stage + '.json')} and rerun to retry it here",
        )
        print(
            f"[sim2sim] the CPU MuJoCo check failed: {out['error']} ({out['hint']})",
            file=sys.stderr,
            flush=True,
        )
        run.rd.write_json(path, out)
        return out
    out = S.summarize(arr, sim, run.demo.spec, cfg.warmup_s).to_dict()
    out["protocol"] = _protocol(cfg, plant, model)
    run.rd.write_json(path, out)
    return out


def _rollout_here(final_dir: Path, run: Run, cand, cfg):
    from maroesl_jax.evaluation import sim2sim as S

    plant = S.cpu_plant(cfg)  # first: a missing Menagerie model is a skip, not a failure
    _, policy_fn, _ = S.load_policy_any(str(final_dir))
    arr = S.run_cpu_rollout(policy_fn, run.env.params, candidate_gait_spec(run, cand), cfg, plant=plant)
    return plant, arr


def _protocol(cfg, plant, model: str) -> str:
    import mujoco

    which = (
        "our full-collision model"
        if model == "ours"
        else f"MuJoCo Menagerie's Go2 ({plant.source}; its joint damping, armature, frictionloss, geoms and motor "
        "limits, our PD law)"
    )
    return (
        f"CPU MuJoCo {mujoco.__version__}, {which}, full collisions (trunk, hip or thigh on the floor "
        f"is a fall), dt {cfg.sim_dt}, {cfg.iterations} solver iterations, {cfg.cone} cone, training "
        "randomization, pushes and observation noise"
    )
