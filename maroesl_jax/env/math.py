"""Quaternion helpers (w, x, y, z), shared by the env and the reward helpers (rewards/helpers.py
re-exports them to reward code, with these docstrings)."""

import jax.numpy as jnp


def quat_rotate(q, v):
    """Rotate vectors v [..., 3] by unit quaternions q [..., 4] (w, x, y, z): body to world."""
    w, xyz = q[..., :1], q[..., 1:]
    t = 2.0 * jnp.cross(xyz, v)
    return v + w * t + jnp.cross(xyz, t)


def quat_rotate_inverse(q, v):
    """Rotate vectors v [..., 3] by the inverse of q [..., 4] (w, x, y, z): world to body."""
    conj = jnp.concatenate([q[..., :1], -q[..., 1:]], axis=-1)
    return quat_rotate(conj, v)
