"""The final policy's sim-to-sim checks in CPU MuJoCo (final/sim2sim*.json), on our full model and
on MuJoCo Menagerie's Go2.

A default-size check (10 x 20 s per model) is about a second of CPU work per episode. `start`
launches the checks still to do before the MJX final evaluation, each in a background thread that
spreads its episodes over worker processes where the host has cores to spare, so that they run
beside the evaluation; each check's stage then only collects its result. The record keeps what the
check itself took (`background_wall_s`): the stage's wall time is only the wait after the MJX
evaluation.
"""

from __future__ import annotations

import concurrent.futures as cf
import sys
import time
from pathlib import Path

from maroesl_jax.pipeline.run import Run, candidate_gait_spec, final_warmup_s, in_background
from maroesl_jax.progress import waiting

# CPU model -> (stage, file) of its check, and its key in summary.json
STAGES = {
    "ours": ("final_sim2sim", "final/sim2sim.json"),
    "menagerie": ("final_sim2sim_menagerie", "final/sim2sim_menagerie.json"),
}
SUMMARY_KEYS = {"ours": "sim2sim", "menagerie": "sim2sim_menagerie"}


def check_config(run: Run, model: str):
    """The protocol of `model`'s check: final_episodes x final_episode_s, training randomization,
    the run's seed. A big check gets its share of the host's cores but one (the MJX evaluation's)."""
    from maroesl_jax.evaluation import sim2sim as S

    n, length = run.cfg.final_episodes, run.cfg.final_episode_s
    share = (S.usable_cores() - 1) // len(STAGES)
    return S.Sim2SimConfig(
        n_episodes=n,
        episode_s=length,
        seed=run.cfg.seed,
        model=model,
        workers=S.auto_workers(n, length, share),
        warmup_s=final_warmup_s(length),
    )


def start(run: Run, final_dir: Path, cand) -> dict[str, cf.Future]:
    """The big checks still to do, started now: {model: future of (plant, rollout arrays, seconds)}.
    Each runs in a daemon thread, so that an error or Ctrl-C in the main thread does not wait for
    it (its worker processes end with the process)."""
    from maroesl_jax.evaluation import sim2sim as S

    todo = {
        m: check_config(run, m)
        for m, (stage, _) in STAGES.items()
        if run.cfg.sim2sim and not run.rd.stage_done(stage)
    }
    # Small checks (the tiny preset's) stay in their stage: starting them early gains nothing.
    todo = {m: cfg for m, cfg in todo.items() if cfg.n_episodes * cfg.episode_s >= S.PARALLEL_MIN_S}
    if not todo:
        return {}
    try:
        _, policy_fn, _ = S.load_policy_any(str(final_dir))  # here: loading may touch JAX
    except Exception:  # noqa: BLE001 - the stage itself reports it
        return {}
    spec = candidate_gait_spec(run, cand)
    return {m: in_background(_rollout, policy_fn, run.env.params, spec, cfg) for m, cfg in todo.items()}


def _rollout(policy_fn, env_params, gait_spec, cfg, plant=None):
    """(plant, rollout arrays, seconds) of one check."""
    from maroesl_jax.evaluation import sim2sim as S

    t0 = time.perf_counter()
    plant = plant if plant is not None else S.cpu_plant(cfg)
    arr = S.run_cpu_rollout(policy_fn, env_params, gait_spec, cfg, plant=plant)
    return plant, arr, time.perf_counter() - t0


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
            f"{cfg.episode_s:g} s" + (" (started beside the MJX evaluation)" if started is not None else "")
        ):
            plant, arr, seconds = (
                started.result() if started is not None else _rollout_here(final_dir, run, cand, cfg)
            )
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
    if started is not None:  # the stage's own wall time is only the wait for it
        out["background_wall_s"] = round(seconds, 2)
    run.rd.write_json(path, out)
    return out


def _rollout_here(final_dir: Path, run: Run, cand, cfg):
    from maroesl_jax.evaluation import sim2sim as S

    plant = S.cpu_plant(cfg)  # first: a missing Menagerie model is a skip, not a failure
    _, policy_fn, _ = S.load_policy_any(str(final_dir))
    return _rollout(policy_fn, run.env.params, candidate_gait_spec(run, cand), cfg, plant)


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
