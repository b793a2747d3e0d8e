"""Train a PPO population only as long as needed: stop it once every candidate meets the bar,
or once some do and the rest have stopped gaining (laggards, StopAtBar.laggard_gain).

Every `StopAtBar.every` iterations (after `after` of the budget), the candidates still training
are rolled out, in one program, the way the judge will see them (run.cfg.eval's envs and length,
the evaluation env without randomization, each candidate's own task, one key for every check of a
round; the judge's program, so its compile is not paid twice) and measured: falls, gait match,
gait class and speed. When all of them meet the bar, or the ones that miss it are laggards,
`ppo.run` stops there after a checkpoint. The checks are kept in
`<round>/bar_checks.json` (appended as they happen, so a resumed run keeps the earlier ones).
"""

from __future__ import annotations

import dataclasses
import time

import jax
import numpy as np

from maroesl_jax.compile_clock import compile_clock
from maroesl_jax.pipeline.config import StopAtBar
from maroesl_jax.pipeline.run import Run, say


def bar_check(run: Run, trainer, cands, tasks: list, rel_dir: str, key, bar: StopAtBar, incumbent=None):
    """An `on_chunk` for ppo.run: True (stop) once every candidate still training meets `bar`, or
    some do and the others are laggards. incumbent: the id of a policy outside the population that
    met the bar (phase 3's fallback, the phase-1 best): it counts as one that meets it, so a
    fine-tune that stops gaining below the bar stops too (the final pick keeps the better one).
    tasks: each candidate's env task, as the population trains it."""
    from maroesl_jax.design.offline_judge import OfflineJudge
    from maroesl_jax.evaluation.judge_rollouts import evaluate_policies

    cfg = trainer.cfg
    log_path = f"{rel_dir}/bar_checks.json"
    eval_cfg = dataclasses.replace(run.cfg.eval, render=False)

    def on_chunk(iteration: int, metrics: dict, state) -> bool:
        if not bar.is_check(iteration, cfg.num_iterations, cfg.chunk_iters):
            return False
        t0 = time.perf_counter()
        alive = np.asarray(jax.device_get(state.alive))
        misses, measured = {}, {}
        # A candidate stopped on NaN keeps its last good state: nothing left to wait for.
        training = [k for k in range(len(cands)) if alive[k]]
        with compile_clock() as clock:  # the check's own compiling, kept with it
            out = (
                evaluate_policies(
                    [trainer.policy(state, k) for k in training],
                    run.eval_env,
                    key,
                    run.demo.spec,
                    judge=OfflineJudge(),
                    candidate_ids=[cands[k].id for k in training],
                    cfg=eval_cfg,
                    tasks=[tasks[k] for k in training],
                    pad_to=run.cfg.judge_population(),
                )
                if training
                else None
            )
        for k, e in zip(training, out.candidates if out else []):
            measures = dict(
                fall_rate=e.fall_rate,
                falls=e.falls,
                gait_match=e.gait_match,
                gait_class_fraction=e.gait_class_fraction,
                speed_error=e.speed_error,
            )
            misses[cands[k].id] = bar.unmet(measures)
            measured[cands[k].id] = {name: round(float(v), 4) for name, v in measures.items()}
        checks = run.rd.read_json(log_path, default=[])
        checks = [c for c in checks if c["iteration"] < iteration]  # a resumed run redoes later ones
        met = bool(misses) and not any(misses.values())
        lagging = bar.laggards(misses, measured, checks)
        missing = [cid for cid, unmet in misses.items() if unmet]
        someone_met = len(missing) < len(misses) or (incumbent is not None and bool(misses))
        stop = met or (someone_met and set(missing) <= set(lagging))
        wall_s = round(time.perf_counter() - t0, 3)
        checks.append(
            dict(
                iteration=iteration,
                met=met,
                stop=stop,
                misses=misses,
                measured=measured,
                laggards=lagging,
                wall_s=wall_s,
                backend_s=round(clock.backend_s, 3),
            )
        )
        run.rd.write_json(log_path, checks)
        verdict = _verdict(met, stop, misses, incumbent)
        say(f"[ppo] bar check at iteration {iteration}/{cfg.num_iterations}: {verdict} [{wall_s:.1f} s]")
        return stop

    return on_chunk


def _verdict(met: bool, stop: bool, misses: dict, incumbent: str | None) -> str:
    short = "; ".join(f"{cid}: {', '.join(m)}" for cid, m in misses.items() if m)
    if met:
        return "every candidate meets it, training stops here"
    if stop:
        who = "the others meet it" if len(misses) > 1 or incumbent is None else f"{incumbent} met it"
        return f"training stops here: {who}, and these gained too little since the last check ({short})"
    return f"not yet ({short})"
