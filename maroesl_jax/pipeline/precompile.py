"""Later PPO programs compiled in the background while earlier stages run (issue 23).

The GPU trains phase 1 and phase 2 for minutes while the host's cores wait. The PPO program of a
later stage does not depend on what those stages find: with the offline designer every candidate
is the reward template with other numbers, and a reward's numbers are an input of the program
(rewards.constants). So `start` builds that program now, in a daemon thread, from the template for
the demo's gait, and JAX's persistent compilation cache keeps it; when the stage comes, its own
trainer finds it there and loads it in seconds instead of compiling it (`wait` first lets a build
still under way finish rather than compile the same program twice, and clears JAX's in-process
caches, without which the stage's lowering need not match the build's).

- `learn`: the phase-3 fine-tune (K = 1, `finetune` settings, from a trained policy).
- `baseline-sds`: its rounds of phase2_candidates, where that count differs from the first round's.

Nothing is built where it could not be used: with the VLM designer (its rewards are other code),
without the persistent cache, with `devices` set (the sharded programs), or when the stage is
already done. A build that fails only costs the stage its usual compile; `precompile.json` in the
run dir says what was built and how long it took. Whether a build matches rests on the two
lowerings seeing the same trace history (see `wait`): measured on a CPU, not yet on a GPU, where
the build also autotunes on the device beside phase 1's training.
"""

from __future__ import annotations

import concurrent.futures as cf
import time

from maroesl_jax.pipeline.run import Run, in_background, say


WAIT_S = 900.0  # longest wait for a build before the stage compiles on its own


def _cache_on() -> bool:
    import jax

    return bool(jax.config.jax_enable_compilation_cache and jax.config.jax_compilation_cache_dir)


def program_key(cfg_ppo, k: int, warm: bool) -> tuple:
    """What makes two PPO stages' programs the same (with template rewards)."""
    return (cfg_ppo, k, warm)


def _build(run: Run, cfg_ppo, k: int, warm: bool) -> dict:
    from maroesl_jax.compile_clock import compile_clock
    from maroesl_jax.env import go2
    from maroesl_jax.ppo import make_train
    from maroesl_jax.rewards import compile_reward
    from maroesl_jax.rewards.templates import reward_source

    t0 = time.perf_counter()
    with compile_clock() as clock:
        spec = run.demo.spec
        trainer = make_train(cfg_ppo, run.env, [compile_reward(reward_source(spec))] * k)
        # A fine-tune starts from the phase-1 policy or from IQL's (with its critic).
        trainer.precompile(
            [go2.task_from_gait(spec)] * k, warm_starts=("policy", "critic") if warm else ("none",)
        )
    return dict(wall_s=round(time.perf_counter() - t0, 2), **clock.as_dict())


def _jobs(run: Run) -> list[tuple[str, tuple]]:
    cfg, d = run.cfg, run.cfg.design
    if run.mode == "maroesl":
        if run.rd.stage_done("phase3_finetune"):
            return []
        return [("phase3_finetune", (cfg.finetune, 1, True))]
    later = d.phase2_rounds > 0 and d.phase2_candidates != d.phase1_candidates
    first_later = f"sds_round{d.phase1_rounds}_train"
    if not later or run.rd.stage_done(first_later):
        return []
    return [(first_later, (cfg.sds_ppo(), d.phase2_candidates, False))]


def start(run: Run) -> dict[tuple, tuple[str, cf.Future]]:
    """Start building the later stages' PPO programs (see the module doc) in a daemon thread:
    {program_key: (stage, future of precompile.json's record)}."""
    if not run.cfg.precompile or run.cfg.design.designer == "vlm" or not _cache_on():
        return {}
    jobs = [(name, job) for name, job in _jobs(run) if job[0].devices is None]
    if not jobs:
        return {}
    future = in_background(_build_all, run, jobs)
    return {program_key(*job): (name, future) for name, job in jobs}


def _build_all(run: Run, jobs: list[tuple[str, tuple]]) -> dict[str, dict]:
    record: dict[str, dict] = {}
    for name, job in jobs:
        try:
            record[name] = _build(run, *job)
            note = f"built in the background ({record[name]['wall_s']:.0f} s)"
        except Exception as e:  # noqa: BLE001 - the stage then compiles it itself
            record[name] = dict(error=f"{type(e).__name__}: {e}")
            note = f"was not built ahead ({record[name]['error']})"
        try:
            run.rd.write_json("precompile.json", record)
            say(f"[precompile] {name}'s PPO program {note}")
        except Exception:  # noqa: BLE001 - a note about a speed-up is not worth a failed run
            pass
    return record


def wait(futures: dict[tuple, tuple[str, cf.Future]], cfg_ppo, k: int, warm: bool) -> None:
    """Before a PPO stage: let a background build of its program finish, then clear JAX's
    in-process caches, so that the stage lowers its program as the build did."""
    name, future = futures.get(program_key(cfg_ppo, k, warm), (None, None))
    if future is None:
        return
    if not future.done():
        from maroesl_jax.progress import waiting

        with waiting(f"[precompile] its PPO program (K={k}, {cfg_ppo.num_envs} envs) is still being built"):
            try:
                future.exception(timeout=WAIT_S)
            except cf.TimeoutError:
                return  # compile it here, as without the build
    built = None if future.exception() is not None else future.result().get(name)
    if not built or "error" in built:
        return  # nothing to match
    import jax

    # A lowered program's text, and so its cache key, depends on what the process traced before
    # (nested functions are shared or emitted twice): after phases 1 and 2 the fine-tune's chunk
    # missed the cache that the early build filled (session 16, tiny preset), and from a cleared
    # cache it loads. The programs that later stages reload cost seconds.
    jax.clear_caches()
