"""`RewardState`: the one thing a reward function may read.

Every field is documented here, once, with its unit, frame and per-env shape. The
same metadata drives `reward_state_doc()` (the text a VLM is shown), the compiler's
checks and `random_reward_state()` (the test batch the compiler runs candidates on).
The state is also the payload of the offline dataset, so it stays compact: one
entry per env per control step, float32 except the contact flags.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from flax import struct


def _field(shape: tuple, unit: str, frame: str, doc: str, dtype: str = "float32"):
    return struct.field(metadata=dict(shape=shape, unit=unit, frame=frame, doc=doc, dtype=dtype))


@struct.dataclass
class RewardState:
    """Per-env snapshot after a control step. Shapes below are per env; a batch adds leading axes."""

    # --- base ---
    base_pos: jax.Array = _field(
        (3,), "m", "world", "Base (trunk) origin position; z is the height above the flat floor."
    )
    base_quat: jax.Array = _field(
        (4,), "-", "world", "Base orientation quaternion (w, x, y, z), body to world."
    )
    base_lin_vel: jax.Array = _field((3,), "m/s", "body", "Base linear velocity: x forward, y left, z up.")
    base_ang_vel: jax.Array = _field(
        (3,), "rad/s", "body", "Base angular velocity (roll rate, pitch rate, yaw rate)."
    )
    projected_gravity: jax.Array = _field(
        (3,), "-", "body", "Unit gravity direction in the body frame; (0, 0, -1) when level."
    )
    base_height: jax.Array = _field(
        (), "m", "world", "Base origin height above the floor (same as base_pos[..., 2])."
    )
    # --- joints (order FL, FR, RL, RR; each hip-abduction, thigh, calf) ---
    joint_pos: jax.Array = _field(
        (12,), "rad", "joint", "Joint angles, legs FL, FR, RL, RR, each (hip, thigh, calf)."
    )
    default_joint_pos: jax.Array = _field(
        (12,), "rad", "joint", "Standing pose the actions are offsets from."
    )
    joint_vel: jax.Array = _field((12,), "rad/s", "joint", "Joint velocities.")
    joint_lower: jax.Array = _field((12,), "rad", "joint", "Lower joint limits.")
    joint_upper: jax.Array = _field((12,), "rad", "joint", "Upper joint limits.")
    torque: jax.Array = _field(
        (12,), "N*m", "joint", "Applied joint torques after clipping to the motor limits."
    )
    # --- actions ---
    action: jax.Array = _field(
        (12,), "-", "joint", "Policy action this step (joint target = default + action_scale * action)."
    )
    last_action: jax.Array = _field((12,), "-", "joint", "Policy action of the previous step.")
    # --- feet (order FL, FR, RL, RR) ---
    foot_contact: jax.Array = _field((4,), "bool", "-", "True where a foot touches the floor.", dtype="bool")
    last_contact: jax.Array = _field((4,), "bool", "-", "foot_contact of the previous step.", dtype="bool")
    foot_force: jax.Array = _field((4,), "N", "world", "Normal contact force on each foot (0 in the air).")
    foot_pos: jax.Array = _field((4, 3), "m", "world", "Foot centre positions.")
    foot_vel: jax.Array = _field((4, 3), "m/s", "world", "Foot linear velocities.")
    foot_height: jax.Array = _field(
        (4,), "m", "world", "Foot centre height above the floor minus the foot radius (0 on the ground)."
    )
    air_time: jax.Array = _field(
        (4,),
        "s",
        "-",
        "Time since the foot left the ground; on the touchdown step it "
        "still holds the whole swing time, then 0 in stance.",
    )
    contact_time: jax.Array = _field(
        (4,),
        "s",
        "-",
        "Time since the foot touched down; on the lift-off step it "
        "still holds the whole stance time, then 0 in swing.",
    )
    # --- task ---
    command: jax.Array = _field(
        (3,), "m/s, m/s, rad/s", "body", "Commanded (forward velocity, lateral velocity, yaw rate)."
    )
    gait_phase: jax.Array = _field(
        (), "cycles", "-", "Global gait clock in [0, 1); advances by gait_hz * dt each step."
    )
    gait_hz: jax.Array = _field((), "Hz", "-", "Gait clock frequency (strides per second).")
    dt: jax.Array = _field((), "s", "-", "Control time step.")


def reward_state_fields() -> tuple[dataclasses.Field, ...]:
    return tuple(f for f in dataclasses.fields(RewardState))


FIELD_NAMES: tuple[str, ...] = tuple(f.name for f in reward_state_fields())


def reward_state_doc() -> str:
    """The field table a reward writer (VLM or human) is shown, generated from the metadata above."""
    lines = [
        "RewardState `s` (one entry per env; every array has a leading batch axis N):",
        "| field | shape | dtype | unit | frame | meaning |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for f in reward_state_fields():
        m = f.metadata
        shape = "[N" + "".join(f", {d}" for d in m["shape"]) + "]"
        lines.append(f"| s.{f.name} | {shape} | {m['dtype']} | {m['unit']} | {m['frame']} | {m['doc']} |")
    lines.append("Feet are ordered FL, FR, RL, RR. Joints are FL, FR, RL, RR legs, each (hip, thigh, calf).")
    return "\n".join(lines)


def random_reward_state(key: jax.Array, batch: int) -> RewardState:
    """A finite random batch with plausible ranges, for tracing and checking reward code."""
    values = {}
    keys = jax.random.split(key, len(FIELD_NAMES))
    for k, f in zip(keys, reward_state_fields()):
        shape = (batch, *f.metadata["shape"])
        if f.metadata["dtype"] == "bool":
            values[f.name] = jax.random.bernoulli(k, 0.5, shape)
        else:
            values[f.name] = jax.random.uniform(k, shape, minval=-1.0, maxval=1.0)
    quat = jax.random.normal(keys[1], (batch, 4))
    values["base_quat"] = quat / jnp.linalg.norm(quat, axis=-1, keepdims=True)
    grav = jax.random.normal(keys[4], (batch, 3))
    values["projected_gravity"] = grav / jnp.linalg.norm(grav, axis=-1, keepdims=True)
    values["base_height"] = 0.3 + 0.05 * values["base_height"]
    for name in ("foot_force",):
        values[name] = 60.0 * (values[name] + 1.0)
    for name in ("foot_height", "air_time", "contact_time"):
        values[name] = 0.1 * (values[name] + 1.0)
    values["joint_lower"] = values["default_joint_pos"] - 1.5
    values["joint_upper"] = values["default_joint_pos"] + 1.5
    values["gait_phase"] = 0.5 * (values["gait_phase"] + 1.0)
    values["gait_hz"] = 2.5 + 0.5 * values["gait_hz"]
    values["dt"] = jnp.full((batch,), 0.02)
    return RewardState(**values)
