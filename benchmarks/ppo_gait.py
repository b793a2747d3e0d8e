"""Train gaits from the built-in reward templates with our PPO, then evaluate them.

    python benchmarks/ppo_gait.py --gait trot                  # GPU: 4096 envs, up to 5 minutes
    python benchmarks/ppo_gait.py --gait bound --iterations 1500 --run-dir runs/bound
    python benchmarks/ppo_gait.py --gait trot,bound,pronk --iterations 700 --run-dir runs/gaits
    python benchmarks/ppo_gait.py --gait trot --tiny           # CPU smoke run
    python benchmarks/ppo_gait.py --gait pronk,pronk_tight=pronk \
        --reward pronk_tight=benchmarks/rewards/pronk_tight_tracking.py   # template vs a variant

Several comma-separated gaits train as one population (one jitted program, K = number of
gaits, --num-envs envs each, every candidate with its own reward, gait clock and command);
each gait then gets its own evaluation and JSON line, and the training time is the shared one.

A population member is GAIT or LABEL=GAIT (the same gait twice needs labels); --reward
LABEL=FILE gives it a reward source file (`maroesl reward-template GAIT` prints one to edit).
Default reward: rewards.templates.reward_source(GaitSpec.for_gait(gait)) compiled with compile_reward;
task: env.go2.task_from_gait(spec) (fixed forward command, gait clock at the spec's frequency).
Training env: feet-only Go2 with domain randomization (EnvParams defaults). Evaluation: 10 x 20 s
episodes with the deterministic policy on the same env without randomization and noise
(and, with --eval-randomized, also with them). Pass criteria (issue 4): no falls, majority gait
class = the gait, phase-offset error < 0.1 cycle, forward speed within 20 % of the command,
training under 5 minutes. Progress goes to stderr; one JSON line to stdout.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import os
import sys
import time

import jax


def _rate(result, trainer, train_s: float) -> int | None:
    """Env steps/s over the chunks after the first (which holds the compile)."""
    first_steps = trainer.env_steps_per_iteration() * trainer.cfg.chunk_iters
    rest_s = train_s - (result.first_chunk_s or 0.0)
    rest_steps = len(result.metrics.get("loss", [])) * trainer.env_steps_per_iteration() - first_steps
    return round(rest_steps / rest_s) if rest_steps > 0 and rest_s > 0 else None


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument(
        "--gait",
        default="trot",
        help="trot, pace, bound, pronk or walk; several comma-separated "
        "gaits train as one population; LABEL=GAIT names a member",
    )
    ap.add_argument(
        "--reward",
        action="append",
        default=[],
        metavar="LABEL=FILE",
        help="reward source file for one member instead of its template (repeatable)",
    )
    ap.add_argument("--num-envs", type=int, default=4096, help="envs per gait")
    ap.add_argument("--iterations", type=int, default=1000, help="PPO iterations (multiple of --chunk-iters)")
    ap.add_argument("--chunk-iters", type=int, default=10)
    ap.add_argument("--unroll", type=int, default=24)
    ap.add_argument(
        "--max-minutes", type=float, default=5.0, help="stop training after this wall time (0: off)"
    )
    ap.add_argument("--termination-penalty", type=float, default=None, help="override PPOConfig's default")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--run-dir", default=None, help="checkpoints, metrics, and the final policy go here")
    ap.add_argument("--eval-episodes", type=int, default=10)
    ap.add_argument("--episode-s", type=float, default=20.0)
    ap.add_argument(
        "--eval-randomized", action="store_true", help="also evaluate with randomization and noise on"
    )
    ap.add_argument("--no-randomization", action="store_true", help="train without domain randomization")
    ap.add_argument(
        "--init",
        default=None,
        metavar="POLICY_DIR",
        help="warm start every candidate from a saved policy (actor and obs normalizer)",
    )
    ap.add_argument("--tiny", action="store_true", help="CPU smoke sizes")
    args = ap.parse_args(argv)
    from maroesl_jax.compile_cache import enable_compilation_cache

    enable_compilation_cache()  # rebuilt programs load from disk instead of compiling again

    from maroesl_jax.env import go2
    from maroesl_jax.env.params import EnvParams, no_randomization, nominal_dynamics
    from maroesl_jax.gait import GaitSpec
    from maroesl_jax.evaluation.final_eval import evaluate
    from maroesl_jax.ppo import NetworkConfig, PPOConfig, make_train, run, save_policy
    from maroesl_jax.ppo.checkpoint import load_policy
    from maroesl_jax.rewards import compile_reward, reward_source

    members = [item.partition("=") for item in args.gait.split(",")]
    labels = [label for label, _, _ in members]
    try:
        specs = [GaitSpec.for_gait(gait or label) for label, _, gait in members]
    except ValueError as e:
        ap.error(f"--gait {args.gait}: {e}")
    if "" in labels:
        ap.error(f"--gait {args.gait}: an empty member or label")
    if len(set(labels)) != len(labels):
        ap.error(f"--gait lists a member twice: {args.gait} (name repeats LABEL=GAIT)")
    reward_files = dict(item.partition("=")[::2] for item in args.reward)
    if set(reward_files) - set(labels) or "" in reward_files.values():
        ap.error(f"--reward takes LABEL=FILE with LABEL one of {labels}, got {args.reward}")
    overrides = {}
    if args.termination_penalty is not None:
        overrides["termination_penalty"] = args.termination_penalty
    if args.tiny:
        cfg = PPOConfig.tiny(
            num_envs=8, unroll_length=8, num_iterations=2, chunk_iters=2, checkpoint_every=2, **overrides
        )
        args.eval_episodes, args.episode_s = 2, 1.0
    else:
        cfg = PPOConfig(
            num_envs=args.num_envs,
            unroll_length=args.unroll,
            num_iterations=args.iterations,
            chunk_iters=args.chunk_iters,
            checkpoint_every=max(args.iterations // 4, args.chunk_iters),
            network=NetworkConfig(),
            **overrides,
        )
    init_policy = load_policy(args.init)[0] if args.init else None
    if init_policy is not None:
        cfg = dataclasses.replace(cfg, network=init_policy.net)
    # The env's own default task is unused: every candidate gets its gait's task.
    params = EnvParams(gait_hz=specs[0].stride_hz)
    if args.no_randomization:
        params = no_randomization(params)
    tasks = [go2.task_from_gait(spec) for spec in specs]
    sources = []
    for label, spec in zip(labels, specs):
        if label in reward_files:
            try:
                with open(reward_files[label], encoding="utf-8") as f:
                    sources.append(f.read())
            except OSError as e:
                ap.error(f"--reward {label}: cannot read {reward_files[label]}: {e.strerror}")
        else:
            sources.append(reward_source(spec))

    with contextlib.redirect_stdout(sys.stderr):
        t_setup = time.perf_counter()
        rewards = [compile_reward(source, isolate=not args.tiny) for source in sources]
        env = go2.make_env(params)
        trainer = make_train(cfg, env, rewards, go2)
        setup_s = time.perf_counter() - t_setup
        t_start = time.perf_counter()

        def budget(it, metrics, state):
            return args.max_minutes > 0 and time.perf_counter() - t_start > 60.0 * args.max_minutes

        meta = (
            dict(gait=specs[0].to_dict(), reward_source=sources[0])
            if len(specs) == 1
            else dict(gaits=[s.to_dict() for s in specs], labels=labels, reward_sources=sources)
        )
        result = run(
            trainer,
            jax.random.PRNGKey(args.seed),
            run_dir=args.run_dir,
            tasks=tasks,
            on_chunk=budget,
            metadata=dict(meta, init=args.init),
            warm_start=init_policy,
        )
        train_s = time.perf_counter() - t_start
        eval_env = go2.make_env(nominal_dynamics(params))  # nominal physics, drawn starts
        reports = []
        for k, (label, spec, task) in enumerate(zip(labels, specs, tasks)):
            policy = trainer.policy(result.state, k)
            if args.run_dir:
                name = f"policy_{label}"
                # What the sim-to-sim check and `maroesl export` read back (evaluation/export.py).
                save_policy(
                    os.path.join(args.run_dir, name),
                    policy,
                    metadata=dict(
                        gait_spec=spec.to_dict(),
                        env_params=dataclasses.asdict(go2.params_for_gait(params, spec)),
                    ),
                )
            t_eval = time.perf_counter()
            clean = evaluate(
                policy,
                eval_env,
                jax.random.PRNGKey(args.seed + 1),
                gait_spec=spec,
                task=task,
                n_episodes=args.eval_episodes,
                episode_s=args.episode_s,
                env_spec=go2,
            )
            randomized = None
            if args.eval_randomized:
                randomized = evaluate(
                    policy,
                    env,
                    jax.random.PRNGKey(args.seed + 2),
                    gait_spec=spec,
                    task=task,
                    n_episodes=args.eval_episodes,
                    episode_s=args.episode_s,
                    env_spec=go2,
                )
            reports.append((clean, randomized, time.perf_counter() - t_eval))

    for k, (spec, (clean, randomized, eval_s)) in enumerate(zip(specs, reports)):
        out = _report(cfg, trainer, result, spec, k, labels, clean, randomized, train_s, setup_s, eval_s)
        if labels[k] in reward_files:
            out.update(reward_file=reward_files[labels[k]], reward_weights=None)
        print(json.dumps(out))
    return 0


def _summary(rep) -> dict:
    d = rep.to_dict()
    d.pop("gait_per_episode", None)
    return d


def _report(cfg, trainer, result, spec, k, labels, clean, randomized, train_s, setup_s, eval_s) -> dict:
    """One gait's JSON line; training numbers are the population's, evaluation is this gait's."""
    from maroesl_jax.rewards.templates import default_weights

    last = {
        name: float(v[-10:, k].mean())
        for name, v in result.metrics.items()
        if name in ("episode_return", "episode_length", "fall_rate", "step_reward", "lr", "kl", "entropy")
    }
    gait_class = (clean.gait or {}).get("majority_class")
    checks = dict(
        no_falls=clean.falls == 0,
        gait_class_ok=gait_class == spec.name,
        phase_error_ok=clean.phase_offset_error is not None and clean.phase_offset_error < 0.1,
        speed_ok=clean.speed_error <= 0.2,
        under_5_min=train_s < 300.0,
    )
    out = dict(
        benchmark="ppo_gait",
        gait=spec.name,
        label=labels[k],
        device=str(jax.devices()[0].device_kind),
        backend=jax.default_backend(),
        num_envs=cfg.num_envs,
        iterations=result.iterations,
        population=labels,
        env_steps=result.env_steps // len(labels),
        env_steps_all_candidates=result.env_steps,
        train_s=round(train_s, 1),
        train_minutes=round(train_s / 60.0, 2),
        first_chunk_s=round(result.first_chunk_s or 0.0, 1),
        setup_s=round(setup_s, 1),
        eval_s=round(eval_s, 1),
        steps_per_s_after_compile=_rate(result, trainer, train_s),
        final_training=last,
        eval=_summary(clean),
        eval_randomized=_summary(randomized) if randomized else None,
        checks=checks,
        passed=all(checks.values()),
        termination_penalty=cfg.termination_penalty,
        # The --max-minutes budget may stop a run early; the checks above are issue 4's bar.
        completed=result.iterations >= cfg.num_iterations,
        reward_weights=default_weights(spec).terms(),
    )
    return out


if __name__ == "__main__":
    sys.exit(main())
