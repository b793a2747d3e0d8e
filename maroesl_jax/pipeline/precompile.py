"""Later stages' programs compiled in the background while earlier stages run (issue 23).

The host's cores wait while the GPU trains, and most PPO programs do not depend on what earlier
stages find: with the offline designer every candidate is the reward template with other
numbers, and a reward's numbers are an input of the program (rewards.constants). So `start`
builds them now, from the template for the demo's gait, and JAX's persistent compilation cache
keeps them: a daemon thread traces and lowers them one at a time, and each lowered build's
backend compile, the slow part, runs in a thread of its own, compile_threads() at a time. When a
PPO stage comes, its trainer calls the programs that its build compiled (with_built; where the
rewards differ from the template in more than numbers it compiles its own), and other stages find
theirs in the cache and load them in seconds instead of compiling them (`wait` first lets a build
still under way finish rather than compile the same program twice, and clears JAX's in-process
caches, without which the stage's lowering need not match the build's). In the order the stages
need them:

- the first round's PPO program (`learn`: phase 1; `baseline-sds`: round 0), which compiles
  while the designer writes its candidates. The thread starts once the video is analysed, or with
  `--gait` before (run_record.start_run: the hinted gait's template has the structure of every
  candidate's); a clip refused by the analysis then ends the process with this thread inside XLA,
  which cli.console_main leaves at once (Python's shutdown over it aborts);
- the evaluation rollouts, which depend only on shapes: the judges' (which the bar checks share)
  and the final evaluation's. Their stages need no `wait`: a rollout lowers to the same text
  whatever the process traced before, so a stage that comes first compiles it itself, and one
  that comes later loads it. They are lowered only once the first round's stage has lowered its
  own programs (Builds);
- `learn`: phase 2's IQL program (K = phase2_candidates learners on the phase-1 dataset padded
  to the most rows that phase 1 can collect, iql.DeviceData.padded: a run that stops at the bar
  has fewer). It depends on no reward (the rewards are data), so it is built for a VLM's too;
- `learn`: the phase-3 fine-tune (K = 1, `finetune` settings, from a trained policy);
  `baseline-sds`: its rounds of phase2_candidates, where that count differs from the first's.

Nothing is built where it could not be used: without the persistent cache, PPO programs with the
VLM designer (its rewards are other code) or with `devices` set (the sharded programs), a PPO
program whose stage is already done, or rollouts once the final evaluation is done. A stage that
comes while its rollout is still being built compiles it itself, beside the build (the tiny
preset's first bar check). A build that fails only costs the stage its usual compile;
`precompile.json` in the run dir says what was built and how long it took. Whether a build
matches rests on the two lowerings seeing the same trace history (see `wait`): measured on a CPU
(the stages' cache misses) and on an H100 (phase 1 and phase 3 loaded their builds; session 21,
before the IQL build and the compile threads, which are measured on a CPU only).
"""

from __future__ import annotations

import concurrent.futures as cf
import dataclasses
import os
import threading
import time
from typing import Callable

import jax

from maroesl_jax.compile_clock import compile_clock
from maroesl_jax.compile_cache import BUILD_THREAD
from maroesl_jax.pipeline.run import Run, in_background, say


WAIT_S = 900.0  # longest wait for a build before the stage compiles on its own
FIRST_ROUNDS = ("phase1_round0_train", "sds_round0_train")


def cache_on() -> bool:
    """Whether JAX's persistent compilation cache is on (without it nothing built here is kept)."""
    return bool(jax.config.jax_enable_compilation_cache and jax.config.jax_compilation_cache_dir)


def program_key(cfg_ppo, k: int, warm: bool) -> tuple:
    """What makes two PPO stages' programs the same (with template rewards)."""
    return (cfg_ppo, k, warm)


def _template_rewards(spec, k: int) -> list:
    from maroesl_jax.rewards import compile_reward
    from maroesl_jax.rewards.templates import reward_source

    return [compile_reward(reward_source(spec))] * k


def _lower_ppo(run: Run, spec, envs: tuple, cfg_ppo, k: int, warm: bool) -> list:
    """A PPO stage's programs (init and chunk) for K template rewards, lowered."""
    from maroesl_jax.env import go2
    from maroesl_jax.ppo import make_train

    trainer = make_train(cfg_ppo, envs[0], _template_rewards(spec, k))
    # A fine-tune starts from the phase-1 policy or from IQL's (with its critic).
    return trainer.lower_ahead(
        [go2.task_from_gait(spec)] * k, warm_starts=("policy", "critic") if warm else ("none",)
    )


def iql_key(cfg_iql, rows: int, k: int) -> tuple:
    """What makes two IQL stages' programs the same."""
    return ("iql", cfg_iql, rows, k)


def _lower_iql(run: Run, spec, envs: tuple, cfg_iql, rows: int, k: int) -> list:
    """Phase 2's IQL programs (init and chunk) for K learners on `rows` dataset rows, lowered."""
    from maroesl_jax.env import go2
    from maroesl_jax.iql import make_learner

    env = envs[0]  # the dataset's observations are the training env's
    learner = make_learner(cfg_iql, go2.obs_size(env), go2.privileged_obs_size(env), go2.ACTION_SIZE)
    return learner.lower_ahead(rows, k)


def _iql_jobs(run: Run) -> list[tuple[str, tuple]]:
    """Phase 2's IQL program, which every round shares: (record name, (IQLConfig, rows, K))."""
    cfg, d = run.cfg, run.cfg.design
    if run.mode != "maroesl" or d.phase2_rounds == 0 or cfg.iql.devices is not None:
        return []
    if run.rd.stage_done(f"phase2_round{d.phase2_rounds - 1}_iql") or cfg.phase1_dataset_rows() == 0:
        return []
    return [("phase2_round0_iql", (cfg.iql, cfg.phase1_dataset_rows(), d.phase2_candidates))]


def _jobs(run: Run) -> list[tuple[str, tuple]]:
    """The PPO programs to build, in the order the stages need them: the first round's (phase 1,
    or SDS round 0) first, since it is needed first; then the later one."""
    cfg, d = run.cfg, run.cfg.design
    maroesl = run.mode == "maroesl"
    first = FIRST_ROUNDS[0 if maroesl else 1]
    jobs = []
    if not run.rd.stage_done(first):
        jobs.append((first, (cfg.phase1 if maroesl else cfg.sds_ppo(), d.phase1_candidates, False)))
    if maroesl:
        if not run.rd.stage_done("phase3_finetune"):
            jobs.append(("phase3_finetune", (cfg.finetune, 1, True)))
        return jobs
    later = d.phase2_rounds > 0 and d.phase2_candidates != d.phase1_candidates
    first_later = f"sds_round{d.phase1_rounds}_train"
    if later and not run.rd.stage_done(first_later):
        jobs.append((first_later, (cfg.sds_ppo(), d.phase2_candidates, False)))
    return jobs


def _rollout_jobs(run: Run) -> list[tuple[str, tuple]]:
    """The judges' rollouts (the bar checks' too), one per network that a judge sees, and the final
    evaluation's, each (record name, (network, n_envs, episode_s, deterministic, policies at once:
    the judges' cfg.judge_population(), None for the final evaluation's single rollout))."""
    cfg = run.cfg
    if run.rd.stage_done("final_eval"):  # the last stage to roll out in MJX
        return []
    if run.mode == "maroesl":  # phase 1's policies, IQL's and the fine-tune's
        judged, final_net = [cfg.phase1.network, cfg.iql.network, cfg.finetune.network], cfg.finetune.network
    else:
        judged, final_net = [cfg.sds_ppo().network], cfg.sds_ppo().network
    e = cfg.eval
    k = cfg.judge_population()
    jobs = [
        (f"judge{i if i else ''}_rollout", (net, e.n_envs, e.episode_s, e.deterministic, k))
        for i, net in enumerate(dict.fromkeys(judged))  # distinct, in order
    ]
    jobs.append(("final_rollout", (final_net, cfg.final_episodes, cfg.final_episode_s, True, None)))
    return jobs


def _lower_rollout(
    run: Run, spec, envs: tuple, net, n_envs: int, episode_s: float, deterministic: bool, k: int | None
) -> list:
    """The evaluation rollout's program (ppo.rollout.lower_rollout, or lower_rollout_many for k
    policies at once), for policies of `net`'s shapes on the evaluation env, lowered: it depends on
    neither reward nor training, only on shapes."""
    import math

    from maroesl_jax.env import go2
    from maroesl_jax.ppo.networks import make_policy
    from maroesl_jax.ppo.rollout import lower_rollout, lower_rollout_many

    env = envs[1]
    shapes = jax.eval_shape(
        lambda: make_policy(net, jax.random.PRNGKey(0), go2.obs_size(env), go2.ACTION_SIZE)
    )
    steps = int(math.ceil(episode_s / float(env.params.ctrl_dt)))
    task, key = go2.task_from_gait(spec), jax.random.PRNGKey(0)
    if k is not None:
        return [lower_rollout_many(shapes, env, n_envs, steps, key, task, k, deterministic)]
    return [lower_rollout(shapes, env, n_envs, steps, key, task, deterministic)]


@dataclasses.dataclass
class Builds:
    """The background builds that PPO stages wait for: program key -> (stage, future of its record
    in precompile.json). A clear of JAX's caches while a program is being lowered changes that
    program's text (and so its cache key) at random, and once broke the lowering outright. So
    `lowering_may_go_on` holds the thread back after the first round's build until that stage has
    cleared the caches and lowered its own programs (after_first_chunk, release), and `building`
    is held while a build traces and lowers, so that a stage clears only between lowerings (the
    backend compiles of lowered programs may run on). Lowerings in two threads at once, with no
    clear between them, gave the same texts (a CPU stress test of a rollout beside a PPO chunk);
    they are not prevented."""

    futures: dict[tuple, tuple[str, cf.Future]] = dataclasses.field(default_factory=dict)
    lowering_may_go_on: threading.Event = dataclasses.field(default_factory=threading.Event)
    building: threading.Lock = dataclasses.field(default_factory=threading.Lock)
    """Held while a build lowers: a stage clears the caches only when none does."""
    programs: dict[str, list] = dataclasses.field(default_factory=dict)
    """Record name -> its compiled programs (jax.stages.Compiled), which a stage of this process
    calls directly (with_built) instead of lowering its own and loading it from the cache."""
    rewards: dict[str, str] = dataclasses.field(default_factory=dict)
    """Record name -> ppo.reward_signature of the rewards a PPO build was made for: a stage whose
    rewards differ in more than numbers (a term dropped) must not run that program."""


def start(run: Run, spec, envs: cf.Future) -> Builds:
    """Start building later stages' programs (see the module doc) in a daemon thread, from the
    reward template of the GaitSpec `spec`, on the envs that the future `envs` gives ((training
    env, evaluation env))."""
    builds = Builds()
    if not run.cfg.precompile or not cache_on():
        return builds
    ppo = []
    if run.cfg.design.designer != "vlm":  # a VLM's rewards are other code: other programs
        ppo = [(name, job) for name, job in _jobs(run) if job[0].devices is None]
    first = [(n, j) for n, j in ppo if n in FIRST_ROUNDS]
    iql = _iql_jobs(run)
    jobs = [*first, *_rollout_jobs(run), *iql, *(j for j in ppo if j not in first)]
    futures = {name: cf.Future() for name, _ in jobs}
    builds.futures = {program_key(*job): (name, futures[name]) for name, job in ppo}
    builds.futures.update({iql_key(*job): (name, futures[name]) for name, job in iql})
    if not first:
        builds.lowering_may_go_on.set()
    in_background(_build_all, run, spec, envs, jobs, futures, builds, name=f"{BUILD_THREAD}: lowering")
    return builds


def compile_threads() -> int:
    """Builds compiling at once: XLA's compile of one program keeps about one core busy, and the
    stages need the rest (1 on a 2-core CPU, where the builds already slow the stages beside them;
    3 on the GPU hosts' 16 cores, where the first round's build compiles its two programs side by
    side)."""
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    return max(1, min(3, cores // 4))


def _build_all(
    run: Run, spec, envs: cf.Future, jobs, futures: dict[str, cf.Future], builds: Builds
) -> dict[str, dict]:
    """Lower the jobs' programs one by one (holding builds.building) and compile each in a thread
    of its own, compile_threads() at a time; each record goes to precompile.json and its future."""
    record: dict[str, dict] = {}
    try:  # a resumed run keeps what the first one built
        record.update(run.rd.read_json("precompile.json", default={}))
    except Exception:  # noqa: BLE001 - an unreadable note is replaced
        pass
    writing = threading.Lock()
    slots = threading.Semaphore(compile_threads())

    def finish(name: str, rec: dict) -> None:
        what = f"{name.removesuffix('_rollout')}'s rollout" if name.endswith("_rollout") else f"{name}'s"
        what += "" if name.endswith("_rollout") else " IQL" if name.endswith("_iql") else " PPO"
        note = (
            f"built in the background ({rec['wall_s']:.0f} s)"
            if "error" not in rec
            else (f"was not built ahead ({rec['error']})")
        )
        with writing:
            record[name] = rec
            try:  # the note first: a stage that waited for the build may read it at once
                run.rd.write_json("precompile.json", record)
                say(f"[precompile] {what} program {note}")
            except Exception:  # noqa: BLE001 - a note about a speed-up is not worth a failed run
                pass
        futures[name].set_result(rec)

    def compile_all(name: str, lowered: list, lowering, t0: float, started: str) -> None:
        try:
            builds.programs[name], clocks = _compile_programs(name, lowered)
            rec = dict(
                wall_s=round(time.perf_counter() - t0, 2), **_summed(lowering, *clocks), started_at=started
            )
        except Exception as e:  # noqa: BLE001 - the stage then compiles it itself
            rec = dict(error=f"{type(e).__name__}: {e}")
        finally:
            slots.release()
        finish(name, rec)

    lower = dict(rollout=_lower_rollout, iql=_lower_iql, ppo=_lower_ppo)
    compiling = []
    try:
        for name, job in jobs:
            kind = name.rsplit("_", 1)[-1] if name.endswith(("_rollout", "_iql")) else "ppo"
            t0, started = time.perf_counter(), time.strftime("%Y-%m-%dT%H:%M:%S")
            try:
                built = envs.result()  # raises what the envs' build raised: every build fails alike
                with builds.building, compile_clock() as lowering:
                    lowered = lower[kind](run, spec, built, *job)
                    if kind == "ppo":
                        from maroesl_jax.ppo import reward_signature

                        builds.rewards[name] = reward_signature(_template_rewards(spec, job[1]))
            except Exception as e:  # noqa: BLE001 - the stage then compiles it itself
                finish(name, dict(error=f"{type(e).__name__}: {e}"))
            else:
                slots.acquire()
                compiling.append(
                    in_background(
                        compile_all, name, lowered, lowering, t0, started, name=f"{BUILD_THREAD}: {name}"
                    )
                )
            if name in FIRST_ROUNDS:  # its stage clears the caches first (see Builds)
                builds.lowering_may_go_on.wait(WAIT_S)
        for done in compiling:
            done.result()
    finally:  # a stage must never wait for a build that will not come
        for future in futures.values():
            if not future.done():
                future.set_result(dict(error="the background build stopped"))
    return record


def _compile_programs(name: str, lowered: list) -> tuple[list, list]:
    """(the compiled programs, their compile clocks). The first round's (init and chunk) compile
    side by side where the host has the cores: phase 1 waits for them. Later builds have time, and
    one program at a time keeps the compiles at compile_threads() + 1."""

    def one(program) -> tuple:
        with compile_clock() as clock:  # this thread's: the backend compile
            compiled = program.compile()
        return compiled, clock

    side_by_side = len(lowered) if compile_threads() > 1 and name in FIRST_ROUNDS else 1
    with cf.ThreadPoolExecutor(side_by_side, thread_name_prefix=f"{BUILD_THREAD}: {name}") as pool:
        compiled, clocks = zip(*pool.map(one, lowered))
    return list(compiled), list(clocks)


def _summed(*clocks) -> dict:
    """The compile_clock records of a build's lowering and its compiling, added up."""
    out: dict = {}
    for clock in clocks:
        for k, v in clock.as_dict().items():
            out[k] = out.get(k, 0) + v
    return out


def wait(builds: Builds | None, cfg_ppo, k: int, warm: bool) -> None:
    """Before a PPO stage: let a background build of its program finish, then clear JAX's
    in-process caches (unless another build is lowering: see Builds), so that the stage lowers its
    program as the build did."""
    _wait_for(builds, program_key(cfg_ppo, k, warm), f"its PPO program (K={k}, {cfg_ppo.num_envs} envs)")


def with_built(builds: Builds | None, trainer, fns: list, cfg_ppo, warm: bool):
    """`trainer` (of the rewards `fns`) calling the programs built for its stage in this process
    (Trainer.with_programs), after `wait`; the trainer itself where none were (another process, a
    failed build) or where its rewards are not the build's but for their numbers."""
    from maroesl_jax.ppo import reward_signature

    name, _ = (builds.futures.get(program_key(cfg_ppo, len(fns), warm)) if builds else None) or (None, None)
    programs = builds.programs.get(name) if name else None
    if not programs or builds.rewards.get(name) != reward_signature(fns):
        return trainer
    return trainer.with_programs(programs)


def wait_iql(builds: Builds | None, cfg_iql, rows: int, k: int) -> None:
    """`wait` before phase 2's learners first train (their data relabeled and on the device)."""
    _wait_for(builds, iql_key(cfg_iql, rows, k), f"its IQL program (K={k}, {rows} rows)")


def _wait_for(builds: Builds | None, key: tuple, what: str) -> None:
    if builds is None:
        return
    _, future = builds.futures.get(key, (None, None))
    if future is None:
        return
    if not future.done():
        from maroesl_jax.progress import waiting

        with waiting(f"[precompile] {what} is still being built"):
            try:
                future.result(timeout=WAIT_S)
            except cf.TimeoutError:
                return  # compile it here, as without the build
    if "error" in future.result():
        return  # nothing to match
    # A lowered program's text, and so its cache key, depends on what the process traced before
    # (nested functions are shared or emitted twice): after phases 1 and 2 the fine-tune's chunk
    # missed the cache that the early build filled (session 16, tiny preset), and from a cleared
    # cache it loads. The programs that later stages reload cost seconds. Never while a build
    # lowers (Builds): a stage that comes while one runs (a second SDS round of the first round's
    # program) lowers on warm caches instead, as without the builds.
    if builds.building.acquire(blocking=False):
        try:
            jax.clear_caches()
        finally:
            builds.building.release()


def after_first_chunk(builds: Builds | None, on_chunk: Callable | None) -> Callable | None:
    """A PPO stage's `on_chunk` that first lets the background thread go on to its next build:
    the stage's programs are lowered and running by then, whether or not they were the ones built
    (a candidate that failed to compile changes K)."""
    if builds is None:
        return on_chunk

    def chunk_done(iteration: int, metrics: dict, state) -> bool:
        release(builds)
        return bool(on_chunk(iteration, metrics, state)) if on_chunk is not None else False

    return chunk_done


def release(builds: Builds | None) -> None:
    """Let the background thread go on (see Builds): after a PPO stage's first chunk, or at its end
    when it ran none."""
    if builds is not None:
        builds.lowering_may_go_on.set()
