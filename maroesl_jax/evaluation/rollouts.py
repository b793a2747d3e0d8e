"""What a rollout measures, for the judge's rollouts and the final evaluation alike.

    task = task_for(spec_env, env, gait_spec)          # the env's task for a GaitSpec (or its default)
    dt = control_dt(env, spec_env, key, task)          # seconds per control step
    measured = measure_trajectory(traj, gait_spec, warmup_s)   # falls, episodes, speed, gait match
    summary = rollout_summary(traj, "c0", measured)            # what the judge sees (roles.RolloutSummary)

Trajectories are ppo.rollout's, time first ([T, n]), with the env's auto-reset: a fall starts a
new episode and shows as `terminated`. Everything here runs on the host (NumPy).
"""

from __future__ import annotations

from typing import Any

import jax
import numpy as np

from maroesl_jax.gait import GaitSpec
from maroesl_jax.ppo.envspec import EnvSpec
from maroesl_jax.ppo.rollout import Trajectory
from maroesl_jax.roles import RolloutSummary


def task_for(spec_env: EnvSpec, env: Any, gait: GaitSpec | None) -> Any:
    """The env's task for a GaitSpec (its command and gait clock: the env module's task_from_gait),
    or the env's default task when there is no spec or the module has no task_from_gait."""
    if gait is not None and spec_env.task_from_gait is not None:
        return spec_env.task_from_gait(gait)
    return spec_env.default_task(env)


def control_dt(env: Any, spec_env: EnvSpec, key: jax.Array, task: Any = None) -> float:
    """Seconds per control step: the env params' ctrl_dt (or dt), else the dt of a reset state."""
    params = getattr(env, "params", None)
    for name in ("ctrl_dt", "dt"):
        if isinstance(getattr(params, name, None), (int, float)):
            return float(getattr(params, name))
    task = spec_env.default_task(env) if task is None else task
    return float(np.asarray(jax.jit(spec_env.reset)(env, key, task).reward_state.dt))


def speed_vs_command(rs: Any, skip: int) -> tuple[float, float, float]:
    """Mean body-x speed and commanded speed after `skip` steps (over envs and steps), and the speed
    error |speed - command| / |command| (the absolute error when the command is 0)."""
    mean_v = float(np.asarray(rs.base_lin_vel)[skip:][..., 0].mean())
    cmd_v = float(np.asarray(rs.command)[skip:][..., 0].mean())
    err = abs(mean_v - cmd_v) / abs(cmd_v) if abs(cmd_v) > 1e-6 else abs(mean_v - cmd_v)
    return mean_v, cmd_v, float(err)


def _gait_per_env(contacts: np.ndarray, heights: np.ndarray, dt: float, spec: GaitSpec, discard_s: float):
    from maroesl_jax.rewards.gait_metrics import gait_match, gait_metrics

    out = []
    for i in range(contacts.shape[1]):
        try:
            m = gait_metrics(contacts[:, i], dt, foot_heights=heights[:, i], discard_s=discard_s)
        except ValueError:
            out.append(None)
            continue
        out.append((m, gait_match(m, spec)))
    return out


def measure_trajectory(traj: Trajectory, gait_spec: GaitSpec, warmup_s: float) -> dict:
    """Falls, episodes, speed and gait numbers of a rollout [T, n] (host side).

    warmup_s is left out of speed and gait numbers (at most all but the last step), not out of
    the falls. gait_match: the mean match score over envs whose gait could be measured (0 when
    none could); gait: env 0's GaitMetrics as a dict ({} when it could not be measured).
    """
    rs = traj.reward_state
    dt = float(np.asarray(rs.dt).reshape(-1)[0])
    term = np.asarray(traj.terminated, dtype=np.float64)
    done = np.asarray(traj.done, dtype=np.float64)
    t_len, n = term.shape
    skip = min(int(round(warmup_s / dt)), t_len - 1)
    mean_v, cmd_v, err = speed_vs_command(rs, skip)
    falls = int(term.sum())
    episodes = int(n + done[:-1].sum())  # every env starts one; each end but the last step starts another
    per_env = _gait_per_env(np.asarray(rs.foot_contact), np.asarray(rs.foot_height), dt, gait_spec, warmup_s)
    matches = [pe[1] for pe in per_env if pe is not None]
    return dict(
        dt=dt,
        falls=falls,
        episodes=episodes,
        fall_rate=falls / episodes,
        forward_speed=mean_v,
        commanded_speed=cmd_v,
        speed_error=err,
        gait_match=float(np.mean([m.score for m in matches])) if matches else 0.0,
        gait_class_fraction=float(np.mean([m.class_match for m in matches])) if matches else 0.0,
        gait=per_env[0][0].to_dict() if per_env[0] is not None else {},
    )


def roll_pitch(quat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Roll and pitch (rad) of (w, x, y, z) quaternions [..., 4]."""
    w, x, y, z = (np.asarray(quat, dtype=np.float64)[..., i] for i in range(4))
    roll = np.arctan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2.0 * (w * y - z * x), -1.0, 1.0))
    return roll, pitch


def rollout_summary(
    traj: Trajectory, candidate_id: str, measured: dict, grid: Any = None, env_index: int = 0
) -> RolloutSummary:
    """The judge's view of a rollout: env `env_index`'s traces, falls over all envs (`measured` is
    measure_trajectory's dict)."""
    rs = traj.reward_state
    roll, pitch = roll_pitch(np.asarray(rs.base_quat)[:, env_index])
    return RolloutSummary(
        candidate_id=candidate_id,
        contacts=np.asarray(rs.foot_contact)[:, env_index],
        dt=measured["dt"],
        base_height=np.asarray(rs.base_height)[:, env_index],
        roll=roll,
        pitch=pitch,
        falls=measured["falls"],
        episodes=measured["episodes"],
        forward_speed=measured["forward_speed"],
        grid=grid,
    )
