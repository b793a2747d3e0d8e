"""Rewards on kinematic reference gaits: does a reward prefer the gait it is written for?

A check that costs no training. `reference_reward_states(spec)` turns the demo clips'
kinematic reference motion (env/reference_motion.py) into a RewardState batch, one
entry per control step: velocities by finite differences, actions as the joint offsets a PD
target would need, foot forces from the base's vertical acceleration shared over the stance
feet, torques zero (kinematics gives none). `reference_returns(fn, spec)` scores a reward on
every gait's reference, played at the spec's stride frequency and speed with only the foot
pattern changed, and on standing still. A reward for a trot that scores a pace, or a stand,
higher than a trot teaches the wrong thing, and this shows it before any GPU time is spent.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

from maroesl_jax.env import constants as C
from maroesl_jax.env.reward_state import RewardState
from maroesl_jax.gait import GAIT_DEFAULTS, GAIT_OFFSETS, GaitSpec
from maroesl_jax.treeutil import on_host_cpu

STAND = "stand"


def _joint_limits() -> tuple[np.ndarray, np.ndarray]:
    ranges = [(C.HIP_RANGE, C.FRONT_THIGH_RANGE, C.CALF_RANGE)] * 2 + [
        (C.HIP_RANGE, C.REAR_THIGH_RANGE, C.CALF_RANGE)
    ] * 2
    flat = np.array([r for leg in ranges for r in leg], dtype=np.float32)
    return flat[:, 0], flat[:, 1]


def _timers(contact: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """air_time / contact_time as the env keeps them: running in their phase, and on the step
    that ends it (touchdown / lift-off) still holding the whole phase, then 0."""
    air, stance = np.zeros(contact.shape), np.zeros(contact.shape)
    a, s = np.zeros(4), np.zeros(4)
    prev = contact[0]
    for i, c in enumerate(contact):
        touchdown, liftoff = c & ~prev, ~c & prev
        air[i] = np.where(~c | touchdown, a + dt, 0.0)
        stance[i] = np.where(c | liftoff, s + dt, 0.0)
        a, s = np.where(c, 0.0, a + dt), np.where(c, s + dt, 0.0)
        prev = c
    return air, stance


def _states(
    *,
    base_pos,
    quat,
    rot,
    rpy,
    joints,
    feet,
    contact,
    phase,
    spec: GaitSpec,
    command,
    dt: float,
    action_scale: float,
    skip: int,
) -> RewardState:
    """RewardState of a sampled motion (rot: body-to-world matrices), the first `skip` steps dropped."""
    grad = lambda x: np.gradient(x, dt, axis=0)  # noqa: E731
    v_world = grad(base_pos)
    a_z = grad(v_world[:, 2])
    to_body = lambda v: np.einsum("tji,tj->ti", rot, v)  # noqa: E731 - rot is body to world
    n_stance = contact.sum(axis=1, keepdims=True)
    total_force = C.TOTAL_MASS * np.maximum(C.GRAVITY + a_z, 0.0)[:, None]
    force = np.where(contact, total_force / np.maximum(n_stance, 1), 0.0)
    action = (joints - C.DEFAULT_JOINT_POS) / action_scale
    air, stance_t = _timers(contact, dt)
    lower, upper = _joint_limits()
    t = len(phase)
    tile = lambda x: np.broadcast_to(np.asarray(x, np.float32), (t, *np.shape(x)))  # noqa: E731
    values = dict(
        base_pos=base_pos,
        base_quat=quat,
        base_lin_vel=to_body(v_world),
        base_ang_vel=grad(np.unwrap(rpy, axis=0)),
        projected_gravity=to_body(np.broadcast_to([0.0, 0.0, -1.0], (t, 3))),
        base_height=base_pos[:, 2],
        joint_pos=joints,
        default_joint_pos=tile(C.DEFAULT_JOINT_POS),
        joint_vel=grad(joints),
        joint_lower=tile(lower),
        joint_upper=tile(upper),
        torque=np.zeros((t, 12)),
        action=action,
        last_action=np.concatenate([action[:1], action[:-1]]),
        foot_contact=contact,
        last_contact=np.concatenate([contact[:1], contact[:-1]]),
        foot_force=force,
        foot_pos=feet,
        foot_vel=grad(feet),
        foot_height=feet[..., 2] - C.FOOT_RADIUS,
        air_time=air,
        contact_time=stance_t,
        command=tile(command),
        gait_phase=phase,
        gait_hz=np.full(t, spec.stride_hz),
        dt=np.full(t, dt),
    )
    out = {}
    for k, v in values.items():
        v = np.asarray(v)[skip:]
        out[k] = jnp.asarray(v) if v.dtype == bool else jnp.asarray(v, jnp.float32)
    return RewardState(**out)


def reference_reward_states(
    spec: GaitSpec, seconds: float = 2.0, dt: float = 0.02, command=None, action_scale: float = 0.3
) -> RewardState:
    """RewardState batch [T] of the kinematic reference of `spec`, T = seconds / dt.

    One stride is simulated before the kept window so that timers and differences are settled.
    command: (vx, vy, yaw rate), default (spec.forward_speed, 0, 0).
    """
    from maroesl_jax.env.reference_motion import reference_motion, rpy_to_matrix

    skip = int(math.ceil(1.0 / (spec.stride_hz * dt)))
    n = skip + int(round(seconds / dt))
    t = (np.arange(n) - skip) * dt
    ref = reference_motion(spec, t)
    command = (spec.forward_speed, 0.0, 0.0) if command is None else command
    return _states(
        base_pos=ref.base_pos,
        quat=ref.base_quat,
        rot=rpy_to_matrix(ref.base_rpy),
        rpy=ref.base_rpy,
        joints=ref.joint_angles,
        feet=ref.foot_world,
        contact=ref.contact,
        phase=np.mod(t * spec.stride_hz, 1.0),
        spec=spec,
        command=command,
        dt=dt,
        action_scale=action_scale,
        skip=skip,
    )


def standing_reward_states(
    spec: GaitSpec, seconds: float = 2.0, dt: float = 0.02, command=None, action_scale: float = 0.3
) -> RewardState:
    """The robot standing still at spec.base_height in the default pose, the clock running."""
    from maroesl_jax.env.reference_motion import reference_motion

    n = int(round(seconds / dt))
    t = np.arange(n) * dt
    still = reference_motion(dataclasses.replace(spec, forward_speed=0.0, foot_clearance=0.0), t[:1])
    feet = np.broadcast_to(still.foot_world[0], (n, 4, 3)).copy()
    feet[..., 2] = C.FOOT_RADIUS
    base = np.zeros((n, 3))
    base[:, 2] = spec.base_height
    command = (spec.forward_speed, 0.0, 0.0) if command is None else command
    return _states(
        base_pos=base,
        quat=np.broadcast_to([1.0, 0.0, 0.0, 0.0], (n, 4)),
        rot=np.broadcast_to(np.eye(3), (n, 3, 3)),
        rpy=np.zeros((n, 3)),
        joints=np.broadcast_to(C.DEFAULT_JOINT_POS, (n, 12)),
        feet=feet,
        contact=np.ones((n, 4), bool),
        phase=np.mod(t * spec.stride_hz, 1.0),
        spec=spec,
        command=command,
        dt=dt,
        action_scale=action_scale,
        skip=0,
    )


def pattern_spec(spec: GaitSpec, gait: str) -> GaitSpec:
    """`spec` with the foot pattern (offsets, duty) of another named gait."""
    return dataclasses.replace(spec, name=gait, offsets=GAIT_OFFSETS[gait], duty=GAIT_DEFAULTS[gait]["duty"])


def reference_returns(
    reward_fn,
    spec: GaitSpec,
    gaits=("trot", "pace", "bound", "pronk", "walk"),
    seconds: float = 2.0,
    dt: float = 0.02,
) -> dict[str, float]:
    """Reward per second of `reward_fn` on the reference of `spec` itself (key spec.name), of
    each other gait (spec's clock and speed, that gait's foot pattern and duty), and of standing
    still (key "stand"), all under spec's command."""
    command = (spec.forward_speed, 0.0, 0.0)
    specs = {g: pattern_spec(spec, g) for g in gaits if g != spec.name}
    specs[spec.name] = spec
    # On the host's CPU: on a GPU these few hundred small arrays and one small program would each
    # compile kernels, beside the training's builds.
    with on_host_cpu():
        cases = {name: reference_reward_states(s, seconds, dt, command=command) for name, s in specs.items()}
        cases[STAND] = standing_reward_states(spec, seconds, dt)
        batch = jax.tree.map(lambda *xs: jnp.stack(xs), *cases.values())  # [cases, T]: one program
        constants = getattr(getattr(reward_fn, "constants", None), "vector", np.zeros(0, np.float32))
        totals = np.asarray(_case_totals(reward_fn, jnp.asarray(constants), batch))
    return {name: float(totals[i].sum() / seconds) for i, name in enumerate(cases)}


@functools.partial(jax.jit, static_argnums=0)
def _case_totals(reward_fn, constants, batch: RewardState):
    """[cases, T] reward of every case in one jitted program. Run eagerly, a reward is dozens of
    small programs (182 compiles for three candidates' checks, none of them in the persistent
    cache); a compiled reward reads its module floats from `constants`, so one template's
    rewards for two skills share this program."""
    call = reward_fn.call_with if len(constants) else lambda _, s: reward_fn(s)
    return jax.vmap(lambda s: call(constants, s)[0])(batch)
