"""The Go2's kinematic reference gait: what a GaitSpec looks like when played by the robot.

`reference_motion(spec, times)`: per-foot clocks from the GaitSpec (offsets, duty), foot
trajectories in the world (stance feet stay put, swing feet follow a minimum-jerk arc), and a
base that moves forward at `spec.forward_speed`, sinks when legs are loaded, rises on flights
(ballistic apex) and pitches/rolls with the front/rear and left/right load balance. The joint
angles come from `leg_ik`, the closed-form inverse kinematics of one leg (abduction, thigh,
knee) from the link geometry in `env.constants`. Pure NumPy, no simulation: the demo clips
render it, and the reference-reward check scores rewards on it.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from maroesl_jax.env import constants as go2
from maroesl_jax.gait import GaitSpec

# Hip (thigh-joint) positions in the base frame, feet FL, FR, RL, RR.
_HIP_X = np.array([go2.HIP_OFFSET_X, go2.HIP_OFFSET_X, -go2.HIP_OFFSET_X, -go2.HIP_OFFSET_X])
_HIP_Y = np.array([go2.HIP_OFFSET_Y, -go2.HIP_OFFSET_Y, go2.HIP_OFFSET_Y, -go2.HIP_OFFSET_Y])
_LEFT = np.array([True, False, True, False])
_THIGH_Y = np.where(_LEFT, go2.THIGH_OFFSET_Y, -go2.THIGH_OFFSET_Y)


@dataclasses.dataclass(frozen=True)
class BodyMotionConfig:
    """How much the base moves with the legs (m, rad). The flight arc is ballistic."""

    compression: float = 0.02  # base sinks this much at mid-stance of a fully loaded stride
    pitch_per_load: float = 0.12  # rad of nose-down pitch per unit front-minus-rear load
    roll_per_load: float = 0.06  # rad of roll per unit left-minus-right load
    ballistic_flight: bool = True  # add the g*T^2/8 apex of each all-feet-in-air phase


@dataclasses.dataclass(frozen=True)
class ReferenceMotion:
    """A kinematic reference gait sampled at `t` (seconds). Feet are FL, FR, RL, RR."""

    t: np.ndarray  # [T]
    phase: np.ndarray  # [T] global gait clock, cycles in [0, 1)
    foot_phase: np.ndarray  # [T, 4] each foot's own clock, cycles; stance while < duty
    contact: np.ndarray  # [T, 4] bool
    swing_progress: np.ndarray  # [T, 4] in [0, 1) during swing, NaN during stance
    base_pos: np.ndarray  # [T, 3] world
    base_rpy: np.ndarray  # [T, 3] roll, pitch, yaw
    base_quat: np.ndarray  # [T, 4] (w, x, y, z)
    foot_world: np.ndarray  # [T, 4, 3] foot-centre targets in the world
    joint_angles: np.ndarray  # [T, 12] FL, FR, RL, RR x (hip, thigh, calf)


def _min_jerk(s: np.ndarray) -> np.ndarray:
    return s * s * s * (10.0 - 15.0 * s + 6.0 * s * s)


def _foot_clocks(spec: GaitSpec, phase: np.ndarray):
    """Per-foot clock, stance flag, stance progress and swing progress for global phases."""
    foot_phase = (phase[..., None] + np.asarray(spec.offsets)) % 1.0
    stance = foot_phase < spec.duty
    stance_s = np.where(stance, foot_phase / spec.duty, 0.0)
    swing_s = np.where(stance, 0.0, (foot_phase - spec.duty) / (1.0 - spec.duty))
    return foot_phase, stance, stance_s, swing_s


def _base_profile(spec: GaitSpec, cfg: BodyMotionConfig, phase: np.ndarray):
    """Base height offset, pitch and roll as periodic functions of the global phase.

    Leg load is a half-sine over each stance; the base sinks with the mean load, pitches with
    front-minus-rear load and rolls with left-minus-right load, so a trot stays level, a pace
    rolls, a bound pitches and a pronk bobs, as their load patterns dictate.
    """
    grid = (np.arange(2048) + 0.5) / 2048
    _, stance, stance_s, _ = _foot_clocks(spec, grid)
    load = np.where(stance, np.sin(np.pi * stance_s), 0.0)  # [G, 4]
    mean_load = load.mean(axis=1)
    z = -cfg.compression * (mean_load - mean_load.mean()) / max(float(mean_load.max()), 1e-6)
    if cfg.ballistic_flight:
        z = z + _flight_arc(stance.any(axis=1), spec.stride_hz)
    front_minus_rear = load[:, :2].mean(1) - load[:, 2:].mean(1)
    left_minus_right = load[:, [0, 2]].mean(1) - load[:, [1, 3]].mean(1)
    pitch = cfg.pitch_per_load * front_minus_rear
    roll = -cfg.roll_per_load * left_minus_right
    idx = np.floor((phase % 1.0) * len(grid)).astype(int) % len(grid)
    return z[idx], pitch[idx], roll[idx]


def _flight_arc(any_stance: np.ndarray, stride_hz: float) -> np.ndarray:
    """Parabolic rise of the base during each all-feet-in-air interval of a periodic grid."""
    n = len(any_stance)
    arc = np.zeros(n)
    if any_stance.all() or not any_stance.any():
        return arc
    start = int(np.argmax(any_stance))  # rotate so the grid starts in stance
    rolled = np.roll(~any_stance, -start)
    i = 0
    while i < n:
        if rolled[i]:
            j = i
            while j < n and rolled[j]:
                j += 1
            duration = (j - i) / n / stride_hz
            apex = go2.GRAVITY * duration**2 / 8.0
            p = (np.arange(i, j) - i + 0.5) / (j - i)
            arc_part = 4.0 * apex * p * (1.0 - p)
            arc[(np.arange(i, j) + start) % n] = arc_part
            i = j
        else:
            i += 1
    return arc


def rpy_to_quat(rpy: np.ndarray) -> np.ndarray:
    """(roll, pitch, yaw) -> quaternion (w, x, y, z), ZYX convention."""
    r, p, y = (rpy[..., i] / 2.0 for i in range(3))
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.stack(
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ],
        axis=-1,
    )


def rpy_to_matrix(rpy: np.ndarray) -> np.ndarray:
    """(roll, pitch, yaw) -> rotation matrix [.., 3, 3], R = Rz(yaw) Ry(pitch) Rx(roll)."""
    r, p, y = rpy[..., 0], rpy[..., 1], rpy[..., 2]
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.stack(
        [
            np.stack([cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr], -1),
            np.stack([sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr], -1),
            np.stack([-sp, cp * sr, cp * cr], -1),
        ],
        -2,
    )


def leg_ik(foot_in_hip: np.ndarray, left: np.ndarray | bool) -> np.ndarray:
    """Joint angles (abduction, thigh, knee) placing the foot centre at `foot_in_hip`.

    foot_in_hip: [..., 3], the foot in the hip body frame (base axes, origin at the hip
    abduction joint). Closed form: abduction puts the foot in the leg plane, the knee angle
    follows from the law of cosines on the thigh and the (slightly offset) calf, the thigh
    angle aligns the leg with the target. Unreachable targets are clamped to full extension.
    """
    p = np.asarray(foot_in_hip, dtype=np.float64)
    d = np.where(left, go2.THIGH_OFFSET_Y, -go2.THIGH_OFFSET_Y)
    y, z = p[..., 1], p[..., 2]
    rho2 = y * y + z * z
    pz = -np.sqrt(np.maximum(rho2 - d * d, 1e-12))  # foot height in the leg plane
    q_hip = np.arctan2(z, y) - np.arctan2(pz, d)
    q_hip = (q_hip + np.pi) % (2 * np.pi) - np.pi
    px = p[..., 0]
    l1 = go2.THIGH_LENGTH
    cx, cz = go2.FOOT_OFFSET_X, -go2.CALF_LENGTH
    lc = math.hypot(cx, cz)
    beta = math.atan2(-cx, -cz)
    reach2 = px * px + pz * pz
    cos_k = np.clip((reach2 - l1 * l1 - lc * lc) / (2 * l1 * lc), -1.0, 1.0)
    q_knee = -np.arccos(cos_k) - beta
    # Leg vector with the thigh vertical: (0, -l1) + R(q_knee) c, in the (x, z) plane.
    vx = cx * np.cos(q_knee) + cz * np.sin(q_knee)
    vz = -l1 - cx * np.sin(q_knee) + cz * np.cos(q_knee)
    q_thigh = np.arctan2(-px, -pz) - np.arctan2(-vx, -vz)
    return np.stack([q_hip, q_thigh, q_knee], axis=-1)


def leg_fk(q: np.ndarray, left: np.ndarray | bool) -> np.ndarray:
    """Foot centre in the hip body frame for joint angles (abduction, thigh, knee); inverse of leg_ik."""
    q = np.asarray(q, dtype=np.float64)
    qh, qt, qk = q[..., 0], q[..., 1], q[..., 2]
    d = np.where(left, go2.THIGH_OFFSET_Y, -go2.THIGH_OFFSET_Y)
    cx, cz = go2.FOOT_OFFSET_X, -go2.CALF_LENGTH
    # In the leg plane: rotate the calf by the knee, add the thigh, rotate by the thigh angle.
    vx = cx * np.cos(qk) + cz * np.sin(qk)
    vz = -go2.THIGH_LENGTH - cx * np.sin(qk) + cz * np.cos(qk)
    px = vx * np.cos(qt) + vz * np.sin(qt)
    pz = -vx * np.sin(qt) + vz * np.cos(qt)
    y = d * np.cos(qh) - pz * np.sin(qh)
    z = d * np.sin(qh) + pz * np.cos(qh)
    return np.stack([px, y, z], axis=-1)


def reference_motion(
    spec: GaitSpec, times: np.ndarray, x0: float = 0.0, body: BodyMotionConfig = BodyMotionConfig()
) -> ReferenceMotion:
    """The kinematic reference gait of `spec` at `times` (s). Pure function of its inputs.

    Stance feet are fixed in the world: the stance stroke is L = v * duty / f, so the foot's
    rearward sweep relative to the hip exactly cancels the base's advance. Swing feet move
    forward by L relative to the hip on a minimum-jerk profile and lift `foot_clearance`.
    """
    t = np.asarray(times, dtype=np.float64)
    v, f = spec.forward_speed, spec.stride_hz
    phase = (t * f) % 1.0
    foot_phase, stance, stance_s, swing_s = _foot_clocks(spec, phase)
    stroke = v * spec.duty / f
    rel_x = np.where(stance, stroke / 2 - stroke * stance_s, -stroke / 2 + stroke * _min_jerk(swing_s))
    lift = np.where(stance, 0.0, 64.0 * swing_s**3 * (1.0 - swing_s) ** 3)
    base_x = x0 + v * t
    foot_world = np.stack(
        [
            base_x[:, None] + _HIP_X[None, :] + go2.FOOT_OFFSET_X + rel_x,
            np.broadcast_to(_HIP_Y + _THIGH_Y, rel_x.shape),
            go2.FOOT_RADIUS + spec.foot_clearance * lift,
        ],
        axis=-1,
    )
    dz, pitch, roll = _base_profile(spec, body, phase)
    base_pos = np.stack([base_x, np.zeros_like(t), spec.base_height + dz], axis=-1)
    rpy = np.stack([roll, pitch, np.zeros_like(t)], axis=-1)
    rot = rpy_to_matrix(rpy)  # [T, 3, 3]
    foot_in_base = np.einsum("tji,tfj->tfi", rot, foot_world - base_pos[:, None, :])
    hip_in_base = np.stack([_HIP_X, _HIP_Y, np.zeros(4)], axis=-1)
    q = leg_ik(foot_in_base - hip_in_base[None], _LEFT[None, :])  # [T, 4, 3]
    swing_progress = np.where(stance, np.nan, swing_s)
    return ReferenceMotion(
        t=t,
        phase=phase,
        foot_phase=foot_phase,
        contact=stance,
        swing_progress=swing_progress,
        base_pos=base_pos,
        base_rpy=rpy,
        base_quat=rpy_to_quat(rpy),
        foot_world=foot_world,
        joint_angles=q.reshape(len(t), 12),
    )
