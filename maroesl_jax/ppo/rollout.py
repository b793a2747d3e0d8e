"""Policy rollouts (for gait metrics, rendering, the judge) and the standard evaluation.

    traj = rollout(policy, env, n_envs=10, T=1000, key=key, task=task)
    report = evaluate(policy, env, key, spec=GaitSpec.for_gait("trot"))

Rollouts run the env's own auto-reset, so an env that falls starts a new episode and the
fall shows as `terminated`. `qpos_from_trajectory` gives MuJoCo qpos [T, n, 19] for rendering
(free joint: base_pos, base_quat; then the 12 joints FL, FR, RL, RR x (hip, thigh, calf)).
"""

from __future__ import annotations

import dataclasses
import math
from functools import partial
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from maroesl_jax.env.reward_state import RewardState
from maroesl_jax.gait import majority_gait
from maroesl_jax.ppo.envspec import EnvSpec, env_spec as _env_spec
from maroesl_jax.ppo.networks import Policy, policy_distribution


@struct.dataclass
class Trajectory:
    """A batch of rollouts, time first: [T, n, ...].

    obs, privileged_obs: observations the actions were taken at; action: what the env got;
    reward_state: RewardState after each step (before an auto-reset); done / terminated /
    truncated: episode-end flags; reward: reward_fn's total when one was given, else None.
    """

    obs: jax.Array
    privileged_obs: jax.Array
    action: jax.Array
    reward_state: RewardState
    done: jax.Array
    terminated: jax.Array
    truncated: jax.Array
    reward: jax.Array | None = None


@partial(jax.jit, static_argnames=("n_envs", "T", "deterministic", "spec", "reward_fn", "action_clip"))
def _rollout(policy: Policy, env: Any, key: jax.Array, task: Any, *, n_envs: int, T: int, deterministic: bool,
             spec: EnvSpec, reward_fn: Callable | None, action_clip: float | None) -> Trajectory:
    k_reset, k_act = jax.random.split(key)
    state = jax.vmap(spec.reset, in_axes=(None, 0, None))(env, jax.random.split(k_reset, n_envs), task)
    v_step = jax.vmap(spec.step, in_axes=(None, 0, 0))

    def body(st, k):
        mean, log_std = policy_distribution(policy, st.obs)
        action = mean if deterministic else mean + jnp.exp(log_std) * jax.random.normal(k, mean.shape)
        if action_clip is not None:
            action = jnp.clip(action, -action_clip, action_clip)
        nxt = v_step(env, st, action)
        reward = None if reward_fn is None else reward_fn(nxt.reward_state)[0]
        out = Trajectory(obs=st.obs, privileged_obs=st.privileged_obs, action=action, reward_state=nxt.reward_state,
                         done=nxt.done, terminated=nxt.terminated, truncated=nxt.truncated, reward=reward)
        return nxt, out

    _, traj = jax.lax.scan(body, state, jax.random.split(k_act, T))
    return traj


def rollout(policy: Policy, env: Any, n_envs: int, T: int, key: jax.Array, task: Any = None,
            deterministic: bool = True, spec: EnvSpec | Any = None, reward_fn: Callable | None = None,
            action_clip: float | None = None) -> Trajectory:
    """Run `n_envs` envs for `T` control steps with `policy` (mean action if deterministic).

    task: a Task (default: the env's default task); spec: EnvSpec or env module (default Go2);
    reward_fn: optional batched reward fn whose total is stored in traj.reward.
    One compile per (env, n_envs, T, deterministic, reward_fn) combination.
    """
    spec = _env_spec(spec)
    if n_envs < 1 or T < 1:
        raise ValueError(f"rollout needs n_envs >= 1 and T >= 1, got {n_envs}, {T}")
    task = spec.default_task(env) if task is None else task
    key = jnp.asarray(key)
    if jnp.issubdtype(key.dtype, jax.dtypes.prng_key):
        key = jax.random.key_data(key)
    return _rollout(policy, env, key, task, n_envs=n_envs, T=T, deterministic=deterministic, spec=spec,
                    reward_fn=reward_fn, action_clip=action_clip)


def qpos_from_trajectory(traj: Trajectory) -> np.ndarray:
    """MuJoCo qpos [T, n, 19] (base_pos, base_quat w-x-y-z, 12 joints) for rendering."""
    rs = traj.reward_state
    return np.concatenate([np.asarray(rs.base_pos), np.asarray(rs.base_quat), np.asarray(rs.joint_pos)], axis=-1)


# --- evaluation ------------------------------------------------------------------------------------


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


def _control_dt(env: Any, spec: EnvSpec, key: jax.Array, task: Any) -> float:
    params = getattr(env, "params", None)
    for name in ("ctrl_dt", "dt"):
        if isinstance(getattr(params, name, None), (int, float)):
            return float(getattr(params, name))
    state = jax.jit(spec.reset)(env, key, spec.default_task(env) if task is None else task)
    return float(np.asarray(state.reward_state.dt))


def evaluate(policy: Policy, env: Any, key: jax.Array, spec: Any = None, task: Any = None, n_episodes: int = 10,
             episode_s: float = 20.0, warmup_s: float = 1.0, env_spec: EnvSpec | Any = None,
             deterministic: bool = True, return_trajectory: bool = False
             ) -> EvalReport | tuple[EvalReport, Trajectory]:
    """Falls in n_episodes x episode_s, forward speed vs command, gait metrics (spec: GaitSpec).

    The episodes run in parallel envs. Without a task, one is built from spec
    (env module's task_from_gait) or the env default. The first warmup_s seconds are left out
    of speed and gait statistics (the start from standing; at most half of each episode), not
    out of the fall count. return_trajectory: also return the rollout ([T, n_episodes], on the
    host), e.g. for plots and videos without compiling a second rollout.
    """
    spec_env = _env_spec(env_spec)
    if task is None and spec is not None and spec_env.task_from_gait is not None:
        task = spec_env.task_from_gait(spec)
    key = jnp.asarray(key)
    if jnp.issubdtype(key.dtype, jax.dtypes.prng_key):
        key = jax.random.key_data(key)
    dt = _control_dt(env, spec_env, key, task)
    T = int(math.ceil(episode_s / dt))
    traj = rollout(policy, env, n_episodes, T, key, task=task, deterministic=deterministic, spec=spec_env)
    rs = traj.reward_state
    term = np.asarray(traj.terminated)
    skip = min(int(round(warmup_s / dt)), T // 2)  # short episodes keep at least half of their steps
    vel = np.asarray(rs.base_lin_vel)[skip:]
    cmd = np.asarray(rs.command)[skip:]
    mean_v = float(vel[..., 0].mean())
    cmd_v = float(cmd[..., 0].mean())
    err = abs(mean_v - cmd_v) / abs(cmd_v) if abs(cmd_v) > 1e-6 else abs(mean_v - cmd_v)
    report = EvalReport(episodes=n_episodes, episode_s=T * dt, falls=int(term.sum()),
                        fall_free_episodes=int((term.sum(axis=0) == 0).sum()), mean_forward_speed=mean_v,
                        commanded_speed=cmd_v, speed_error=float(err), mean_lateral_speed=float(vel[..., 1].mean()))
    height, standing = np.asarray(rs.base_height)[skip:], term[skip:] == 0
    height = height[standing] if standing.any() else height
    report.base_height_mean, report.base_height_p10 = float(height.mean()), float(np.percentile(height, 10))
    if spec is not None:
        _gait_summary(rs, skip, dt, spec, report)
    return (report, jax.device_get(traj)) if return_trajectory else report
