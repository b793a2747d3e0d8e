"""The helper functions reward code may call, besides `jnp` and the fields of `s`.

Every helper is a pure jnp function that works on batched arrays (leading batch axes, feature
axis last). This module is the single source of what reward code can call: the compiler puts
exactly `HELPERS` into the reward's namespace and `helpers_doc()` is the text a VLM is shown.

Gait clock convention (maroesl_jax/gait.py): feet FL, FR, RL, RR; a foot's own phase is
(global phase + its offset) mod 1, and the foot is in stance while that phase is below the duty.
"""

from __future__ import annotations

import inspect

import jax
import jax.numpy as jnp

from maroesl_jax.env.math import quat_rotate, quat_rotate_inverse  # noqa: F401 (reward helpers)

# Width of the normal-CDF smoothing of the desired contact, as in Walk These Ways.
CONTACT_KAPPA = 0.07


def exp_kernel(err_sq, sigma):
    """exp(-err_sq / sigma): 1 at zero error, falling with the squared error. Typical sigma 0.25."""
    return jnp.exp(-err_sq / sigma)


def quat_to_yaw(q):
    """Heading angle (rad, about world z) of quaternions q [..., 4] (w, x, y, z)."""
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return jnp.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def wrap_to_pi(angle):
    """Wrap angles (rad) to [-pi, pi)."""
    return (angle + jnp.pi) % (2.0 * jnp.pi) - jnp.pi


def foot_phases(phase, offsets):
    """Per-foot gait phase [..., 4] in [0, 1): (phase[..., None] + offsets) mod 1.

    phase: global gait clock [...] (s.gait_phase). offsets: 4 numbers (FL, FR, RL, RR), cycles.
    """
    offsets = jnp.asarray(offsets, dtype=jnp.float32)
    return jnp.mod(jnp.asarray(phase)[..., None] + offsets, 1.0)


def _stance_swing_clock(foot_phase, duty):
    """Warp a foot phase so stance spans [0, 0.5) and swing [0.5, 1), whatever the duty."""
    duty = jnp.asarray(duty, dtype=jnp.float32)
    if duty.ndim:
        duty = duty[..., None]
    in_stance = foot_phase < duty
    stance = 0.5 * foot_phase / duty
    swing = 0.5 + 0.5 * (foot_phase - duty) / (1.0 - duty)
    return jnp.where(in_stance, stance, swing)


def phase_contact_target(phase, offsets, duty, kappa=CONTACT_KAPPA):
    """Desired stance probability [..., 4] in [0, 1] of each foot from the gait clock.

    1 in the middle of a foot's stance, 0 in the middle of its swing, with normal-CDF edges of
    width kappa (in warped cycles) so a reward built on it is smooth (Walk-These-Ways style).
    phase: s.gait_phase [...]; offsets: 4 per-foot offsets (FL, FR, RL, RR); duty: stance fraction.
    """
    clock = _stance_swing_clock(foot_phases(phase, offsets), duty)
    cdf = lambda x: jax.scipy.special.ndtr(x / kappa)  # noqa: E731
    this_cycle = cdf(clock) * (1.0 - cdf(clock - 0.5))
    next_cycle = cdf(clock - 1.0) * (1.0 - cdf(clock - 1.5))
    return this_cycle + next_cycle


def swing_height_target(phase, offsets, duty, height):
    """Desired foot height [..., 4] (m): 0 in stance, a sine arch peaking at `height` mid-swing."""
    foot_phase = foot_phases(phase, offsets)
    duty = jnp.asarray(duty, dtype=jnp.float32)
    if duty.ndim:
        duty = duty[..., None]
    swing_progress = jnp.clip((foot_phase - duty) / (1.0 - duty), 0.0, 1.0)
    return jnp.where(foot_phase < duty, 0.0, height * jnp.sin(jnp.pi * swing_progress))


# Name -> function, exactly what reward code sees.
HELPERS = {
    f.__name__: f
    for f in (
        exp_kernel,
        quat_rotate,
        quat_rotate_inverse,
        quat_to_yaw,
        wrap_to_pi,
        foot_phases,
        phase_contact_target,
        swing_height_target,
    )
}


def helpers_doc() -> str:
    """One line per helper: signature and first docstring line, for the VLM prompt."""
    lines = ["Helpers (already defined; call them directly):"]
    for name, f in HELPERS.items():
        sig = str(inspect.signature(f))
        doc = inspect.getdoc(f).splitlines()[0]
        lines.append(f"- {name}{sig}: {doc}")
    return "\n".join(lines)
