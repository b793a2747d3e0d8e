"""The final evaluation of one policy in MJX: falls, speed against the command, trunk height, gait.

    report = evaluate(policy, env, key, gait_spec=GaitSpec.for_gait("trot"))
    report, traj = evaluate(policy, env, key, gait_spec=gait_spec, n_episodes=10, episode_s=20.0,
                            return_trajectory=True)     # and the rollout [T, n], on the host

The final stage of `learn` and `baseline-sds`, `maroesl eval`, and the benchmarks' evaluations
use it. The episodes run in parallel envs with the env's auto-reset (ppo.rollout); the task and
the control step are found as for the judge's rollouts (evaluation.rollouts).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import jax
import numpy as np

from maroesl_jax.env.reward_state import RewardState
from maroesl_jax.evaluation.rollouts import control_dt, speed_vs_command, task_for
from maroesl_jax.gait import majority_gait
from maroesl_jax.ppo.envspec import EnvSpec, env_spec as _env_spec
from maroesl_jax.ppo.networks import Policy
from maroesl_jax.ppo.rollout import Trajectory, rollout
from maroesl_jax.treeutil import raw_key


@dataclasses.dataclass
class EvalReport:
    """Outcome of `evaluate`. Speeds in m/s; gait fields are None when no GaitSpec was given."""

    episodes: int
    episode_s: float
    falls: int  # terminations (falls) over all episodes
    fall_free_episodes: int
    mean_forward_speed: float  # body-x speed, mean over envs and steps after the warm-up
    commanded_speed: float
    speed_error: float  # |mean speed - command| / |command| (absolute error when the command is 0)
    mean_lateral_speed: float
    # trunk height above the floor after the warm-up, m, fall steps left out: a crouch (the
    # session-3 pronk) shows here
    base_height_mean: float | None = None
    base_height_p10: float | None = None
    gait: dict | None = None  # majority gait class and mean stride_hz, duty, errors over episodes
    gait_per_episode: list | None = None  # {"metrics": GaitMetrics dict, "match": GaitMatch dict} per episode
    gait_score: float | None = None  # mean gait_match score in [0, 1]
    gait_match_fraction: float | None = None  # fraction of episodes classified as spec.name
    phase_offset_error: float | None = None  # mean phase-offset error vs the spec (cycles, 0..0.5)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def _gait_summary(rs: RewardState, skip: int, dt: float, spec: Any, report: EvalReport) -> None:
    from maroesl_jax.rewards.gait_metrics import gait_match, gait_metrics

    contacts = np.asarray(rs.foot_contact)[skip:]
    heights = np.asarray(rs.foot_height)[skip:]
    per_episode = []
    for i in range(contacts.shape[1]):
        m = gait_metrics(contacts[:, i], dt, foot_heights=heights[:, i], discard_s=0.0)
        per_episode.append(dict(metrics=m.to_dict(), match=gait_match(m, spec).to_dict()))
    classes = [p["metrics"]["gait"] for p in per_episode]
    report.gait_per_episode = per_episode
    report.gait_score = float(np.mean([p["match"]["score"] for p in per_episode]))
    report.gait_match_fraction = float(np.mean([p["match"]["class_match"] for p in per_episode]))
    report.phase_offset_error = float(np.mean([p["match"]["phase_error"] for p in per_episode]))
    report.gait = dict(
        majority_class=majority_gait(classes),
        stride_hz=float(np.mean([p["metrics"]["stride_hz"] for p in per_episode])),
        duty=float(np.mean([np.mean(p["metrics"]["duty"]) for p in per_episode])),
        aerial_fraction=float(np.mean([p["metrics"]["aerial_fraction"] for p in per_episode])),
        periodic_fraction=float(np.mean([p["metrics"]["periodic"] for p in per_episode])),
        duty_error=float(np.mean([p["match"]["duty_error"] for p in per_episode])),
        frequency_error=float(np.mean([p["match"]["frequency_error"] for p in per_episode])),
    )


def evaluate(
    policy: Policy,
    env: Any,
    key: jax.Array,
    gait_spec: Any = None,
    task: Any = None,
    n_episodes: int = 10,
    episode_s: float = 20.0,
    warmup_s: float = 1.0,
    env_spec: EnvSpec | Any = None,
    deterministic: bool = True,
    return_trajectory: bool = False,
) -> EvalReport | tuple[EvalReport, Trajectory]:
    """Falls in n_episodes x episode_s, forward speed vs command, gait metrics (gait_spec: GaitSpec).

    The episodes run in parallel envs. Without a task, one is built from gait_spec
    (evaluation.rollouts.task_for: the env module's task_from_gait) or the env default. The first
    warmup_s seconds are left out of speed and gait statistics (the start from standing; at most
    half of each episode), not out of the fall count. return_trajectory: also return the rollout
    ([T, n_episodes], on the host), e.g. for plots and videos without compiling a second rollout.
    """
    spec_env = _env_spec(env_spec)
    task = task_for(spec_env, env, gait_spec) if task is None else task
    key = raw_key(key)
    dt = control_dt(env, spec_env, key, task)
    T = int(math.ceil(episode_s / dt))
    traj = rollout(policy, env, n_episodes, T, key, task=task, deterministic=deterministic, env_spec=spec_env)
    rs = traj.reward_state
    term = np.asarray(traj.terminated)
    skip = min(int(round(warmup_s / dt)), T // 2)  # short episodes keep at least half of their steps
    mean_v, cmd_v, err = speed_vs_command(rs, skip)
    report = EvalReport(
        episodes=n_episodes,
        episode_s=T * dt,
        falls=int(term.sum()),
        fall_free_episodes=int((term.sum(axis=0) == 0).sum()),
        mean_forward_speed=mean_v,
        commanded_speed=cmd_v,
        speed_error=err,
        mean_lateral_speed=float(np.asarray(rs.base_lin_vel)[skip:][..., 1].mean()),
    )
    height, standing = np.asarray(rs.base_height)[skip:], term[skip:] == 0
    height = height[standing] if standing.any() else height
    report.base_height_mean, report.base_height_p10 = float(height.mean()), float(np.percentile(height, 10))
    if gait_spec is not None:
        _gait_summary(rs, skip, dt, gait_spec, report)
    return (report, jax.device_get(traj)) if return_trajectory else report
