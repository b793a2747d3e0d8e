"""Trunk, hip and thigh clearance above the floor, from kinematics alone.

The training model collides only the feet, so a policy can learn to sit on its haunches or
drag a thigh: MJX lets the body sink through the floor, and the full-collision model of the
sim-to-sim check then calls it a fall. These shapes are the full model's trunk, hip and
thigh collision geoms; their lowest points (the floor is the plane z = 0) let the feet-only
env end an episode on the same body-floor contacts the full model would see, at the cost
of a few matrix products instead of more contact pairs.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import mujoco
import numpy as np

from maroesl_jax.env import constants as c
from maroesl_jax.treeutil import StaticArray

CHECKED_BODIES = ("base",) + tuple(f"{leg}_{part}" for leg in c.LEGS for part in ("hip", "thigh"))


@dataclasses.dataclass(frozen=True, eq=False)  # static under jit: compared and hashed by value below
class BodyShapes:
    """Collision primitives in their bodies' frames."""

    body_ids: np.ndarray  # [G] int
    local_pos: np.ndarray  # [G, 3]
    local_rot: np.ndarray  # [G, 3, 3] geom frame in body frame
    box_half: np.ndarray  # [G, 3] box half extents (0 for other types)
    axis_half: np.ndarray  # [G] capsule/cylinder half length along the geom z axis
    radius: np.ndarray  # [G] sphere/capsule/cylinder radius
    is_cylinder: np.ndarray  # [G] bool: a flat end (its rim, not a hemisphere, is lowest)

    def __post_init__(self):
        # jit hashes static metadata on every call: build the by-value key once
        object.__setattr__(
            self, "_key", tuple(StaticArray(getattr(self, f.name)) for f in dataclasses.fields(self))
        )

    def __eq__(self, other) -> bool:
        return isinstance(other, BodyShapes) and self._key == other._key

    def __hash__(self) -> int:
        return hash(self._key)


def body_shapes(
    full_model: mujoco.MjModel, bodies=CHECKED_BODIES, target: mujoco.MjModel | None = None
) -> BodyShapes:
    """The colliding geoms of `bodies` in the full-collision model, with body ids of `target`
    (the model whose poses will be checked; default: full_model), matched by body name."""
    ids = {mujoco.mj_name2id(full_model, mujoco.mjtObj.mjOBJ_BODY, b) for b in bodies}
    box_t, capsule_t, sphere_t, cylinder_t = (
        int(t)
        for t in (
            mujoco.mjtGeom.mjGEOM_BOX,
            mujoco.mjtGeom.mjGEOM_CAPSULE,
            mujoco.mjtGeom.mjGEOM_SPHERE,
            mujoco.mjtGeom.mjGEOM_CYLINDER,
        )
    )
    rows = []
    for g in range(full_model.ngeom):
        collides = full_model.geom_contype[g] or full_model.geom_conaffinity[g]
        if full_model.geom_bodyid[g] not in ids or not collides:
            continue
        kind, size = int(full_model.geom_type[g]), full_model.geom_size[g]
        if kind not in (box_t, capsule_t, sphere_t, cylinder_t):
            raise ValueError(f"body clearance: geom {g} has unsupported type {kind}")
        rot = np.zeros(9)
        mujoco.mju_quat2Mat(rot, full_model.geom_quat[g])
        box = size if kind == box_t else np.zeros(3)
        rad = 0.0 if kind == box_t else size[0]
        half = size[1] if kind in (capsule_t, cylinder_t) else 0.0
        rows.append(
            (
                full_model.geom_bodyid[g],
                full_model.geom_pos[g],
                rot.reshape(3, 3),
                box,
                half,
                rad,
                kind == cylinder_t,
            )
        )
    if not rows:
        raise ValueError(
            f"body clearance: no colliding geoms on {bodies} (is this the full-collision model?)"
        )
    cols = list(zip(*rows))
    body_ids = np.array(cols[0], np.int32)
    if target is not None:
        names = [mujoco.mj_id2name(full_model, mujoco.mjtObj.mjOBJ_BODY, int(b)) for b in body_ids]
        body_ids = np.array([mujoco.mj_name2id(target, mujoco.mjtObj.mjOBJ_BODY, n) for n in names], np.int32)
        if (body_ids < 0).any():
            missing = sorted({n for n, b in zip(names, body_ids) if b < 0})
            raise ValueError(f"body clearance: the model has no bodies named {missing}")
    return BodyShapes(
        body_ids=body_ids,
        local_pos=np.array(cols[1], np.float32),
        local_rot=np.array(cols[2], np.float32),
        box_half=np.array(cols[3], np.float32),
        axis_half=np.array(cols[4], np.float32),
        radius=np.array(cols[5], np.float32),
        is_cylinder=np.array(cols[6], bool),
    )


def lowest_points(shapes: BodyShapes, xpos, xmat):
    """Height [G] of each shape's lowest point, from body positions [nbody, 3] and
    orientations [nbody, 3, 3] (mjx.Data.xpos / xmat under jit, or MjData's reshaped in NumPy)."""
    xp = np if isinstance(xpos, np.ndarray) else jnp  # NumPy in the CPU MuJoCo loop: no dispatch cost
    pos = xpos[shapes.body_ids] + xp.einsum("gij,gj->gi", xmat[shapes.body_ids], shapes.local_pos)
    rot = xp.einsum("gij,gjk->gik", xmat[shapes.body_ids], shapes.local_rot)
    up = rot[:, 2, :]  # world z of each geom axis
    box = xp.sum(xp.abs(up) * shapes.box_half, axis=-1)
    along = xp.abs(up[:, 2]) * shapes.axis_half
    side = xp.where(shapes.is_cylinder, xp.sqrt(xp.clip(1.0 - up[:, 2] ** 2, 0.0, 1.0)), 1.0) * shapes.radius
    return pos[:, 2] - box - along - side


def body_on_floor(shapes: BodyShapes, xpos, xmat, margin: float = 0.0):
    """True when a trunk, hip or thigh geom reaches below the floor (plus `margin`)."""
    xp = np if isinstance(xpos, np.ndarray) else jnp
    return xp.any(lowest_points(shapes, xpos, xmat) < margin)
