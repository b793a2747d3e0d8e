"""Sim-to-sim: run a policy trained in MJX (feet-only collisions, soft solver) in CPU MuJoCo on
the full-collision Go2 with a stricter solver, and summarize both the same way.

    report = run_cpu(policy_fn, env_params, spec, Sim2SimConfig())     # CPU MuJoCo, our full model
    report = run_cpu(policy_fn, env_params, spec, Sim2SimConfig(model="menagerie"))  # Menagerie's Go2
    report = run_mjx(policy, env_params, spec, Sim2SimConfig(), key)   # the training simulator

The CPU loop is the deployment loop: observations, joint targets and PD torques come from
`policy_numpy` (the module `maroesl export` ships), with the spec `export.deploy_spec` writes.
It mirrors `env.go2.step` exactly: actions clipped, optional one-step latency, targets clipped
to the joint range, the PD law tau = m * (kp (q* - q) - kd qd) clipped to the torque limits at
every physics step, pushes as velocity kicks, the gait clock advanced after the physics, and
falls (tilt, height, body-floor contact on the full model) ending the episode with an
auto-reset. Domain randomization draws from the same `Randomization` ranges as training.

The CPU model is a `cpu_models.Plant`: our full-collision Go2 or MuJoCo Menagerie's (a model we
did not write). The loop reads joints, writes motors and finds feet and floor by name, and
records states in our qpos layout, so one loop and one summary serve both.
"""

from __future__ import annotations

import dataclasses
import math
import os
from typing import Any, Callable

import mujoco
import numpy as np

from maroesl_jax.env import body_clearance
from maroesl_jax.env import constants as c
from maroesl_jax.env.go2_model import load_mj_model
from maroesl_jax.evaluation import cpu_models
from maroesl_jax.evaluation import policy_numpy as pn
from maroesl_jax.gait import majority_gait


@dataclasses.dataclass(frozen=True)
class Sim2SimConfig:
    """The evaluation protocol. Defaults: 10 episodes x 20 s, CPU MuJoCo at dt 0.002 with 100
    solver iterations and an elliptic friction cone on the full-collision model, training
    randomization (friction, masses, COM, gains, motor strength, latency) and pushes on.

    model: the CPU model, "ours" (env/go2_model.py, `collision` decides its geoms) or
    "menagerie" (MuJoCo Menagerie's Go2, read from model_path, $MAROESL_MENAGERIE_GO2 or
    ../shared/reference/menagerie_go2/; `ablate` names cpu_models.ABLATIONS to apply to it)."""

    n_episodes: int = 10
    episode_s: float = 20.0
    warmup_s: float = 1.0  # left out of speed and gait statistics (not of falls)
    sim_dt: float = 0.002
    iterations: int = 100
    ls_iterations: int = 50
    cone: str = "elliptic"
    collision: str = "full"
    randomize: bool = True
    pushes: bool = True
    obs_noise: bool = True
    seed: int = 0
    model: str = "ours"
    model_path: str | None = None
    ablate: tuple = ()
    workers: int = 1
    """Processes the episode slots are spread over. Each slot draws from its own generator
    (seed, slot), so the result does not depend on this."""

    def __post_init__(self):
        if self.workers < 1:
            raise ValueError(f"workers must be >= 1, got {self.workers}")
        if self.n_episodes < 1 or not self.episode_s > 0:
            raise ValueError(
                f"need n_episodes >= 1 and episode_s > 0, got {self.n_episodes}, {self.episode_s}"
            )
        if self.cone not in ("elliptic", "pyramidal"):
            raise ValueError(f"cone must be 'elliptic' or 'pyramidal', got {self.cone!r}")
        if self.model not in CPU_MODELS:
            raise ValueError(f"model must be one of {CPU_MODELS}, got {self.model!r}")
        if self.ablate and self.model == "ours":
            raise ValueError("ablate applies to model='menagerie'")


CPU_MODELS = ("ours", "menagerie")
# Simulated seconds (episodes x length) below which spreading a CPU rollout over workers costs more
# than it saves (each spawned worker imports NumPy, MuJoCo and JAX: ~2 s).
PARALLEL_MIN_S = 20.0


def auto_workers(n_episodes: int, episode_s: float, cores: int) -> int:
    """Sim2SimConfig.workers for a rollout of this size given `cores` to spend: 1 below PARALLEL_MIN_S
    simulated seconds, else one per core, at most one per episode."""
    if n_episodes * episode_s < PARALLEL_MIN_S:
        return 1
    return max(1, min(n_episodes, cores))


def usable_cores() -> int:
    """The cores this process may run on (its CPU affinity: a container's share, where
    os.cpu_count() says the whole host's)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # no affinity call here (macOS, Windows)
        return os.cpu_count() or 1


def cpu_result_key(model: str) -> str:
    """Where a CPU model's report goes in sim_to_sim's JSON (ours keeps the older key)."""
    return "cpu_mujoco" if model == "ours" else f"cpu_mujoco_{model}"


# ----------------------------------------------------------------------------- observation


def control_spec(env_params, gait_spec=None, command=None) -> dict:
    """The deploy spec (what `maroesl export` writes) for these env params: the CPU loop uses it."""
    from maroesl_jax.env.go2 import OBS_SIZE
    from maroesl_jax.evaluation.export import deploy_spec

    return deploy_spec(
        env_params,
        obs_size=OBS_SIZE,
        action_size=c.ACTION_SIZE,
        activation="elu",
        obs_clip=10.0,
        hidden=(),
        gait_spec=gait_spec,
        command=command,
    )


def observation(deploy_spec: dict, qpos, qvel, last_action, command, phase) -> np.ndarray:
    """The policy observation from a MuJoCo state (qpos [19], qvel [18]), noise-free: the
    same vector env.go2.observe builds from the RewardState (tested to 1e-5)."""
    qpos, qvel = np.asarray(qpos, np.float64), np.asarray(qvel, np.float64)
    return pn.build_observation(
        deploy_spec,
        quat_wxyz=qpos[3:7],
        gyro_body=qvel[3:6],
        q=qpos[7:19],
        qd=qvel[6:18],
        last_action=last_action,
        command=command,
        phase=phase,
    )


def _noise_scales(env_params) -> np.ndarray:
    """Per-entry uniform noise amplitudes in the order of POLICY_OBS_LAYOUT (as env.go2.observe)."""
    from maroesl_jax.env.go2 import POLICY_OBS_LAYOUT

    n = env_params.obs_noise
    per_part = {
        "projected_gravity": n.gravity,
        "base_ang_vel": n.ang_vel,
        "joint_pos_minus_default": n.joint_pos,
        "joint_vel": n.joint_vel,
    }
    return np.concatenate([np.full(size, per_part.get(name, 0.0)) for name, size in POLICY_OBS_LAYOUT])


# ----------------------------------------------------------------------------- model and randomization


def cpu_plant(cfg: Sim2SimConfig = Sim2SimConfig()) -> cpu_models.Plant:
    """The CPU model the config names, on its solver settings."""
    if cfg.model == "menagerie":
        return cpu_models.menagerie_plant(
            cfg.model_path,
            timestep=cfg.sim_dt,
            iterations=cfg.iterations,
            ls_iterations=cfg.ls_iterations,
            cone=cfg.cone,
            ablate=tuple(cfg.ablate),
        )
    return cpu_models.our_plant(
        cfg.collision,
        timestep=cfg.sim_dt,
        iterations=cfg.iterations,
        ls_iterations=cfg.ls_iterations,
        cone=cfg.cone,
    )


def cpu_model(cfg: Sim2SimConfig = Sim2SimConfig()) -> mujoco.MjModel:
    return cpu_plant(cfg).model


@dataclasses.dataclass(frozen=True)
class Domain:
    friction: float = 0.8
    base_mass_offset: float = 0.0
    com_offset: tuple = (0.0, 0.0, 0.0)
    link_mass_scale: float = 1.0
    kp_scale: float = 1.0
    kd_scale: float = 1.0
    motor_strength: float = 1.0
    latency: bool = False


def sample_domain(rng: np.random.Generator, randomization) -> Domain:
    """One draw from the env's Randomization ranges (as env.go2.sample_domain, with numpy)."""
    r = randomization
    if not r.draws_dynamics:
        return Domain()
    u = lambda lo_hi: float(rng.uniform(*lo_hi))  # noqa: E731
    return Domain(
        friction=u(r.friction),
        base_mass_offset=u(r.base_mass_offset),
        com_offset=tuple(rng.uniform(-r.com_offset, r.com_offset, 3).tolist()),
        link_mass_scale=u(r.link_mass_scale),
        kp_scale=u(r.kp_scale),
        kd_scale=u(r.kd_scale),
        motor_strength=u(r.motor_strength),
        latency=bool(rng.random() < r.latency_prob),
    )


@dataclasses.dataclass
class Nominal:
    """A model's own masses, inertias, COMs and friction: what apply_domain scales from."""

    mass: np.ndarray
    inertia: np.ndarray
    ipos: np.ndarray
    friction: np.ndarray

    @classmethod
    def of(cls, model) -> "Nominal":
        return cls(
            model.body_mass.copy(),
            model.body_inertia.copy(),
            model.body_ipos.copy(),
            model.geom_friction.copy(),
        )


def apply_domain(model, nominal: Nominal, dom: Domain, foot_geoms: np.ndarray) -> None:
    """Set the model's masses, trunk COM and foot friction for one draw (as env.randomized_model)."""
    mass = nominal.mass * dom.link_mass_scale
    inertia = nominal.inertia * dom.link_mass_scale
    mass[1] += dom.base_mass_offset
    inertia[1] *= mass[1] / (nominal.mass[1] * dom.link_mass_scale)
    model.body_mass[:] = mass
    model.body_inertia[:] = inertia
    model.body_ipos[:] = nominal.ipos
    model.body_ipos[1] += np.asarray(dom.com_offset)
    model.geom_friction[:] = nominal.friction
    model.geom_friction[foot_geoms, 0] = dom.friction


# ----------------------------------------------------------------------------- contacts and falls


@dataclasses.dataclass(frozen=True)
class ContactIds:
    """The geoms foot_forces reads: the floor, the four feet, and those that may not touch the floor."""

    floor: int
    feet: np.ndarray
    illegal_geoms: np.ndarray  # bool per geom: base, hip and thigh bodies


def contact_ids(plant: cpu_models.Plant) -> ContactIds:
    """The plant's floor and foot geoms, and which geoms belong to the base, hip and thigh bodies."""
    model = plant.model
    illegal_bodies = {
        mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, n)
        for n in ["base"] + [f"{leg}_thigh" for leg in c.LEGS] + [f"{leg}_hip" for leg in c.LEGS]
    }
    illegal = np.array([model.geom_bodyid[g] in illegal_bodies for g in range(model.ngeom)])
    return ContactIds(floor=plant.floor, feet=plant.feet, illegal_geoms=illegal)


def foot_forces(model, data, ids: ContactIds) -> tuple[np.ndarray, bool]:
    """Normal force on each foot [4] (N) and whether a trunk/hip/thigh geom touches the floor."""
    force = np.zeros(4)
    f6 = np.zeros(6)
    illegal = False
    for i in range(data.ncon):
        con = data.contact[i]
        g1, g2 = int(con.geom1), int(con.geom2)
        other = g2 if g1 == ids.floor else g1 if g2 == ids.floor else -1
        if other < 0:
            continue
        hit = np.flatnonzero(ids.feet == other)
        if hit.size:
            mujoco.mj_contactForce(model, data, i, f6)
            force[hit[0]] += max(f6[0], 0.0)
        elif ids.illegal_geoms[other] and con.dist < 0.0:
            illegal = True
    return force, illegal


# ----------------------------------------------------------------------------- CPU rollout


@dataclasses.dataclass
class RolloutArrays:
    """Per control step, time first [T, n, ...]: what both simulators report."""

    qpos: np.ndarray  # [T, n, 19] after the step (before an auto-reset)
    base_lin_vel: np.ndarray  # [T, n, 3] body frame
    contacts: np.ndarray  # [T, n, 4] bool
    foot_height: np.ndarray  # [T, n, 4]
    command: np.ndarray  # [T, n, 3]
    terminated: np.ndarray  # [T, n] bool: a fall ended the episode at this step
    dt: float


@dataclasses.dataclass
class _Episode:
    """The running episode of one CPU slot."""

    dom: Domain
    phase: float
    history: list  # the last LAST_ACTION_LAG actions [oldest, ..., newest]
    step: int = 0


@dataclasses.dataclass
class _CpuLoop:
    """The CPU deployment loop's fixed parts (plant, spec, randomization) and its one MjData and rng."""

    plant: cpu_models.Plant
    data: Any  # mujoco.MjData
    p: Any  # env params
    r: Any  # Randomization (disabled unless cfg.randomize)
    spec: dict  # control_spec
    cmd: np.ndarray  # [3]
    hz: float
    n_sub: int
    ids: ContactIds
    shapes: Any  # body_clearance shapes (feet-only plants judging body-floor contact), else None
    nominal: Nominal
    noise: np.ndarray  # [OBS_SIZE] uniform observation-noise amplitudes
    push_every: int  # control steps between pushes; 0: none
    rng: np.random.Generator

    @classmethod
    def build(
        cls, env_params, gait_spec, cfg: Sim2SimConfig, command, plant: cpu_models.Plant | None
    ) -> "_CpuLoop":
        from maroesl_jax.env.go2 import OBS_SIZE

        p = env_params
        spec = control_spec(p, gait_spec, command)
        plant = plant if plant is not None else cpu_plant(cfg)
        m = plant.model
        ratio = p.ctrl_dt / m.opt.timestep
        if abs(ratio - round(ratio)) > 1e-6:
            raise ValueError(f"ctrl_dt {p.ctrl_dt} is not a multiple of the CPU timestep {m.opt.timestep}")
        data = mujoco.MjData(m)
        ids = contact_ids(plant)
        # Feet-only CPU runs judge body-floor contact as the feet-only training env does (from poses).
        shapes = (
            body_clearance.body_shapes(load_mj_model("full"), target=m)
            if not plant.full_collision and getattr(p, "body_floor_fall", False)
            else None
        )
        nominal = Nominal.of(m)
        r = p.randomization if cfg.randomize else dataclasses.replace(p.randomization, enabled=False)
        noise = _noise_scales(p) if cfg.obs_noise else np.zeros(OBS_SIZE)
        push_every = (
            max(int(round(r.push_interval_s / p.ctrl_dt)), 1)
            if (r.draws_dynamics and cfg.pushes and r.push_interval_s > 0)
            else 0
        )
        return cls(
            plant=plant,
            data=data,
            p=p,
            r=r,
            spec=spec,
            cmd=np.asarray(spec["command"]["default"], np.float64),
            hz=float(spec["gait_clock"]["hz"]),
            n_sub=int(round(ratio)),
            ids=ids,
            shapes=shapes,
            nominal=nominal,
            noise=noise,
            push_every=push_every,
            rng=np.random.default_rng(cfg.seed),
        )

    def start_slot(self, seed: int, slot: int) -> None:
        """Every slot draws from its own generator: slots can run in any order, or apart."""
        self.rng = np.random.default_rng((seed, slot))

    def fresh(self) -> _Episode:
        """A new episode: a domain draw, the home pose (with noise under randomization), a clock phase."""
        from maroesl_jax.env.go2 import LAST_ACTION_LAG

        plant, m, d, r, rng = self.plant, self.plant.model, self.data, self.r, self.rng
        dom = sample_domain(rng, r)
        apply_domain(m, self.nominal, dom, self.ids.feet)
        mujoco.mj_resetData(m, d)
        d.qpos[:] = plant.home_qpos
        if r.enabled:
            d.qpos[plant.qadr] = np.clip(
                d.qpos[plant.qadr] + rng.uniform(-1, 1, 12) * r.init_joint_noise,
                plant.joint_range[:, 0],
                plant.joint_range[:, 1],
            )
            d.qvel[plant.root_v : plant.root_v + 6] = rng.uniform(-1, 1, 6) * r.init_base_vel_noise
        mujoco.mj_forward(m, d)
        phase = float(rng.random()) if r.enabled else 0.0
        history = [np.zeros(c.ACTION_SIZE) for _ in range(LAST_ACTION_LAG)]
        return _Episode(dom, phase, history, 0)

    def control_step(self, policy_fn: Callable[[np.ndarray], np.ndarray], ep: _Episode) -> None:
        """Observe, act (with the episode's latency), push when due, run the PD physics, advance the clock."""
        plant, d, p, r = self.plant, self.data, self.p, self.r
        rv = plant.root_v
        obs = observation(
            self.spec, plant.our_qpos(d.qpos), plant.our_qvel(d.qvel), ep.history[0], self.cmd, ep.phase
        )
        if self.noise.any():
            obs = obs + self.noise * self.rng.uniform(-1.0, 1.0, obs.shape)
        action = np.clip(np.asarray(policy_fn(obs), np.float64), -p.action_clip, p.action_clip)
        applied = ep.history[-1] if ep.dom.latency else action
        target = np.clip(
            np.asarray(self.spec["default_joint_pos"]) + p.action_scale * applied,
            plant.joint_range[:, 0],
            plant.joint_range[:, 1],
        )
        if self.push_every and ep.step > 0 and ep.step % self.push_every == 0:
            d.qvel[rv : rv + 2] += self.rng.uniform(-r.push_velocity, r.push_velocity, 2)
        pd_physics(plant.model, d, target, p, ep.dom, self.n_sub, plant)
        ep.phase = (ep.phase + self.hz * p.ctrl_dt) % 1.0
        ep.history = ep.history[1:] + [action]
        ep.step += 1

    def record(self, out: RolloutArrays, t: int, slot: int) -> bool:
        """Write the state after step t into `out`; whether the robot has fallen."""
        plant, m, d, p = self.plant, self.plant.model, self.data, self.p
        rq, rv = plant.root_q, plant.root_v
        force, illegal = foot_forces(m, d, self.ids)
        quat = d.qpos[rq + 3 : rq + 7]
        grav = pn.projected_gravity(quat)
        out.qpos[t, slot] = plant.our_qpos(d.qpos)
        out.base_lin_vel[t, slot] = _rotate_inverse(quat, d.qvel[rv : rv + 3])
        out.contacts[t, slot] = force > p.contact_force_threshold
        out.foot_height[t, slot] = cpu_models.foot_bottom(plant, d)
        finite = np.all(np.isfinite(d.qpos)) and np.all(np.isfinite(d.qvel))
        fallen = (-grav[2] < math.cos(p.max_tilt)) or (d.qpos[rq + 2] < p.min_base_height) or not finite
        if plant.full_collision:
            fallen = fallen or illegal
        elif self.shapes is not None:
            fallen = fallen or bool(
                body_clearance.body_on_floor(self.shapes, d.xpos, d.xmat.reshape(-1, 3, 3))
            )
        return fallen


def run_cpu_rollout(
    policy_fn: Callable[[np.ndarray], np.ndarray],
    env_params,
    gait_spec=None,
    cfg: Sim2SimConfig = Sim2SimConfig(),
    command=None,
    plant: cpu_models.Plant | None = None,
) -> RolloutArrays:
    """n_episodes slots of episode_s seconds in CPU MuJoCo (cpu_plant(cfg) unless a plant is
    given); a fall auto-resets the slot. qpos comes back in our layout, whatever the model's.

    cfg.workers > 1 spreads the slots over that many spawned processes (not forked: the caller
    may hold JAX's threads), the same result as one; a policy_fn that cannot be pickled (a
    closure) runs them here. The workers ignore Ctrl-C (the caller's process handles it, and its
    exit ends them) and are terminated when the rollout stops, finished or not."""
    slots = list(range(cfg.n_episodes))
    workers = min(cfg.workers, len(slots))
    if workers > 1 and _picklable(policy_fn):
        import multiprocessing

        groups = [slots[i::workers] for i in range(workers)]
        jobs = [(policy_fn, env_params, gait_spec, cfg, command, plant, g) for g in groups]
        with multiprocessing.get_context("spawn").Pool(workers, initializer=_cpu_worker) as pool:
            parts = pool.starmap(_run_slots, jobs)
        return _merge_slots(parts, groups, len(slots))
    return _run_slots(policy_fn, env_params, gait_spec, cfg, command, plant, slots)


def _cpu_worker() -> None:
    """A rollout worker ignores Ctrl-C, and its JAX (imported with our modules) stays on the CPU:
    on a GPU host a worker that touched the GPU would preallocate most of its memory."""
    import signal

    import jax

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    jax.config.update("jax_platforms", "cpu")


def _picklable(obj) -> bool:
    import pickle

    try:
        pickle.dumps(obj)
    except Exception:  # noqa: BLE001 - any reason it cannot travel to a worker
        return False
    return True


def _run_slots(policy_fn, env_params, gait_spec, cfg: Sim2SimConfig, command, plant, slots) -> RolloutArrays:
    """The episode slots `slots` of run_cpu_rollout, in one process: [T, len(slots)] arrays."""
    loop = _CpuLoop.build(env_params, gait_spec, cfg, command, plant)
    p = env_params
    T = int(math.ceil(cfg.episode_s / p.ctrl_dt))
    n = len(slots)
    out = RolloutArrays(
        qpos=np.zeros((T, n, 7 + c.NUM_JOINTS)),
        base_lin_vel=np.zeros((T, n, 3)),
        contacts=np.zeros((T, n, 4), bool),
        foot_height=np.zeros((T, n, 4)),
        command=np.broadcast_to(loop.cmd, (T, n, 3)).copy(),
        terminated=np.zeros((T, n), bool),
        dt=float(p.ctrl_dt),
    )
    for i, slot in enumerate(slots):
        loop.start_slot(cfg.seed, slot)
        ep = loop.fresh()
        for t in range(T):
            loop.control_step(policy_fn, ep)
            fallen = loop.record(out, t, i)
            if fallen:
                out.terminated[t, i] = True
            if fallen or ep.step >= p.episode_length:
                ep = loop.fresh()
    nominal, feet = loop.nominal, loop.ids.feet
    apply_domain(loop.plant.model, nominal, Domain(friction=float(nominal.friction[feet[0], 0])), feet)
    return out


def _merge_slots(parts: list[RolloutArrays], groups: list[list[int]], n: int) -> RolloutArrays:
    """One RolloutArrays of n slots from the workers' parts (part k holds the slots groups[k])."""
    merged = {}
    for name in (f.name for f in dataclasses.fields(RolloutArrays) if f.name != "dt"):
        first = getattr(parts[0], name)
        full = np.zeros((first.shape[0], n) + first.shape[2:], first.dtype)
        for part, group in zip(parts, groups):
            full[:, group] = getattr(part, name)
        merged[name] = full
    return RolloutArrays(dt=parts[0].dt, **merged)


def pd_physics(
    model,
    data,
    target,
    env_params,
    dom: Domain = Domain(),
    n_substeps: int | None = None,
    plant: cpu_models.Plant | None = None,
) -> np.ndarray:
    """One control step of physics: the PD law at every physics step, as env.go2._pd_physics:
    tau = motor_strength * (kp * kp_scale * (target - q) - kd * kd_scale * qd), clipped to the
    torque limits (ours, and the plant's own motor limits). Without a plant, joints and motors
    are in our order (qpos[7:], qvel[6:], ctrl). Returns the last torque."""
    p = env_params
    n_sub = n_substeps or int(round(p.ctrl_dt / model.opt.timestep))
    kp, kd = p.kp * dom.kp_scale, p.kd * dom.kd_scale
    lim = np.asarray(p.torque_limits, np.float64)
    qadr, dadr, act = (
        (plant.qadr, plant.dadr, plant.actuators)
        if plant is not None
        else (slice(7, None), slice(6, None), slice(None))
    )
    if plant is not None:
        lim = np.minimum(lim, plant.torque_limits)
    tau = np.zeros(c.ACTION_SIZE)
    for _ in range(n_sub):
        tau = np.clip(
            dom.motor_strength * (kp * (target - data.qpos[qadr]) - kd * data.qvel[dadr]), -lim, lim
        )
        data.ctrl[act] = tau
        mujoco.mj_step(model, data)
    return tau


def _rotate_inverse(quat_wxyz, v) -> np.ndarray:
    """World vector -> base frame."""
    res = np.zeros(3)
    conj = np.array([quat_wxyz[0], -quat_wxyz[1], -quat_wxyz[2], -quat_wxyz[3]])
    mujoco.mju_rotVecQuat(res, np.asarray(v, np.float64), conj)
    return res


# ----------------------------------------------------------------------------- MJX rollout


def run_mjx_rollout(
    policy, env_params, gait_spec=None, cfg: Sim2SimConfig = Sim2SimConfig(), key=None, env=None
) -> RolloutArrays:
    """The same protocol in the training simulator (MJX, env params as trained), via
    ppo.rollout (vmapped envs with auto-reset)."""
    import jax

    from maroesl_jax.env import go2
    from maroesl_jax.evaluation.rollouts import task_for
    from maroesl_jax.ppo.envspec import env_spec
    from maroesl_jax.ppo.rollout import qpos_from_trajectory, rollout

    p = (
        env_params
        if cfg.randomize
        else dataclasses.replace(
            env_params, randomization=dataclasses.replace(env_params.randomization, enabled=False)
        )
    )
    if not cfg.pushes:
        p = dataclasses.replace(p, randomization=dataclasses.replace(p.randomization, push_interval_s=0.0))
    if not cfg.obs_noise:
        from maroesl_jax.env.params import ObsNoise

        p = dataclasses.replace(p, obs_noise=ObsNoise(0.0, 0.0, 0.0, 0.0))
    env = env if env is not None else go2.make_env(p)
    task = task_for(env_spec(go2), env, gait_spec)
    key = jax.random.PRNGKey(cfg.seed) if key is None else key
    T = int(math.ceil(cfg.episode_s / p.ctrl_dt))
    traj = rollout(policy, env, cfg.n_episodes, T, key, task=task)
    rs = traj.reward_state
    return RolloutArrays(
        qpos=qpos_from_trajectory(traj),
        base_lin_vel=np.asarray(rs.base_lin_vel),
        contacts=np.asarray(rs.foot_contact).astype(bool),
        foot_height=np.asarray(rs.foot_height),
        command=np.asarray(rs.command),
        terminated=np.asarray(traj.terminated) > 0.5,
        dt=float(p.ctrl_dt),
    )


# ----------------------------------------------------------------------------- summary


@dataclasses.dataclass
class Sim2SimReport:
    """Falls, speed and gait match of one simulator run (speeds in m/s, body frame)."""

    simulator: str
    episodes: int
    episode_s: float
    falls: int  # falls over all slots (a slot auto-resets after a fall)
    fall_free_episodes: int
    mean_forward_speed: float
    commanded_speed: float
    speed_error: float  # |mean - command| / |command| (absolute when the command is 0)
    mean_lateral_speed: float
    gait_score: float | None = None  # mean gait_match_score over slots
    gait_class: list | None = None  # measured gait class per slot
    majority_class: str | None = None  # the most frequent of gait_class
    stride_hz: float | None = None
    duty: list | None = None
    dtw_to_demo: float | None = None  # keypoint DTW to a demo clip, when one was given
    notes: list = dataclasses.field(default_factory=list)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def summarize(arr: RolloutArrays, simulator: str, gait_spec=None, warmup_s: float = 1.0) -> Sim2SimReport:
    """Statistics of a rollout, computed the same way for both simulators."""
    T, n = arr.terminated.shape
    skip = min(int(round(warmup_s / arr.dt)), T - 1)
    vel = arr.base_lin_vel[skip:]
    cmd = arr.command[skip:]
    mean_v, cmd_v = float(vel[..., 0].mean()), float(cmd[..., 0].mean())
    err = abs(mean_v - cmd_v) / abs(cmd_v) if abs(cmd_v) > 1e-6 else abs(mean_v - cmd_v)
    rep = Sim2SimReport(
        simulator=simulator,
        episodes=n,
        episode_s=T * arr.dt,
        falls=int(arr.terminated.sum()),
        fall_free_episodes=int((arr.terminated.sum(axis=0) == 0).sum()),
        mean_forward_speed=mean_v,
        commanded_speed=cmd_v,
        speed_error=float(err),
        mean_lateral_speed=float(vel[..., 1].mean()),
    )
    if gait_spec is not None:
        from maroesl_jax.rewards.gait_metrics import gait_match_score, gait_metrics

        scores, classes, hz, duty = [], [], [], []
        for i in range(n):
            try:
                gm = gait_metrics(arr.contacts[skip:, i], arr.dt)
            except ValueError as e:  # too short for the metric's own discard window
                rep.notes.append(f"slot {i}: no gait metrics ({e})")
                continue
            scores.append(gait_match_score(gm, gait_spec))
            classes.append(gm.gait)
            hz.append(gm.stride_hz)
            duty.append(list(gm.duty))
        if scores:
            rep.gait_score = float(np.mean(scores))
            rep.gait_class = classes
            rep.majority_class = majority_gait(classes)
            rep.stride_hz = float(np.mean(hz))
            rep.duty = [float(x) for x in np.mean(duty, axis=0)]
    return rep


def stable_slot(arr: RolloutArrays) -> int:
    """The slot with the fewest falls (first on ties): where figures are drawn from."""
    return int(np.argmin(arr.terminated.sum(axis=0)))


def demo_dtw(
    arr: RolloutArrays,
    truth: dict,
    slot: int | None = None,
    band: float = 0.1,
    camera: str = "clip",
    features: str = "motion",
    warmup_s: float = 1.0,
) -> float:
    """Keypoint DTW (keypoints.clip_dtw) between a demo clip's ground truth and one slot of a
    rollout: a window as long as the clip, after the warm-up."""
    from maroesl_jax.evaluation.keypoints import KeypointTrack, clip_dtw

    slot = stable_slot(arr) if slot is None else slot
    demo = KeypointTrack.from_ground_truth(truth)
    fps = 1.0 / arr.dt
    skip = int(round(warmup_s * fps))
    length = int(round(len(demo.points) / demo.fps * fps))
    qpos = arr.qpos[skip : skip + length, slot]
    return clip_dtw(load_mj_model("full"), qpos, fps, truth, camera=camera, features=features, band=band)


def run_cpu(
    policy_fn,
    env_params,
    gait_spec=None,
    cfg: Sim2SimConfig = Sim2SimConfig(),
    plant: cpu_models.Plant | None = None,
    **kw,
) -> tuple[Sim2SimReport, RolloutArrays]:
    plant = plant if plant is not None else cpu_plant(cfg)
    arr = run_cpu_rollout(policy_fn, env_params, gait_spec, cfg, plant=plant, **kw)
    rep = summarize(arr, cpu_result_key(cfg.model), gait_spec, cfg.warmup_s)
    rep.notes.append(f"CPU model: {plant.label} ({plant.source})")
    return rep, arr


def run_mjx(
    policy, env_params, gait_spec=None, cfg: Sim2SimConfig = Sim2SimConfig(), key=None, **kw
) -> tuple[Sim2SimReport, RolloutArrays]:
    arr = run_mjx_rollout(policy, env_params, gait_spec, cfg, key, **kw)
    return summarize(arr, "mjx", gait_spec, cfg.warmup_s), arr


def load_policy_any(path: str) -> tuple[Any, Callable[[np.ndarray], np.ndarray], dict]:
    """(JAX Policy, NumPy policy fn, info) from a save_policy directory, a run directory, an
    export directory (deploy.json + policy_weights.npz) or a policy_weights.npz file."""
    import os

    from maroesl_jax.evaluation import export

    if os.path.isfile(path) and path.endswith(".npz"):
        path = os.path.dirname(os.path.abspath(path))
    if os.path.exists(os.path.join(path, pn.SPEC_FILE)):
        spec = pn.load_spec(path)
        with np.load(os.path.join(path, spec["policy"]["weights"])) as z:
            arrays = {k: z[k] for k in z.files}
        policy = export.policy_from_arrays(arrays, spec["policy"]["activation"], spec["policy"]["obs_clip"])
        return policy, pn.NumpyPolicy.load(path), dict(kind="export", path=path, deploy_spec=spec)
    from maroesl_jax.ppo.checkpoint import load_policy

    policy_dir = export.find_policy_dir(path)
    policy, _ = load_policy(policy_dir)
    env_params, spec, notes = export.run_metadata(policy_dir, path)
    return (
        policy,
        export.numpy_policy(policy),
        dict(kind="policy", path=policy_dir, env_params=env_params, gait_spec=spec, notes=notes),
    )


def env_params_from_deploy(deploy_spec: dict):
    """EnvParams for an export's deploy.json: its control law, the training randomization defaults."""
    from maroesl_jax.env.params import EnvParams

    ctl = deploy_spec["control"]
    return EnvParams(
        ctrl_dt=ctl["ctrl_dt"],
        sim_dt=ctl["pd_dt"],
        kp=ctl["kp"],
        kd=ctl["kd"],
        action_scale=ctl["action_scale"],
        action_clip=ctl["action_clip"],
        torque_limits=tuple(ctl["torque_limits"]),
        gait_hz=deploy_spec["gait_clock"]["hz"],
    )


def policy_setting(info: dict):
    """(EnvParams, GaitSpec or None) a policy from load_policy_any was trained with."""
    from maroesl_jax.gait import GaitSpec

    if info["kind"] == "export":
        stored = info["deploy_spec"].get("gait_spec")
        return env_params_from_deploy(info["deploy_spec"]), GaitSpec.from_dict(stored) if stored else None
    return info["env_params"], info["gait_spec"]
