"""Small quaternion helpers (w, x, y, z), shared by the env and the reward helpers."""

import jax.numpy as jnp


def quat_rotate(q, v):
    """Rotate vector v by unit quaternion q (body -> world). Broadcasts over leading axes."""
    w, xyz = q[..., :1], q[..., 1:]
    t = 2.0 * jnp.cross(xyz, v)
    return v + w * t + jnp.cross(xyz, t)


def quat_rotate_inverse(q, v):
    """Rotate vector v by the inverse of q (world -> body)."""
    conj = jnp.concatenate([q[..., :1], -q[..., 1:]], axis=-1)
    return quat_rotate(conj, v)


def yaw_quat(yaw):
    return jnp.stack([jnp.cos(yaw / 2), jnp.zeros_like(yaw), jnp.zeros_like(yaw), jnp.sin(yaw / 2)], axis=-1)
