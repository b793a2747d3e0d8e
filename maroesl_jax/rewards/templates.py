"""Built-in reward templates: reward *source text* from a GaitSpec and a set of term weights.

The offline designer emits these instead of asking a VLM, and they are written in exactly the
format a VLM must use (compiler.py), so they pass through the same compiler and serve as worked
examples in prompts. `reward_source(spec, weights)` is the whole API; different specs or weights
give different sources, hence different candidates.

Scale convention (MuJoCo Playground style): each term is computed unscaled, then
component = dt * scale * term, and total = sum of the components, so the components add up to
the total and a per-second weight does not change with the control rate. The total is not clipped
at zero unless `RewardWeights.clip_at_zero` asks for it (then the components no longer sum to it).

Terms (positive scale = reward, negative = penalty):
- tracking_lin_vel / tracking_ang_vel: exp(-err^2 / sigma) on the commanded body velocity and
  yaw rate (s.command, which the env sets from the task). sigma is 0.25 for the yaw rate and for
  commands of 0.6 m/s and up; below, the velocity sigma shrinks with the square of the command
  speed read from s.command (`lin_tracking_sigma`; floor 0.15 m/s), so standing still keeps 24 %
  of the term at any command from 0.15 to 0.6 m/s.
- gait_contact: agreement of the foot contacts with the gait clock's desired contact
  (phase_contact_target: per-foot phase = (s.gait_phase + offset) mod 1, stance while < duty,
  normal-CDF edges with kappa 0.07 as in Walk These Ways).
- gait_swing_force / gait_stance_vel: Walk-These-Ways shaped penalties on contact force of feet
  that should be in the air and on velocity of feet that should be planted.
- feet_clearance: squared error to a swing-height arch peaking at the spec's clearance, in swing.
- feet_slip: horizontal speed of feet in contact.
- base_height, orientation, lin_vel_z, ang_vel_xy: keep the trunk at height, level and calm.
- action_rate, torques (|tau|_2 + |tau|_1), joint_limits (beyond 95 % of the range).
"""

from __future__ import annotations

import dataclasses
import math

from maroesl_jax.gait import GaitSpec

# Fixed shape parameters of the terms (the weights are what candidates vary).
TRACKING_SIGMA = 0.25  # (m/s)^2 and (rad/s)^2
# At slower commands a fixed sigma is flat: with 0.25, pronking at 0.2 m/s under a 0.3 m/s command
# kept 99 % of the reward and PPO ran the pronk 23 % slow (H100, H200); scaled (0.0625 at 0.3 m/s)
# it ran 3 % slow with fewer training falls (H200, benchmarks/RESULTS.md).
TRACKING_SIGMA_SPEED = 0.6  # m/s at and above which the velocity sigma is TRACKING_SIGMA
TRACKING_SIGMA_MIN_SPEED = 0.15  # m/s; keeps the sigma > 0 for in-place skills (hop, stand)
FORCE_SIGMA = 100.0  # N^2, WTW
FOOT_VEL_SIGMA = 1.0  # (m/s)^2
SOFT_LIMIT = 0.95  # fraction of the joint range that is free of penalty


@dataclasses.dataclass(frozen=True)
class RewardWeights:
    """Scale of every template term, per second (0 drops the term from the source).

    The defaults follow Playground's Go1 joystick and Walk These Ways, which train a Go2-sized
    robot to a clock-driven gait with PPO.
    """

    tracking_lin_vel: float = 1.0
    tracking_ang_vel: float = 0.5
    gait_contact: float = 1.5
    gait_swing_force: float = -1.0
    gait_stance_vel: float = -1.0
    feet_clearance: float = -20.0
    feet_slip: float = -0.1
    base_height: float = -10.0
    orientation: float = -5.0
    lin_vel_z: float = -2.0
    ang_vel_xy: float = -0.05
    action_rate: float = -0.01
    torques: float = -2e-4
    joint_limits: float = -1.0
    clip_at_zero: bool = False  # Playground clips the total at 0; off by default here

    def __post_init__(self):
        for name, value in self.terms(include_zero=True).items():
            if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value):
                raise ValueError(f"RewardWeights.{name} must be a finite number, got {value!r}")

    def terms(self, include_zero: bool = False) -> dict[str, float]:
        """Term name -> scale, in the fixed template order (zero weights left out by default)."""
        out = {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name != "clip_at_zero"}
        return out if include_zero else {k: float(v) for k, v in out.items() if v != 0}

    def replace(self, **changes) -> "RewardWeights":
        return dataclasses.replace(self, **changes)


DEFAULT_WEIGHTS = RewardWeights()
TERM_NAMES = tuple(DEFAULT_WEIGHTS.terms(include_zero=True))

# A gait whose clock has all four feet in the air this much of a stride is a flight gait.
FLIGHT_AERIAL_MIN = 0.25
# Flight gaits: the trunk must rise and fall, so no vertical-velocity penalty and a soft height
# term, and heavier foot timing. (Measured: with the walking-gait weights a 2 Hz pronk kept
# its feet down 55 % of the time instead of 45 % and did not become periodic.)
FLIGHT_CHANGES = dict(lin_vel_z=0.0, base_height=-2.0, gait_contact=2.5, gait_swing_force=-2.0)


def lin_tracking_sigma(forward_speed: float) -> float:
    """Velocity-tracking sigma, (m/s)^2, for a commanded speed: what the template's code computes
    from s.command at every step (kept here for tests and tables)."""
    speed = max(abs(float(forward_speed)), TRACKING_SIGMA_MIN_SPEED)
    return TRACKING_SIGMA * min(1.0, (speed / TRACKING_SIGMA_SPEED) ** 2)


def clock_aerial_fraction(spec: GaitSpec, samples: int = 400) -> float:
    """Fraction of the gait clock during which the spec wants every foot in swing."""
    phase = [i / samples for i in range(samples)]
    return sum(all((p + o) % 1.0 >= spec.duty for o in spec.offsets) for p in phase) / samples


def default_weights(spec: GaitSpec) -> RewardWeights:
    """The template weights for a gait: DEFAULT_WEIGHTS, with FLIGHT_CHANGES for flight gaits."""
    if clock_aerial_fraction(spec) >= FLIGHT_AERIAL_MIN:
        return DEFAULT_WEIGHTS.replace(**FLIGHT_CHANGES)
    return DEFAULT_WEIGHTS


# Python (reward format) expression of each unscaled term, [N]. `desired` and `contact` are [N, 4].
_TERM_CODE = {
    "tracking_lin_vel": "exp_kernel(jnp.sum(jnp.square(s.command[:, :2] - s.base_lin_vel[:, :2]), axis=-1), lin_sigma)",
    "tracking_ang_vel": "exp_kernel(jnp.square(s.command[:, 2] - s.base_ang_vel[:, 2]), TRACKING_SIGMA)",
    "gait_contact": "jnp.mean(desired * contact + (1.0 - desired) * (1.0 - contact), axis=-1)",
    "gait_swing_force": "jnp.mean((1.0 - desired) * (1.0 - jnp.exp(-jnp.square(s.foot_force) / FORCE_SIGMA)), axis=-1)",
    "gait_stance_vel": "jnp.mean(desired * (1.0 - jnp.exp(-jnp.sum(jnp.square(s.foot_vel), axis=-1) "
    "/ FOOT_VEL_SIGMA)), axis=-1)",
    "feet_clearance": "jnp.sum((1.0 - desired) * jnp.square(s.foot_height - swing_height), axis=-1)",
    "feet_slip": "jnp.sum(contact * jnp.sum(jnp.square(s.foot_vel[:, :, :2]), axis=-1), axis=-1)",
    "base_height": "jnp.square(s.base_height - TARGET_HEIGHT)",
    "orientation": "jnp.sum(jnp.square(s.projected_gravity[:, :2]), axis=-1)",
    "lin_vel_z": "jnp.square(s.base_lin_vel[:, 2])",
    "ang_vel_xy": "jnp.sum(jnp.square(s.base_ang_vel[:, :2]), axis=-1)",
    "action_rate": "jnp.sum(jnp.square(s.action - s.last_action), axis=-1)",
    "torques": "jnp.linalg.norm(s.torque, axis=-1) + jnp.sum(jnp.abs(s.torque), axis=-1)",
    "joint_limits": "jnp.sum(jnp.maximum(jnp.abs(s.joint_pos - joint_mid) - joint_half_range, 0.0), axis=-1)",
}
_TERM_COMMENTS = {
    "tracking_lin_vel": "follow the commanded forward/lateral velocity (body frame)",
    "tracking_ang_vel": "follow the commanded yaw rate",
    "gait_contact": "feet in contact exactly when the gait clock says stance",
    "gait_swing_force": "no ground force on feet that should swing",
    "gait_stance_vel": "no foot motion while a foot should be planted",
    "feet_clearance": "lift swing feet along an arch up to CLEARANCE",
    "feet_slip": "planted feet do not slide",
    "base_height": "keep the trunk at TARGET_HEIGHT",
    "orientation": "keep the trunk level",
    "lin_vel_z": "no bouncing of the trunk",
    "ang_vel_xy": "no roll/pitch rates",
    "action_rate": "smooth actions",
    "torques": "low torques",
    "joint_limits": f"stay inside {SOFT_LIMIT:.0%} of the joint ranges",
}
assert set(_TERM_CODE) == set(TERM_NAMES) == set(_TERM_COMMENTS)


def _num(x: float) -> str:
    """A short float literal that reads back to (nearly) x."""
    return repr(float(f"{float(x):.6g}"))


def reward_source(spec: GaitSpec, weights: RewardWeights | None = None) -> str:
    """Reward source text (compiler format) for a gait spec and term weights
    (default: `default_weights(spec)`)."""
    if not isinstance(spec, GaitSpec):
        raise TypeError(
            f"reward_source needs a GaitSpec, got {type(spec).__name__}; e.g. GaitSpec.for_gait('trot')"
        )
    weights = default_weights(spec) if weights is None else weights
    if not isinstance(weights, RewardWeights):
        raise TypeError(f"weights must be a RewardWeights, got {type(weights).__name__}")
    scales = weights.terms()
    if not scales:
        raise ValueError("every RewardWeights term is 0: a reward needs at least one term")
    uses = set(scales)
    needs_desired = uses & {"gait_contact", "gait_swing_force", "gait_stance_vel", "feet_clearance"}
    needs_contact = uses & {"gait_contact", "feet_slip"}

    offsets = ", ".join(_num(o) for o in spec.offsets)
    lines = [
        f'"""Built-in reward template: {spec.name}, {_num(spec.stride_hz)} Hz, duty {_num(spec.duty)} '
        '(maroesl_jax.rewards.templates)."""',
        "# Task: the env runs the gait clock s.gait_phase at s.gait_hz and sets the command s.command;",
        "# both come from the same gait spec, whose stride frequency and speed are listed for the reader.",
        f"GAIT = {spec.name!r}",
        f"STRIDE_HZ = {_num(spec.stride_hz)}",
        f"FORWARD_SPEED = {_num(spec.forward_speed)}  # m/s",
        f"GAIT_OFFSETS = ({offsets})  # phase offsets of FL, FR, RL, RR in cycles",
        f"DUTY = {_num(spec.duty)}  # stance fraction of each foot's cycle",
        f"TARGET_HEIGHT = {_num(spec.base_height)}  # m",
        f"CLEARANCE = {_num(spec.foot_clearance)}  # peak swing-foot height, m",
        f"TRACKING_SIGMA = {_num(TRACKING_SIGMA)}  # (m/s)^2 at >= SIGMA_SPEED, and (rad/s)^2 for the yaw rate",
        f"SIGMA_SPEED = {_num(TRACKING_SIGMA_SPEED)}  # m/s; slower commands get a tighter velocity sigma",
        f"SIGMA_MIN_SPEED = {_num(TRACKING_SIGMA_MIN_SPEED)}  # m/s",
        f"FORCE_SIGMA = {_num(FORCE_SIGMA)}  # N^2",
        f"FOOT_VEL_SIGMA = {_num(FOOT_VEL_SIGMA)}  # (m/s)^2",
        f"SOFT_LIMIT = {_num(SOFT_LIMIT)}",
        "# Per-second scale of each term; component = dt * scale * term, total = sum of components.",
        "SCALES = {",
        *(f"    {name!r}: {_num(scale)}," for name, scale in scales.items()),
        "}",
        "",
        "",
        "def compute_reward(s):",
    ]
    body = []
    if needs_desired:
        body.append("desired = phase_contact_target(s.gait_phase, GAIT_OFFSETS, DUTY)  # [N, 4], 1 = stance")
    if needs_contact:
        body.append("contact = s.foot_contact.astype(jnp.float32)  # [N, 4]")
    if "feet_clearance" in uses:
        body.append(
            "swing_height = swing_height_target(s.gait_phase, GAIT_OFFSETS, DUTY, CLEARANCE)  # [N, 4]"
        )
    if "tracking_lin_vel" in uses:
        body.append(
            "# the velocity sigma follows the command: a flat kernel would barely tell 0.2 from 0.3 m/s"
        )
        body.append(
            "speed = jnp.maximum(jnp.sqrt(jnp.sum(jnp.square(s.command[:, :2]), axis=-1)), SIGMA_MIN_SPEED)"
        )
        body.append("lin_sigma = TRACKING_SIGMA * jnp.minimum(1.0, jnp.square(speed / SIGMA_SPEED))  # [N]")
    if "joint_limits" in uses:
        body.append("joint_mid = 0.5 * (s.joint_lower + s.joint_upper)")
        body.append("joint_half_range = 0.5 * SOFT_LIMIT * (s.joint_upper - s.joint_lower)")
    body.append("terms = {}")
    for name in scales:
        body.append(f"# {_TERM_COMMENTS[name]}")
        body.append(f"terms[{name!r}] = {_TERM_CODE[name]}")
    body.append("components = {name: s.dt * SCALES[name] * value for name, value in terms.items()}")
    body.append("total = sum(components.values())")
    if weights.clip_at_zero:
        body.append("total = jnp.maximum(total, 0.0)  # clipped at zero, as asked by the weights")
    body.append("return total, components")
    lines += ["    " + b for b in body]
    return "\n".join(lines) + "\n"
