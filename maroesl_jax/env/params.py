"""Frozen, validated configuration of the Go2 environment."""

from __future__ import annotations

import dataclasses
import math

from maroesl_jax.env import constants as c


@dataclasses.dataclass(frozen=True)
class Randomization:
    """Per-env domain randomization, drawn at every reset. `enabled=False` turns all of it off."""

    enabled: bool = True
    dynamics: bool = True
    """False: nominal physics, no latency and no pushes; only the episode starts (initial joint
    angles, base velocity, gait phase) are still drawn (`nominal_dynamics`, the evaluation env)."""
    friction: tuple[float, float] = (0.4, 1.0)  # foot sliding friction (feet win contacts: priority 1)
    base_mass_offset: tuple[float, float] = (-1.0, 1.0)  # kg added to the trunk
    com_offset: float = 0.03  # m, trunk COM shift, uniform per axis
    link_mass_scale: tuple[float, float] = (0.9, 1.1)  # multiplies every body's mass and inertia
    kp_scale: tuple[float, float] = (0.9, 1.1)
    kd_scale: tuple[float, float] = (0.9, 1.1)
    motor_strength: tuple[float, float] = (0.9, 1.1)  # multiplies the PD torque before clipping
    latency_prob: float = 0.2  # chance an episode acts with 1 control step of delay
    push_interval_s: float = 4.0  # seconds between pushes (0: never)
    push_velocity: float = 0.5  # m/s, max horizontal velocity kick
    init_joint_noise: float = 0.1  # rad, uniform, on the initial joint angles
    init_base_vel_noise: float = 0.2  # m/s and rad/s, on the initial base velocity

    @property
    def draws_dynamics(self) -> bool:
        """Whether physics (masses, friction, gains, latency) and pushes are drawn, not just starts."""
        return self.enabled and self.dynamics


@dataclasses.dataclass(frozen=True)
class ObsNoise:
    """Uniform observation noise: value + scale * U(-1, 1). All zero = noise off."""

    gravity: float = 0.05
    ang_vel: float = 0.2
    joint_pos: float = 0.03
    joint_vel: float = 1.5


@dataclasses.dataclass(frozen=True)
class EnvParams:
    """Everything that defines the Go2 task except the per-candidate reward.

    ctrl_dt must be a whole multiple of sim_dt (the PD loop runs at sim_dt).
    """

    ctrl_dt: float = 0.02
    sim_dt: float = 0.004
    kp: float = 50.0  # N*m/rad (menagerie go2_mjx servo gain; stands at ~0.245 m)
    kd: float = 0.5  # N*m*s/rad (on top of the model's joint damping 2.0)
    action_scale: float = 0.3  # rad of joint target per unit action
    action_clip: float = 4.0  # actions are clipped to +-action_clip before scaling
    torque_limits: tuple[float, ...] = tuple(float(x) for x in c.TORQUE_LIMITS)
    episode_length: int = 1000  # control steps (20 s)
    collision: str = "feet"  # "feet" for training, "full" for evaluation
    max_tilt: float = 1.0  # rad; terminate beyond this roll/pitch tilt
    min_base_height: float = 0.12  # m; terminate below this
    # "feet" model: also terminate when a trunk/hip/thigh geom of the full model would be below the
    # floor (the contact the full model counts as a fall; env/body_clearance.py).
    body_floor_fall: bool = True
    contact_force_threshold: float = 1.0  # N; a foot is in contact above this normal force
    command_min: tuple[float, float, float] = (0.6, 0.0, 0.0)  # default task: vx, vy, yaw rate
    command_max: tuple[float, float, float] = (0.6, 0.0, 0.0)
    gait_hz: float = 2.5  # default gait-clock frequency
    randomization: Randomization = Randomization()
    obs_noise: ObsNoise = ObsNoise()

    def __post_init__(self):
        validate(self)

    @property
    def n_substeps(self) -> int:
        return int(round(self.ctrl_dt / self.sim_dt))

    def replace(self, **changes) -> "EnvParams":
        return dataclasses.replace(self, **changes)


def validate(p: EnvParams) -> None:
    if p.sim_dt <= 0 or p.ctrl_dt <= 0:
        raise ValueError(f"ctrl_dt ({p.ctrl_dt}) and sim_dt ({p.sim_dt}) must be positive")
    ratio = p.ctrl_dt / p.sim_dt
    if abs(ratio - round(ratio)) > 1e-6 or round(ratio) < 1:
        raise ValueError(
            f"ctrl_dt={p.ctrl_dt} is not a whole multiple of sim_dt={p.sim_dt}; "
            f"pick e.g. ctrl_dt={round(max(ratio, 1)) * p.sim_dt:g}"
        )
    for name in ("kp", "kd", "action_scale", "action_clip"):
        v = getattr(p, name)
        if not (v >= 0 and math.isfinite(v)):
            raise ValueError(f"{name} must be a finite number >= 0, got {v}")
    if len(p.torque_limits) != c.NUM_JOINTS or any(t <= 0 for t in p.torque_limits):
        raise ValueError(f"torque_limits needs 12 positive values, got {p.torque_limits}")
    if p.episode_length < 1:
        raise ValueError(f"episode_length must be >= 1 control step, got {p.episode_length}")
    if p.collision not in ("feet", "full"):
        raise ValueError(f"collision must be 'feet' or 'full', got {p.collision!r}")
    if p.gait_hz <= 0:
        raise ValueError(f"gait_hz must be positive, got {p.gait_hz}")
    if any(lo > hi for lo, hi in zip(p.command_min, p.command_max)):
        raise ValueError(f"command_min {p.command_min} exceeds command_max {p.command_max}")
    r = p.randomization
    for f in dataclasses.fields(Randomization):
        v = getattr(r, f.name)
        if isinstance(v, tuple) and (len(v) != 2 or v[0] > v[1]):
            raise ValueError(f"randomization.{f.name} must be a (low, high) pair with low <= high, got {v}")
    if not 0.0 <= r.latency_prob <= 1.0:
        raise ValueError(f"randomization.latency_prob must be in [0, 1], got {r.latency_prob}")
    for f in dataclasses.fields(ObsNoise):
        if getattr(p.obs_noise, f.name) < 0:
            raise ValueError(f"obs_noise.{f.name} must be >= 0")


def _apply_section(obj, section: str, overrides: dict):
    names = {f.name for f in dataclasses.fields(obj)}
    unknown = sorted(set(overrides) - names)
    if unknown:
        raise ValueError(f"unknown {section} key(s) {unknown}; valid keys: {sorted(names)}")
    return dataclasses.replace(
        obj, **{k: tuple(v) if isinstance(v, list) else v for k, v in overrides.items()}
    )


def make_params(overrides: dict | None = None, **kwargs) -> EnvParams:
    """EnvParams from a (possibly nested) dict, e.g. {"kp": 30, "randomization": {"friction": [0.5, 1]}}.

    Unknown keys raise a ValueError that lists the valid ones.
    """
    overrides = {**(overrides or {}), **kwargs}
    base = EnvParams()
    top = dict(overrides)
    rand = top.pop("randomization", None)
    noise = top.pop("obs_noise", None)
    if isinstance(rand, bool):
        rand = {"enabled": rand}
    randomization = _apply_section(base.randomization, "randomization", rand or {})
    obs_noise = _apply_section(base.obs_noise, "obs_noise", noise or {})
    names = {f.name for f in dataclasses.fields(EnvParams)} - {"randomization", "obs_noise"}
    unknown = sorted(set(top) - names)
    if unknown:
        raise ValueError(f"unknown EnvParams key(s) {unknown}; valid keys: {sorted(names)}")
    top = {k: tuple(v) if isinstance(v, list) else v for k, v in top.items()}
    return dataclasses.replace(base, randomization=randomization, obs_noise=obs_noise, **top)


def nominal_dynamics(p: EnvParams) -> EnvParams:
    """The evaluation env's params: nominal physics, no pushes, no observation noise, but every
    episode's start still drawn (Randomization.dynamics off). With no_randomization a deterministic
    policy runs the same episode in every env, so "0 falls in 10 episodes" would be one episode."""
    return dataclasses.replace(
        p,
        randomization=dataclasses.replace(p.randomization, enabled=True, dynamics=False),
        obs_noise=ObsNoise(0.0, 0.0, 0.0, 0.0),
    )


def no_randomization(p: EnvParams) -> EnvParams:
    """The same params with every randomization and all observation noise turned off."""
    return dataclasses.replace(
        p,
        randomization=dataclasses.replace(p.randomization, enabled=False),
        obs_noise=ObsNoise(0.0, 0.0, 0.0, 0.0),
    )
