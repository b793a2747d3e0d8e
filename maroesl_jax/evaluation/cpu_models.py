"""The CPU MuJoCo models a policy is deployed on in sim-to-sim, and where our controller's
inputs and outputs live in each, found by name, not by index.

    plant = our_plant("full", timestep=0.002, iterations=100, ls_iterations=50, cone="elliptic")
    plant = menagerie_plant(None, timestep=0.002, ...)   # MuJoCo Menagerie's Go2, read at run time

MuJoCo Menagerie's Go2 (BSD-3) is a model nobody here wrote. It is never copied into the
repo: it is read from ../shared/reference/menagerie_go2/ beside the clone, from
$MAROESL_MENAGERIE_GO2, or from a path given explicitly. The file has no floor (it is the
robot alone), so one is added: Menagerie's scene floor, friction (1, 0.005, 0.0001), condim 3.
Any Go2 MJCF with Menagerie's joint and body names and torque motors loads the same way.
"""

from __future__ import annotations

import copy
import dataclasses
import os

import mujoco
import numpy as np

from maroesl_jax.env import constants as c

MENAGERIE_ENV = "MAROESL_MENAGERIE_GO2"
MENAGERIE_FILE = "go2_collision_only.xml"
_REPO_ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
MENAGERIE_DEFAULT = os.path.normpath(os.path.join(_REPO_ROOT, "..", "shared", "reference", "menagerie_go2"))
CONES = {"elliptic": mujoco.mjtCone.mjCONE_ELLIPTIC, "pyramidal": mujoco.mjtCone.mjCONE_PYRAMIDAL}


class ModelNotFoundError(FileNotFoundError):
    """The Menagerie Go2 file is not where it was looked for; the message says how to pass one."""


def menagerie_path(path: str | None = None) -> str:
    """The Menagerie Go2 MJCF: `path` (a file or its folder), else $MAROESL_MENAGERIE_GO2, else
    ../shared/reference/menagerie_go2/ beside the repo."""
    given = path or os.environ.get(MENAGERIE_ENV) or MENAGERIE_DEFAULT
    where = (
        "given"
        if path
        else f"from ${MENAGERIE_ENV}"
        if os.environ.get(MENAGERIE_ENV)
        else "the default, beside the repo"
    )
    file = os.path.join(given, MENAGERIE_FILE) if os.path.isdir(given) else given
    if not os.path.isfile(file):
        raise ModelNotFoundError(
            f"MuJoCo Menagerie's Go2 is not at {file} ({where}). Put the reference folder there "
            f"(../shared/reference/menagerie_go2/ beside the repo), or pass the MJCF or its folder with "
            f"--target-model PATH or ${MENAGERIE_ENV}=PATH"
        )
    return os.path.abspath(file)


@dataclasses.dataclass(frozen=True, eq=False)
class Plant:
    """A compiled CPU MuJoCo model and the addresses of what our controller reads and drives.

    Joint-indexed arrays follow c.JOINT_NAMES (FL, FR, RL, RR x hip, thigh, calf)."""

    label: str  # "ours" or "menagerie" (+ ablations)
    source: str  # where the model came from
    model: mujoco.MjModel
    root_q: int  # qpos address of the free joint (pos 3, quat 4)
    root_v: int  # qvel address of the free joint (lin 3, ang 3; ang in the body frame)
    qadr: np.ndarray  # [12] qpos address per joint
    dadr: np.ndarray  # [12] qvel address per joint
    actuators: np.ndarray  # [12] the torque motor driving each joint
    torque_limits: np.ndarray  # [12] N*m, the model's own ctrl / force limits
    joint_range: np.ndarray  # [12, 2] rad
    feet: np.ndarray  # [4] foot geom ids, FL, FR, RL, RR
    floor: int  # floor geom id
    home_qpos: np.ndarray  # [nq] the start state of every episode (before randomization)
    full_collision: bool  # trunk, hips and thighs can touch the floor (a fall is a contact)

    def our_qpos(self, qpos) -> np.ndarray:
        """A state of this model in our qpos layout [19]: root pos, quat, joints in our order."""
        return np.concatenate([qpos[self.root_q : self.root_q + 7], qpos[self.qadr]])

    def our_qvel(self, qvel) -> np.ndarray:
        return np.concatenate([qvel[self.root_v : self.root_v + 6], qvel[self.dadr]])


def _id(model, kind, name) -> int:
    return mujoco.mj_name2id(model, kind, name)


def _require(model, kind, names, what) -> np.ndarray:
    ids = np.array([_id(model, kind, n) for n in names])
    if (ids < 0).any():
        raise ValueError(f"the model has no {what} named {[n for n, i in zip(names, ids) if i < 0]}")
    return ids


def _foot_geom(model, leg: str) -> int:
    """Our model names a foot geom FL_foot, Menagerie's names it FL."""
    for name in (f"{leg}_foot", leg):
        g = _id(model, mujoco.mjtObj.mjOBJ_GEOM, name)
        if g >= 0:
            return g
    raise ValueError(f"the model has no foot geom named {leg}_foot or {leg}")


def _torque_motors(model, joints: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The actuator of each joint and its torque limit; refuses anything but a plain motor,
    because our PD law runs in the controller and writes torques."""
    act, lim = [], []
    for j in joints:
        hits = [
            a
            for a in range(model.nu)
            if model.actuator_trntype[a] == mujoco.mjtTrn.mjTRN_JOINT and model.actuator_trnid[a, 0] == j
        ]
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, int(j))
        if len(hits) != 1:
            raise ValueError(f"joint {name} needs exactly one actuator, the model has {len(hits)}")
        a = hits[0]
        motor = (
            model.actuator_gaintype[a] == mujoco.mjtGain.mjGAIN_FIXED
            and model.actuator_gainprm[a, 0] == 1.0
            and model.actuator_biastype[a] == mujoco.mjtBias.mjBIAS_NONE
            and model.actuator_gear[a, 0] == 1.0
        )
        if not motor:
            raise ValueError(
                f"actuator {a} on {name} is not a torque motor (gain 1, no bias, gear 1): our PD law "
                "writes torques (Menagerie's go2_mjx.xml has position servos; use go2.xml's motors)"
            )
        limit = np.inf
        if model.actuator_ctrllimited[a]:
            limit = min(limit, -model.actuator_ctrlrange[a, 0], model.actuator_ctrlrange[a, 1])
        if model.actuator_forcelimited[a]:
            limit = min(limit, -model.actuator_forcerange[a, 0], model.actuator_forcerange[a, 1])
        act.append(a)
        lim.append(limit)
    return np.array(act), np.array(lim, np.float64)


def foot_bottom(plant: Plant, data) -> np.ndarray:
    """Height of the bottom of each foot sphere above the floor plane [4]."""
    return data.geom_xpos[plant.feet, 2] - plant.model.geom_size[plant.feet, 0]


def plant_from_model(
    model: mujoco.MjModel,
    label: str,
    source: str,
    home_qpos=None,
    full_collision: bool = True,
    start_clearance: float | None = None,
) -> Plant:
    """Find our joints, motors, feet and floor in `model` by name.

    home_qpos: the episode start (default: our standing pose mapped by name, base level and just
    high enough that the lowest foot is start_clearance above the floor, as ours starts)."""
    free = [j for j in range(model.njnt) if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE]
    if len(free) != 1:
        raise ValueError(f"the model needs one free joint (the trunk), it has {len(free)}")
    joints = _require(model, mujoco.mjtObj.mjOBJ_JOINT, c.JOINT_NAMES, "joints")
    actuators, limits = _torque_motors(model, joints)
    floor = _id(model, mujoco.mjtObj.mjOBJ_GEOM, "floor")
    if floor < 0:
        raise ValueError("the model has no geom named floor")
    plant = Plant(
        label=label,
        source=source,
        model=model,
        root_q=int(model.jnt_qposadr[free[0]]),
        root_v=int(model.jnt_dofadr[free[0]]),
        qadr=model.jnt_qposadr[joints].copy(),
        dadr=model.jnt_dofadr[joints].copy(),
        actuators=actuators,
        torque_limits=limits,
        joint_range=model.jnt_range[joints].copy(),
        feet=np.array([_foot_geom(model, leg) for leg in c.LEGS]),
        floor=floor,
        home_qpos=np.zeros(model.nq),
        full_collision=full_collision,
    )
    if home_qpos is None:
        home_qpos = _standing_start(
            plant, start_clearance if start_clearance is not None else _our_clearance()
        )
    return dataclasses.replace(plant, home_qpos=np.asarray(home_qpos, np.float64).copy())


def _standing_start(plant: Plant, clearance: float) -> np.ndarray:
    """Our default joint pose, trunk level, lowest foot `clearance` above the floor."""
    m = plant.model
    d = mujoco.MjData(m)
    d.qpos[:] = m.qpos0
    d.qpos[plant.root_q : plant.root_q + 7] = (0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0)
    d.qpos[plant.qadr] = c.DEFAULT_JOINT_POS
    mujoco.mj_kinematics(m, d)
    d.qpos[plant.root_q + 2] = clearance - foot_bottom(plant, d).min()
    return d.qpos.copy()


def _our_clearance() -> float:
    """How far above the floor our model's feet start (its keyframe: base at INIT_BASE_HEIGHT)."""
    from maroesl_jax.env.go2_model import load_mj_model

    m = load_mj_model("full")
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, 0)
    mujoco.mj_kinematics(m, d)
    feet = np.array([_foot_geom(m, leg) for leg in c.LEGS])
    return float((d.geom_xpos[feet, 2] - m.geom_size[feet, 0]).min())


def our_plant(
    collision: str = "full",
    timestep: float = 0.002,
    iterations: int | None = None,
    ls_iterations: int | None = None,
    cone: str | None = None,
) -> Plant:
    """Our Go2 (env/go2_model.py), started from its own keyframe as before."""
    from maroesl_jax.env.go2_model import load_mj_model

    m = load_mj_model(
        collision, timestep=timestep, iterations=iterations, ls_iterations=ls_iterations, cone=cone
    )
    return plant_from_model(
        m,
        "ours",
        f"maroesl_jax.env.go2_model ({collision} collisions)",
        home_qpos=m.key_qpos[0],
        full_collision=collision == "full",
    )


def load_menagerie(
    path: str | None = None,
    timestep: float = 0.002,
    iterations: int = 100,
    ls_iterations: int = 50,
    cone: str = "elliptic",
) -> tuple[mujoco.MjModel, str]:
    """Menagerie's Go2 with a floor, on our sim-to-sim solver settings; (model, file)."""
    file = menagerie_path(path)
    spec = mujoco.MjSpec.from_file(file)
    if not any(g.name == "floor" for g in spec.worldbody.geoms):
        spec.worldbody.add_geom(
            name="floor",
            type=mujoco.mjtGeom.mjGEOM_PLANE,
            size=[0, 0, 0.05],
            friction=[1.0, 0.005, 0.0001],
            condim=3,
        )
    m = spec.compile()
    m.opt.timestep, m.opt.iterations, m.opt.ls_iterations = timestep, iterations, ls_iterations
    m.opt.cone = CONES[cone]
    return m, file


def menagerie_plant(
    path: str | None = None,
    timestep: float = 0.002,
    iterations: int = 100,
    ls_iterations: int = 50,
    cone: str = "elliptic",
    ablate: tuple[str, ...] = (),
) -> Plant:
    m, file = load_menagerie(path, timestep, iterations, ls_iterations, cone)
    return ablated(plant_from_model(m, "menagerie", file), ablate)


# ----------------------------------------------------------------------------- ablations


def _robot_geoms(plant: Plant) -> np.ndarray:
    m = plant.model
    return np.array(
        [g for g in range(m.ngeom) if m.geom_bodyid[g] != 0 and (m.geom_contype[g] or m.geom_conaffinity[g])]
    )


def _set(plant: Plant, field: str, index, value) -> None:
    getattr(plant.model, field)[index] = value


# One difference of the Menagerie model from our MJX training model at a time (item 4 of issue
# 26). Each edits the compiled model; our training model has damping 2 and armature 0.01 too,
# but no frictionloss, condim-3 feet and no contacts but the feet's.
ABLATIONS = {
    "no_damping": lambda p: _set(p, "dof_damping", p.dadr, 0.0),
    "no_armature": lambda p: _set(p, "dof_armature", p.dadr, 0.0),
    "no_frictionloss": lambda p: _set(p, "dof_frictionloss", p.dadr, 0.0),
    "feet_condim3": lambda p: _set(p, "geom_condim", p.feet, 3),
    # robot geoms still meet the floor but no longer each other (ours has no self-collision)
    "no_self_collision": lambda p: (
        _set(p, "geom_contype", _robot_geoms(p), 0),
        _set(p, "geom_conaffinity", _robot_geoms(p), 1),
    ),
    # non-foot geoms with condim 3 and friction 0.6 as ours (Menagerie: condim 1, frictionless)
    "body_condim3": lambda p: _set(p, "geom_condim", np.setdiff1d(_robot_geoms(p), p.feet), 3),
    "impratio1": lambda p: setattr(p.model.opt, "impratio", 1.0),
}


def ablated(plant: Plant, names: tuple[str, ...] | list[str]) -> Plant:
    """A copy of the plant with the named ABLATIONS applied to a copy of its model."""
    unknown = sorted(set(names) - set(ABLATIONS))
    if unknown:
        raise ValueError(f"unknown ablation(s) {unknown}; known: {sorted(ABLATIONS)}")
    if not names:
        return plant
    out = dataclasses.replace(plant, model=copy.copy(plant.model), label=f"{plant.label}+{'+'.join(names)}")
    for name in names:
        ABLATIONS[name](out)
    return out
