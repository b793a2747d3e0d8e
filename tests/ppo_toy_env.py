"""A tiny planar point-mass env with the Go2 env's API (maroesl_jax.env.go2), for fast PPO tests.

The "robot" is a point on the floor. Actions [12]: a[0], a[1] push the base forward/left
(velocity relaxes towards 2 * a); a[2:6] > 0 put the four "feet" on the ground; the rest only
move the "joints". Drifting sideways more than `drift_limit` m is a fall (terminated); the
time limit truncates. Every RewardState field is filled, so real reward code runs on it.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from maroesl_jax.env.reward_state import RewardState

ACTION_SIZE = 12
_OBS = 9
_PRIV = 12
_DEFAULT_POSE = jnp.array([0.0, 0.9, -1.8] * 4, jnp.float32)


@struct.dataclass
class EnvParams:
    dt: float = 0.05
    episode_length: int = 40
    drift_limit: float = 1.0
    damping: float = 0.8
    action_scale: float = 0.25


@struct.dataclass
class ToyEnv:
    gain: jax.Array  # [] velocity gain of the push actions (an array leaf, as mjx.Model has)
    params: EnvParams = struct.field(pytree_node=False)


@struct.dataclass
class Task:
    command_min: jax.Array  # [3]
    command_max: jax.Array  # [3]
    gait_hz: jax.Array  # []


@struct.dataclass
class EnvState:
    obs: jax.Array
    privileged_obs: jax.Array
    reward_state: RewardState
    done: jax.Array
    terminated: jax.Array
    truncated: jax.Array
    final_obs: jax.Array
    final_privileged_obs: jax.Array
    episode_step: jax.Array
    pos: jax.Array
    vel: jax.Array
    phase: jax.Array
    command: jax.Array
    task: Task
    rng: jax.Array


def make_env(params: EnvParams = EnvParams(), collision: str = "feet") -> ToyEnv:
    del collision
    return ToyEnv(gain=jnp.asarray(2.0, jnp.float32), params=params)


def obs_size(env: ToyEnv) -> int:
    return _OBS


def privileged_obs_size(env: ToyEnv) -> int:
    return _PRIV


def default_task(env: ToyEnv) -> Task:
    return Task(
        command_min=jnp.array([0.0, 0.0, 0.0]),
        command_max=jnp.array([1.0, 0.0, 0.0]),
        gait_hz=jnp.asarray(2.0),
    )


def task_from_gait(spec) -> Task:
    v = float(spec.forward_speed)
    return Task(
        command_min=jnp.array([v, 0.0, 0.0]),
        command_max=jnp.array([v, 0.0, 0.0]),
        gait_hz=jnp.asarray(float(spec.stride_hz)),
    )


def _observe(pos, vel, phase, command, last_action):
    ang = 2.0 * jnp.pi * phase
    obs = jnp.concatenate(
        [vel, pos[1:2], command[:2], jnp.stack([jnp.sin(ang), jnp.cos(ang)]), last_action[:2]]
    )
    priv = jnp.concatenate([obs, pos[0:1], command[2:3], jnp.linalg.norm(vel, keepdims=True)])
    return obs, priv


def _reward_state(
    env, pos, vel, action, last_action, contact, last_contact, air, ctime, command, phase, gait_hz
):
    p = env.params
    z3 = jnp.zeros(3)
    joint_pos = _DEFAULT_POSE + p.action_scale * jnp.clip(action, -1.0, 1.0)
    last_joint = _DEFAULT_POSE + p.action_scale * jnp.clip(last_action, -1.0, 1.0)
    foot_pos = jnp.stack(
        [
            jnp.array([pos[0] + dx, pos[1] + dy, 0.02])
            for dx, dy in ((0.19, 0.14), (0.19, -0.14), (-0.19, 0.14), (-0.19, -0.14))
        ]
    )
    return RewardState(
        base_pos=jnp.array([pos[0], pos[1], 0.3]),
        base_quat=jnp.array([1.0, 0.0, 0.0, 0.0]),
        base_lin_vel=jnp.array([vel[0], vel[1], 0.0]),
        base_ang_vel=z3,
        projected_gravity=jnp.array([0.0, 0.0, -1.0]),
        base_height=jnp.asarray(0.3),
        joint_pos=joint_pos,
        default_joint_pos=_DEFAULT_POSE,
        joint_vel=(joint_pos - last_joint) / p.dt,
        joint_lower=_DEFAULT_POSE - 1.5,
        joint_upper=_DEFAULT_POSE + 1.5,
        torque=jnp.zeros(12),
        action=action,
        last_action=last_action,
        foot_contact=contact,
        last_contact=last_contact,
        foot_force=50.0 * contact.astype(jnp.float32),
        foot_pos=foot_pos,
        foot_vel=jnp.zeros((4, 3)),
        foot_height=0.05 * (1.0 - contact.astype(jnp.float32)),
        air_time=air,
        contact_time=ctime,
        command=command,
        gait_phase=phase,
        gait_hz=gait_hz,
        dt=jnp.asarray(p.dt, jnp.float32),
    )


def reset(env: ToyEnv, key: jax.Array, task: Task | None = None) -> EnvState:
    task = default_task(env) if task is None else task
    k_cmd, k_pos, k_next = jax.random.split(key, 3)
    command = jax.random.uniform(k_cmd, (3,), minval=task.command_min, maxval=task.command_max)
    pos = jax.random.uniform(k_pos, (2,), minval=-0.1, maxval=0.1)
    vel = jnp.zeros(2)
    phase = jnp.zeros(())
    zero_a = jnp.zeros(ACTION_SIZE)
    contact = jnp.ones(4, bool)
    obs, priv = _observe(pos, vel, phase, command, zero_a)
    rs = _reward_state(
        env,
        pos,
        vel,
        zero_a,
        zero_a,
        contact,
        contact,
        jnp.zeros(4),
        jnp.zeros(4),
        command,
        phase,
        task.gait_hz,
    )
    zero = jnp.zeros(())
    return EnvState(
        obs=obs,
        privileged_obs=priv,
        reward_state=rs,
        done=zero,
        terminated=zero,
        truncated=zero,
        final_obs=obs,
        final_privileged_obs=priv,
        episode_step=jnp.zeros((), jnp.int32),
        pos=pos,
        vel=vel,
        phase=phase,
        command=command,
        task=task,
        rng=k_next,
    )


def step(env: ToyEnv, state: EnvState, action: jax.Array) -> EnvState:
    p = env.params
    a = jnp.clip(action, -1.0, 1.0)
    vel = p.damping * state.vel + (1.0 - p.damping) * env.gain * a[:2]  # steady state: gain * a
    pos = state.pos + vel * p.dt
    phase = jnp.mod(state.phase + state.task.gait_hz * p.dt, 1.0)
    last = state.reward_state
    contact = a[2:6] > 0.0
    was = last.foot_contact
    # Touchdown keeps the swing time for one step, lift-off keeps the stance time (RewardState doc).
    air = jnp.where(contact & was, 0.0, jnp.where(contact, last.air_time, last.air_time + p.dt))
    ctime = jnp.where(~contact & ~was, 0.0, jnp.where(~contact, last.contact_time, last.contact_time + p.dt))
    rs = _reward_state(
        env,
        pos,
        vel,
        action,
        last.action,
        contact,
        last.foot_contact,
        air,
        ctime,
        state.command,
        phase,
        state.task.gait_hz,
    )
    obs, priv = _observe(pos, vel, phase, state.command, action)
    episode_step = state.episode_step + 1
    terminated = (jnp.abs(pos[1]) > p.drift_limit).astype(jnp.float32)
    truncated = ((episode_step >= p.episode_length) & (terminated == 0)).astype(jnp.float32)
    done = jnp.maximum(terminated, truncated)
    stepped = state.replace(
        obs=obs,
        privileged_obs=priv,
        reward_state=rs,
        done=done,
        terminated=terminated,
        truncated=truncated,
        final_obs=obs,
        final_privileged_obs=priv,
        episode_step=episode_step,
        pos=pos,
        vel=vel,
        phase=phase,
    )
    fresh = reset(env, state.rng, state.task)
    # Auto-reset: the new episode's observations, the finished episode's reward state and flags.
    fresh = fresh.replace(
        reward_state=rs,
        done=done,
        terminated=terminated,
        truncated=truncated,
        final_obs=obs,
        final_privileged_obs=priv,
    )
    return jax.tree.map(lambda f, s: jnp.where(done > 0, f, s), fresh, stepped)
