"""The Go2 locomotion environment on MJX, as pure functions of one env.

    env = make_env(EnvParams())
    state = reset(env, key)              # one env; jax.vmap for a batch
    state = step(env, state, action)     # auto-resets inside when the episode ends

Rewards are not computed here: `state.reward_state` is what reward code reads, so one
physics step can serve K candidate rewards. PD torques are computed here, at sim_dt,
so gains and motor strength can be randomized per env.

Auto-reset swaps in the env's cached initial `mjx.Data` with fresh noise on qpos/qvel
(instead of running mjx.forward every step under vmap); every derived field of the
data is recomputed by the next mjx.step.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import sys

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct

# mujoco.mjx prints "Failed to import warp" / "mujoco_warp" to stdout at import: notes on an optional
# GPU backend we never use. Stdout is where our commands print JSON, so they are dropped; anything
# else it prints goes to stderr.
_mjx_notes = io.StringIO()
with contextlib.redirect_stdout(_mjx_notes):
    from mujoco import mjx
for _line in _mjx_notes.getvalue().splitlines():
    if not _line.startswith(("Failed to import warp", "Failed to import mujoco_warp")):
        print(_line, file=sys.stderr)
# mjx 3.16 has no public reader of contact forces (its public API exports jac, not support.contact_force*).
from mujoco.mjx._src.support import contact_force_dim

from maroesl_jax.env import constants as c
from maroesl_jax.env.body_clearance import BodyShapes, body_on_floor, body_shapes
from maroesl_jax.env.go2_model import load_mj_model
from maroesl_jax.env.math import quat_rotate_inverse
from maroesl_jax.env.params import EnvParams
from maroesl_jax.env.reward_state import RewardState
from maroesl_jax.treeutil import StaticArray

ACTION_SIZE = c.ACTION_SIZE
POLICY_OBS_LAYOUT = (
    ("projected_gravity", 3),
    ("base_ang_vel", 3),
    ("joint_pos_minus_default", 12),
    ("joint_vel", 12),
    ("last_action", 12),
    ("command", 3),
    ("gait_clock_sin_cos", 2),
)
PRIVILEGED_EXTRA_LAYOUT = (
    ("base_lin_vel", 3),
    ("base_height", 1),
    ("foot_contact", 4),
    ("foot_height", 4),
    ("air_time", 4),
    ("foot_vel_xy", 8),
    ("dr_params", 10),
)
OBS_SIZE = sum(n for _, n in POLICY_OBS_LAYOUT)
# step shows the policy the action it just applied (RewardState.action): the observation at
# control step k holds a_{k-1}. The deploy spec and the CPU loop follow this; tests/test_sim2sim.py
# checks it against the env.
LAST_ACTION_LAG = 1
PRIVILEGED_OBS_SIZE = OBS_SIZE + sum(n for _, n in PRIVILEGED_EXTRA_LAYOUT)


@struct.dataclass
class Task:
    """What an episode is asked to do; arrays so that candidates can differ under vmap."""

    command_min: jax.Array  # [3] vx, vy, yaw rate
    command_max: jax.Array  # [3]
    gait_hz: jax.Array  # [] gait-clock frequency


@struct.dataclass
class DomainSample:
    """One env's randomized physics, drawn at reset."""

    friction: jax.Array  # []
    base_mass_offset: jax.Array  # [] kg
    com_offset: jax.Array  # [3] m
    link_mass_scale: jax.Array  # []
    kp_scale: jax.Array  # []
    kd_scale: jax.Array  # []
    motor_strength: jax.Array  # []
    latency: jax.Array  # [] bool: act with one control step of delay

    def as_vector(self) -> jax.Array:
        return jnp.concatenate(
            [
                jnp.stack([self.friction, self.base_mass_offset]),
                self.com_offset,
                jnp.stack(
                    [
                        self.link_mass_scale,
                        self.kp_scale,
                        self.kd_scale,
                        self.motor_strength,
                        self.latency.astype(jnp.float32),
                    ]
                ),
            ]
        )


@struct.dataclass
class EnvState:
    data: mjx.Data
    obs: jax.Array  # [OBS_SIZE] policy observation (noisy)
    privileged_obs: jax.Array  # [PRIVILEGED_OBS_SIZE] critic observation (clean)
    final_obs: jax.Array  # obs before an auto-reset (== obs when not done)
    final_privileged_obs: jax.Array
    reward_state: RewardState
    done: jax.Array  # float32: the episode ended at this step
    terminated: jax.Array  # float32: ended by a fall
    truncated: jax.Array  # float32: ended by the time limit
    episode_step: jax.Array  # int32
    task: Task
    command: jax.Array  # [3]
    gait_phase: jax.Array  # []
    last_action: jax.Array  # [12] policy action of the previous step
    last_contact: jax.Array  # [4] bool
    air_time: jax.Array  # [4]
    contact_time: jax.Array  # [4]
    domain: DomainSample
    key: jax.Array


@struct.dataclass
class Go2Env:
    """The compiled model plus static configuration. Pass it to reset/step; it is a pytree."""

    model: mjx.Model
    init_data: mjx.Data
    params: EnvParams = struct.field(pytree_node=False)
    foot_geom_ids: tuple = struct.field(pytree_node=False)
    foot_site_ids: tuple = struct.field(pytree_node=False)
    foot_body_ids: tuple = struct.field(pytree_node=False)
    contact_foot_mask: StaticArray = struct.field(pytree_node=False)  # [ncon, 4]
    contact_illegal_mask: StaticArray = struct.field(pytree_node=False)  # [ncon] base/thigh-floor pairs
    contact_dims: tuple = struct.field(pytree_node=False)
    body_shapes: BodyShapes = struct.field(pytree_node=False)  # full model's trunk/hip/thigh geoms


def make_env(params: EnvParams | None = None, mj_model: mujoco.MjModel | None = None) -> Go2Env:
    """Build the env for params.collision ("feet" for training, "full" for evaluation)."""
    params = params or EnvParams()
    m = mj_model if mj_model is not None else load_mj_model(params.collision, timestep=params.sim_dt)
    m.opt.timestep = params.sim_dt
    mx = mjx.put_model(m, impl="jax")
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, 0)
    mujoco.mj_forward(m, d)
    init = mjx.put_data(m, d, impl="jax")
    # Contact slots are static in MJX-JAX; find which slot belongs to which geom pair.
    probe = jax.jit(mjx.forward)(mx, init)
    geoms = np.asarray(probe._impl.contact.geom)
    dims = tuple(sorted(set(int(x) for x in np.asarray(probe._impl.contact.dim))))
    foot_geoms = tuple(mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, n) for n in c.FOOT_GEOMS)
    foot_mask = np.stack([(geoms == g).any(axis=1) for g in foot_geoms], axis=1).astype(np.float32)
    illegal_bodies = {
        mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, n)
        for n in ["base"] + [f"{leg}_thigh" for leg in c.LEGS] + [f"{leg}_hip" for leg in c.LEGS]
    }
    geom_body = m.geom_bodyid
    illegal = np.array(
        [any(g >= 0 and geom_body[g] in illegal_bodies for g in pair) for pair in geoms], dtype=bool
    )
    return Go2Env(
        model=mx,
        init_data=init,
        params=params,
        foot_geom_ids=foot_geoms,
        foot_site_ids=tuple(
            mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, f"{leg}_foot_site") for leg in c.LEGS
        ),
        foot_body_ids=tuple(mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, f"{leg}_calf") for leg in c.LEGS),
        contact_foot_mask=StaticArray(foot_mask),
        contact_illegal_mask=StaticArray(illegal),
        contact_dims=dims,
        body_shapes=body_shapes(load_mj_model("full"), target=m),
    )


def default_task(env: Go2Env) -> Task:
    p = env.params
    return Task(
        jnp.asarray(p.command_min, jnp.float32),
        jnp.asarray(p.command_max, jnp.float32),
        jnp.asarray(p.gait_hz, jnp.float32),
    )


def task_from_gait(spec, lateral: float = 0.0, yaw_rate: float = 0.0) -> Task:
    """A fixed-command task from a GaitSpec: walk forward at spec.forward_speed with its clock."""
    cmd = jnp.asarray([spec.forward_speed, lateral, yaw_rate], jnp.float32)
    return Task(cmd, cmd, jnp.asarray(spec.stride_hz, jnp.float32))


def params_for_gait(params: EnvParams, spec) -> EnvParams:
    """params whose default task is task_from_gait(spec): what a policy trained on that task
    records, so that an export states the command and clock it was trained at."""
    cmd = (float(spec.forward_speed), 0.0, 0.0)
    return dataclasses.replace(params, command_min=cmd, command_max=cmd, gait_hz=float(spec.stride_hz))


def obs_size(env: Go2Env | None = None) -> int:
    return OBS_SIZE


def privileged_obs_size(env: Go2Env | None = None) -> int:
    return PRIVILEGED_OBS_SIZE


# ---------------------------------------------------------------- randomization


def _uniform(key, lo_hi, shape=()):
    lo, hi = lo_hi
    return jax.random.uniform(key, shape, minval=lo, maxval=hi)


def sample_domain(params: EnvParams, key: jax.Array) -> DomainSample:
    r = params.randomization
    if not r.draws_dynamics:
        return DomainSample(
            jnp.float32(0.8),
            jnp.float32(0.0),
            jnp.zeros(3),
            jnp.float32(1.0),
            jnp.float32(1.0),
            jnp.float32(1.0),
            jnp.float32(1.0),
            jnp.array(False),
        )
    k = jax.random.split(key, 8)
    return DomainSample(
        friction=_uniform(k[0], r.friction),
        base_mass_offset=_uniform(k[1], r.base_mass_offset),
        com_offset=_uniform(k[2], (-r.com_offset, r.com_offset), (3,)),
        link_mass_scale=_uniform(k[3], r.link_mass_scale),
        kp_scale=_uniform(k[4], r.kp_scale),
        kd_scale=_uniform(k[5], r.kd_scale),
        motor_strength=_uniform(k[6], r.motor_strength),
        latency=jax.random.bernoulli(k[7], r.latency_prob),
    )


def randomized_model(env: Go2Env, dom: DomainSample) -> mjx.Model:
    """The env's model with one DomainSample applied (cheap: only a few arrays change)."""
    m = env.model
    r = env.params.randomization
    if not r.draws_dynamics:
        return m
    mass = m.body_mass * dom.link_mass_scale
    inertia = m.body_inertia * dom.link_mass_scale
    mass = mass.at[1].add(dom.base_mass_offset)
    inertia = inertia.at[1].multiply(mass[1] / (m.body_mass[1] * dom.link_mass_scale))
    ipos = m.body_ipos.at[1].add(dom.com_offset)
    friction = m.geom_friction.at[np.array(env.foot_geom_ids), 0].set(dom.friction)
    return m.replace(body_mass=mass, body_inertia=inertia, body_ipos=ipos, geom_friction=friction)


# ---------------------------------------------------------------- observations


def _foot_kinematics(env: Go2Env, data: mjx.Data):
    pos = data.site_xpos[np.array(env.foot_site_ids)]  # [4, 3]

    def point_vel(site_pos, body_id):
        jacp, _ = mjx.jac(env.model, data, site_pos, body_id)
        return jacp.T @ data.qvel

    vel = jnp.stack([point_vel(pos[i], env.foot_body_ids[i]) for i in range(4)])
    return pos, vel


def _foot_forces(env: Go2Env, data: mjx.Data):
    """Normal force on each foot [4] and whether an illegal (body) contact touches the floor."""
    ncon = env.contact_foot_mask.shape[0]
    normal = jnp.zeros(ncon)
    for dim in env.contact_dims:
        force, idx = contact_force_dim(env.model, data, dim)
        normal = normal.at[idx].set(force[:, 0])
    normal = jnp.maximum(normal, 0.0)
    foot_force = normal @ env.contact_foot_mask.array
    dist = data._impl.contact.dist
    illegal = jnp.any(jnp.asarray(env.contact_illegal_mask.array) & (dist < 0.0))
    return foot_force, illegal


def _clock(phase):
    return jnp.stack([jnp.sin(2 * jnp.pi * phase), jnp.cos(2 * jnp.pi * phase)])


def _noise(key, x, scale):
    return x + scale * jax.random.uniform(key, x.shape, minval=-1.0, maxval=1.0)


def observe(env: Go2Env, rs: RewardState, dom: DomainSample, key: jax.Array):
    """Policy obs (noisy) and privileged obs (clean + extras) from a RewardState."""
    n = env.params.obs_noise
    k = jax.random.split(key, 4)
    # The policy's "last action" is the one just applied (rs.action); rs.last_action is one older.
    clean = [
        rs.projected_gravity,
        rs.base_ang_vel,
        rs.joint_pos - rs.default_joint_pos,
        rs.joint_vel,
        rs.action,
        rs.command,
        _clock(rs.gait_phase),
    ]
    noisy = [
        _noise(k[0], rs.projected_gravity, n.gravity),
        _noise(k[1], rs.base_ang_vel, n.ang_vel),
        _noise(k[2], rs.joint_pos - rs.default_joint_pos, n.joint_pos),
        _noise(k[3], rs.joint_vel, n.joint_vel),
        rs.action,
        rs.command,
        _clock(rs.gait_phase),
    ]
    extra = [
        rs.base_lin_vel,
        rs.base_height[None],
        rs.foot_contact.astype(jnp.float32),
        rs.foot_height,
        rs.air_time,
        rs.foot_vel[:, :2].reshape(-1),
        dom.as_vector(),
    ]
    return jnp.concatenate(noisy), jnp.concatenate(clean + extra)


def reward_state(
    env: Go2Env,
    data: mjx.Data,
    *,
    torque,
    action,
    last_action,
    contact,
    last_contact,
    foot_force,
    air_time,
    contact_time,
    command,
    gait_phase,
    gait_hz,
) -> RewardState:
    """The RewardState of one env's (forwarded) data and the step's controller quantities; `observe` builds
    the observations from it."""
    quat = data.qpos[3:7]
    foot_pos, foot_vel = _foot_kinematics(env, data)
    return RewardState(
        base_pos=data.qpos[:3],
        base_quat=quat,
        base_lin_vel=quat_rotate_inverse(quat, data.qvel[:3]),
        base_ang_vel=data.qvel[3:6],
        projected_gravity=quat_rotate_inverse(quat, jnp.array([0.0, 0.0, -1.0])),
        base_height=data.qpos[2],
        joint_pos=data.qpos[7:],
        default_joint_pos=jnp.asarray(c.DEFAULT_JOINT_POS),
        joint_vel=data.qvel[6:],
        joint_lower=env.model.jnt_range[1:, 0],
        joint_upper=env.model.jnt_range[1:, 1],
        torque=torque,
        action=action,
        last_action=last_action,
        foot_contact=contact,
        last_contact=last_contact,
        foot_force=foot_force,
        foot_pos=foot_pos,
        foot_vel=foot_vel,
        foot_height=foot_pos[:, 2] - c.FOOT_RADIUS,
        air_time=air_time,
        contact_time=contact_time,
        command=command,
        gait_phase=gait_phase,
        gait_hz=gait_hz,
        dt=jnp.float32(env.params.ctrl_dt),
    )


# ---------------------------------------------------------------- reset / step


def _initial_qpos_qvel(env: Go2Env, key):
    r = env.params.randomization
    k1, k2 = jax.random.split(key)
    qpos, qvel = env.init_data.qpos, env.init_data.qvel
    if r.enabled:
        qpos = qpos.at[7:].add(jax.random.uniform(k1, (12,), minval=-1, maxval=1) * r.init_joint_noise)
        qpos = qpos.at[7:].set(jnp.clip(qpos[7:], env.model.jnt_range[1:, 0], env.model.jnt_range[1:, 1]))
        qvel = qvel.at[:6].set(jax.random.uniform(k2, (6,), minval=-1, maxval=1) * r.init_base_vel_noise)
    return qpos, qvel


def _fresh_episode(env: Go2Env, key: jax.Array, task: Task, data: mjx.Data):
    """Everything an episode starts with, reusing `data`'s buffers (its derived fields go stale
    until the next mjx.step, which recomputes them from qpos/qvel)."""
    k_init, k_dom, k_cmd, k_phase, k_obs, k_next = jax.random.split(key, 6)
    qpos, qvel = _initial_qpos_qvel(env, k_init)
    data = data.replace(qpos=qpos, qvel=qvel, ctrl=jnp.zeros_like(data.ctrl))
    dom = sample_domain(env.params, k_dom)
    command = jax.random.uniform(k_cmd, (3,), minval=task.command_min, maxval=task.command_max)
    phase = jax.random.uniform(k_phase, ()) if env.params.randomization.enabled else jnp.float32(0.0)
    zeros4, ones4 = jnp.zeros(4), jnp.ones(4, bool)
    rs = reward_state(
        env,
        data,
        torque=jnp.zeros(12),
        action=jnp.zeros(12),
        last_action=jnp.zeros(12),
        contact=ones4,
        last_contact=ones4,
        foot_force=zeros4,
        air_time=zeros4,
        contact_time=zeros4,
        command=command,
        gait_phase=phase,
        gait_hz=task.gait_hz,
    )
    obs, priv = observe(env, rs, dom, k_obs)
    return dict(
        data=data,
        obs=obs,
        privileged_obs=priv,
        reward_state=rs,
        command=command,
        gait_phase=phase,
        last_action=jnp.zeros(12),
        last_contact=ones4,
        air_time=zeros4,
        contact_time=zeros4,
        domain=dom,
        key=k_next,
        episode_step=jnp.int32(0),
    )


def reset(env: Go2Env, key: jax.Array, task: Task | None = None) -> EnvState:
    task = default_task(env) if task is None else task
    fresh = _fresh_episode(env, key, task, env.init_data)
    zero = jnp.float32(0.0)
    return EnvState(
        final_obs=fresh["obs"],
        final_privileged_obs=fresh["privileged_obs"],
        done=zero,
        terminated=zero,
        truncated=zero,
        task=task,
        **fresh,
    )


def _pd_physics(env: Go2Env, model: mjx.Model, data: mjx.Data, target, dom: DomainSample):
    p = env.params
    kp, kd = p.kp * dom.kp_scale, p.kd * dom.kd_scale
    limits = jnp.asarray(p.torque_limits)

    def substep(d, _):
        tau = dom.motor_strength * (kp * (target - d.qpos[7:]) - kd * d.qvel[6:])
        tau = jnp.clip(tau, -limits, limits)
        d = mjx.step(model, d.replace(ctrl=tau))
        return d, tau

    data, taus = jax.lax.scan(substep, data, None, length=p.n_substeps)
    return data, taus[-1]


def _joint_target(env: Go2Env, state: EnvState, action: jax.Array) -> jax.Array:
    """The PD target of the (already clipped) action; with latency the previous action is applied."""
    p = env.params
    applied = jnp.where(state.domain.latency, state.last_action, action)
    target = jnp.asarray(c.DEFAULT_JOINT_POS) + p.action_scale * applied
    return jnp.clip(target, env.model.jnt_range[1:, 0], env.model.jnt_range[1:, 1])


def _push(env: Go2Env, state: EnvState) -> tuple[mjx.Data, jax.Array]:
    """Every push_interval_s a random horizontal kick of the base (randomization only).
    Returns the data and the key left for the rest of the step."""
    p = env.params
    data = state.data
    r = p.randomization
    if not (r.draws_dynamics and r.push_interval_s > 0):
        return data, state.key
    push_every = max(int(round(r.push_interval_s / p.ctrl_dt)), 1)
    k_push, key = jax.random.split(state.key)
    kick = jax.random.uniform(k_push, (2,), minval=-r.push_velocity, maxval=r.push_velocity)
    do_push = (state.episode_step > 0) & (state.episode_step % push_every == 0)
    return data.replace(qvel=data.qvel.at[:2].add(jnp.where(do_push, kick, 0.0))), key


def _contact_timers(env: Go2Env, state: EnvState, contact: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Per foot: air time restarts on lift-off, contact time on touch-down."""
    last = state.last_contact
    dt = env.params.ctrl_dt
    air_time = jnp.where(last, jnp.where(contact, 0.0, dt), state.air_time + dt)
    contact_time = jnp.where(~last, jnp.where(contact, dt, 0.0), state.contact_time + dt)
    return air_time, contact_time


def _episode_end(
    env: Go2Env, state: EnvState, data: mjx.Data, rs: RewardState, illegal: jax.Array
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """(terminated, truncated, episode_step): a fall or a non-finite state ends the episode;
    the time limit truncates it."""
    p = env.params
    up = -rs.projected_gravity[2]
    fallen = (up < jnp.cos(p.max_tilt)) | (rs.base_height < p.min_base_height)
    if p.collision == "full":
        fallen = fallen | illegal
    elif p.body_floor_fall:  # the feet-only model lets the body sink through the floor
        fallen = fallen | body_on_floor(env.body_shapes, data.xpos, data.xmat)
    unstable = ~jnp.all(jnp.isfinite(data.qpos)) | ~jnp.all(jnp.isfinite(data.qvel))
    terminated = fallen | unstable
    episode_step = state.episode_step + 1
    truncated = (episode_step >= p.episode_length) & ~terminated
    return terminated, truncated, episode_step


def step(env: Go2Env, state: EnvState, action: jax.Array) -> EnvState:
    """Advance one control step; when the episode ends, the returned state is already reset
    (its reward_state/final_obs still describe the step that ended it)."""
    p = env.params
    action = jnp.clip(action, -p.action_clip, p.action_clip)
    target = _joint_target(env, state, action)
    data, key = _push(env, state)
    model = randomized_model(env, state.domain)
    data, torque = _pd_physics(env, model, data, target, state.domain)

    foot_force, illegal = _foot_forces(env, data)
    contact = foot_force > p.contact_force_threshold
    air_time, contact_time = _contact_timers(env, state, contact)
    phase = jnp.mod(state.gait_phase + state.task.gait_hz * p.ctrl_dt, 1.0)
    rs = reward_state(
        env,
        data,
        torque=torque,
        action=action,
        last_action=state.last_action,
        contact=contact,
        last_contact=state.last_contact,
        foot_force=foot_force,
        air_time=air_time,
        contact_time=contact_time,
        command=state.command,
        gait_phase=phase,
        gait_hz=state.task.gait_hz,
    )
    k_obs, k_reset, key = jax.random.split(key, 3)
    obs, priv = observe(env, rs, state.domain, k_obs)
    terminated, truncated, episode_step = _episode_end(env, state, data, rs, illegal)
    done = terminated | truncated

    stepped = EnvState(
        data=data,
        obs=obs,
        privileged_obs=priv,
        final_obs=obs,
        final_privileged_obs=priv,
        reward_state=rs,
        done=done.astype(jnp.float32),
        terminated=terminated.astype(jnp.float32),
        truncated=truncated.astype(jnp.float32),
        episode_step=episode_step,
        task=state.task,
        command=state.command,
        gait_phase=phase,
        last_action=action,
        last_contact=contact,
        air_time=air_time,
        contact_time=contact_time,
        domain=state.domain,
        key=key,
    )
    fresh = _fresh_episode(env, k_reset, state.task, env.init_data)
    fresh.pop("reward_state")  # the transition's outcome stays readable after the reset
    restarted = stepped.replace(**fresh)
    return jax.tree.map(lambda a, b: jnp.where(done, a, b), restarted, stepped)
