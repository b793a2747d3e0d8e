"""Our own Go2 MJCF, written from the facts sheet with primitive geoms only.

Two collision variants:
- "feet": only the four foot spheres collide (with the floor). This is the training model
  for MJX, where every candidate contact pair costs time at every step.
- "full": trunk, head, hips, thighs, calves and feet collide with the floor (no
  self-collision). For evaluation and the sim-to-sim check in CPU MuJoCo. Cylinders of
  the menagerie model become capsules of the same radius so that MJX can run it too.
Visual geoms (group 1, no collision) are the same in both, with one colour per leg.
"""

from __future__ import annotations

import copy
import functools

import mujoco
import numpy as np

from maroesl_jax.env import constants as c

COLLISIONS = ("feet", "full")

_HIP = dict(
    mass=0.678,
    diag=(0.00088403, 0.000596003, 0.000479967),
    com={
        "FL": (-0.0054, 0.00194, -0.000105),
        "FR": (-0.0054, -0.00194, -0.000105),
        "RL": (0.0054, 0.00194, -0.000105),
        "RR": (0.0054, -0.00194, -0.000105),
    },
    quat={
        "FL": (0.497014, 0.499245, 0.505462, 0.498237),
        "FR": (0.498237, 0.505462, 0.499245, 0.497014),
        "RL": (0.505462, 0.498237, 0.497014, 0.499245),
        "RR": (0.499245, 0.497014, 0.498237, 0.505462),
    },
)
_THIGH = dict(
    mass=1.152,
    diag=(0.00594973, 0.00584149, 0.000878787),
    com={"L": (-0.00374, -0.0223, -0.0327), "R": (-0.00374, 0.0223, -0.0327)},
    quat={"L": (0.829533, 0.0847635, -0.0200632, 0.551623), "R": (0.551623, -0.0200632, 0.0847635, 0.829533)},
)
_CALF = dict(
    mass=0.241352,
    diag=(0.0014901, 0.00146356, 5.31397e-05),
    com={"L": (0.00629595, -0.000622121, -0.141417), "R": (0.00629595, 0.000622121, -0.141417)},
    quat={
        "L": (0.710672, 0.00154099, -0.00450087, 0.703508),
        "R": (0.703508, -0.00450087, 0.00154099, 0.710672),
    },
)
_BASE = dict(
    mass=6.921,
    com=(0.021112, 0.0, -0.005366),
    quat=(-0.000543471, 0.713435, -0.00173769, 0.700719),
    diag=(0.107027, 0.0980771, 0.0244531),
)


def _v(x) -> str:
    return " ".join(f"{float(a):.9g}" for a in x)


def _inertial(mass, com, quat, diag) -> str:
    return f'<inertial mass="{mass}" pos="{_v(com)}" quat="{_v(quat)}" diaginertia="{_v(diag)}"/>'


def _leg_xml(leg: str, collision: str) -> str:
    front = leg[0] == "F"
    left = leg[1] == "L"
    side = "L" if left else "R"
    sy = 1.0 if left else -1.0
    hip_pos = (c.HIP_OFFSET_X if front else -c.HIP_OFFSET_X, sy * c.HIP_OFFSET_Y, 0.0)
    thigh_range = c.FRONT_THIGH_RANGE if front else c.REAR_THIGH_RANGE
    rgba = _v(c.LEG_RGBA[leg])
    foot = (c.FOOT_OFFSET_X, 0.0, -c.CALF_LENGTH)
    col = ""
    if collision == "full":
        calf_upper_r, calf_upper_pos, calf_upper_angle = (
            (0.012, (0.008, 0, -0.06), -0.2100) if leg == "FL" else (0.013, (0.01, 0, -0.06), -0.2000)
        )
        col = {
            "hip": f'<geom name="{leg}_hip_col" class="col" type="capsule" size="0.046" '
            f'fromto="0 {sy * 0.06:.4f} 0 0 {sy * 0.10:.4f} 0"/>',
            "thigh": f'<geom name="{leg}_thigh_col" class="col" type="box" size="0.017 0.01225 0.1065" '
            f'pos="0 0 -0.1065"/>',
            "calf": (
                f'<geom name="{leg}_calf_upper_col" class="col" type="capsule" size="{calf_upper_r} 0.06" '
                f'pos="{_v(calf_upper_pos)}" axisangle="0 1 0 {calf_upper_angle}"/>'
                f'<geom name="{leg}_calf_lower_col" class="col" type="capsule" size="0.011 0.0325" '
                f'pos="0.02 0 -0.148" axisangle="0 1 0 0.0499"/>'
            ),
        }
    else:
        col = {"hip": "", "thigh": "", "calf": ""}
    foot_condim = 3 if collision == "feet" else 6
    return f"""
      <body name="{leg}_hip" pos="{_v(hip_pos)}">
        {_inertial(_HIP["mass"], _HIP["com"][leg], _HIP["quat"][leg], _HIP["diag"])}
        <joint name="{leg}_hip_joint" class="leg" axis="1 0 0" range="{_v(c.HIP_RANGE)}"/>
        <geom class="vis" type="cylinder" size="0.046 0.02" pos="0 {sy * 0.08:.4f} 0" quat="0.7071068 0.7071068 0 0"
              rgba="{rgba}"/>
        {col["hip"]}
        <body name="{leg}_thigh" pos="0 {sy * c.THIGH_OFFSET_Y:.4f} 0">
          {_inertial(_THIGH["mass"], _THIGH["com"][side], _THIGH["quat"][side], _THIGH["diag"])}
          <joint name="{leg}_thigh_joint" class="leg" axis="0 1 0" range="{_v(thigh_range)}"/>
          <site name="{leg}_hip_site" pos="0 0 0" size="0.01"/>
          <geom class="vis" type="capsule" size="0.022" fromto="0 0 0 0 0 {-c.THIGH_LENGTH}" rgba="{rgba}"/>
          {col["thigh"]}
          <body name="{leg}_calf" pos="0 0 {-c.THIGH_LENGTH}">
            {_inertial(_CALF["mass"], _CALF["com"][side], _CALF["quat"][side], _CALF["diag"])}
            <joint name="{leg}_calf_joint" class="leg" axis="0 1 0" range="{_v(c.CALF_RANGE)}"/>
            <site name="{leg}_knee_site" pos="0 0 0" size="0.01"/>
            <geom class="vis" type="capsule" size="0.013" fromto="0 0 0 {_v(foot)}" rgba="{rgba}"/>
            {col["calf"]}
            <geom name="{leg}_foot" class="foot" size="{c.FOOT_RADIUS}" pos="{_v(foot)}" condim="{foot_condim}"
                  rgba="{rgba}"/>
            <site name="{leg}_foot_site" pos="{_v(foot)}" size="0.01"/>
          </body>
        </body>
      </body>"""


def _option_xml(
    feet: bool, timestep: float, iterations: int | None, ls_iterations: int | None, cone: str | None
) -> str:
    """The solver: MJX training ("feet") Newton with 1 iteration, pyramidal cone, no Euler damping;
    "full" 100 iterations, elliptic cone, impratio 100."""
    iterations = iterations if iterations is not None else (1 if feet else 100)
    ls_iterations = ls_iterations if ls_iterations is not None else (5 if feet else 50)
    cone = cone or ("pyramidal" if feet else "elliptic")
    flag = '<flag eulerdamp="disable"/>' if feet else ""
    impratio = 1 if feet else 100
    return f"""  <option timestep="{timestep}" iterations="{iterations}" ls_iterations="{ls_iterations}" cone="{cone}"
          impratio="{impratio}">
    {flag}
  </option>
"""


_VISUAL_AND_ASSETS = """  <visual>
    <global offwidth="1280" offheight="960"/>
    <headlight diffuse="0.6 0.6 0.6" ambient="0.35 0.35 0.35"/>
  </visual>
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.82 0.82 0.80" rgb2="0.68 0.68 0.66"
             width="512" height="512"/>
    <material name="grid" texture="grid" texrepeat="8 8" texuniform="true" reflectance="0.05"/>
    <texture name="sky" type="skybox" builtin="gradient" rgb1="0.75 0.82 0.90" rgb2="0.95 0.95 0.97"
             width="256" height="256"/>
  </asset>
"""


def _defaults_xml(frictionloss: float) -> str:
    """Default classes: leg joints, visual geoms, collision geoms and feet."""
    return f"""  <default>
    <default class="leg">
      <joint damping="{c.JOINT_DAMPING}" armature="{c.JOINT_ARMATURE}" frictionloss="{frictionloss}"/>
    </default>
    <default class="vis">
      <geom contype="0" conaffinity="0" group="1" density="0"/>
    </default>
    <default class="col">
      <geom contype="0" conaffinity="1" group="3" condim="3" friction="0.6" margin="0.001" rgba="0.8 0.3 0.3 0.4"
            density="0"/>
    </default>
    <default class="foot">
      <geom type="sphere" contype="0" conaffinity="1" group="1" priority="1" friction="0.8 0.02 0.01"
            solimp="0.015 1 0.022" margin="0.001" density="0"/>
    </default>
  </default>
"""


def _worldbody_xml(collision: str) -> str:
    """Floor, light, cameras and the robot: the trunk (with its collision geoms on "full") and the legs."""
    base_col = (
        ""
        if collision == "feet"
        else """
      <geom name="base_col" class="col" type="box" size="{}"/>
      <geom name="head_col" class="col" type="capsule" size="0.05 0.045" pos="0.285 0 0.01"/>
      <geom name="chin_col" class="col" type="sphere" size="0.047" pos="0.293 0 -0.06"/>""".format(
            _v(c.BASE_HALF_EXTENTS)
        )
    )
    legs = "".join(_leg_xml(leg, collision) for leg in c.LEGS)
    return f"""  <worldbody>
    <light name="sun" pos="0 0 3" dir="0 0 -1" directional="true" diffuse="0.5 0.5 0.5"/>
    <geom name="floor" type="plane" size="0 0 0.05" material="grid" contype="1" conaffinity="0" condim="3"
          friction="1 0.005 0.0001"/>
    <camera name="side_fixed" pos="0 -2.2 0.35" xyaxes="1 0 0 0 0 1"/>
    <body name="base" pos="0 0 {c.INIT_BASE_HEIGHT}">
      <camera name="side" mode="trackcom" pos="0 -1.6 0.1" xyaxes="1 0 0 0 0 1"/>
      <camera name="track" mode="trackcom" pos="0.846 -1.465 0.916" xyaxes="0.866 0.5 0 -0.25 0.433 0.866"/>
      <freejoint name="root"/>
      {_inertial(_BASE["mass"], _BASE["com"], _BASE["quat"], _BASE["diag"])}
      <site name="imu" pos="-0.02557 0 0.04232" size="0.01"/>
      <geom class="vis" type="box" size="{_v(c.BASE_HALF_EXTENTS)}" rgba="{_v(c.TRUNK_RGBA)}"/>
      <geom class="vis" type="cylinder" size="0.05 0.045" pos="0.285 0 0.01" rgba="{_v(c.TRUNK_RGBA)}"/>
      <geom class="vis" type="sphere" size="0.03" pos="0.335 0 0.03" rgba="0.95 0.95 0.95 1"/>{base_col}{legs}
    </body>
  </worldbody>
"""


def _actuators_xml() -> str:
    """One torque motor per joint (ctrlrange = the torque limit) and the home keyframe."""
    motors = "\n".join(
        f'    <motor name="{leg}_{j}" joint="{leg}_{j}_joint" ctrlrange="{-lim} {lim}"/>'
        for leg in c.LEGS
        for j, lim in zip(c.JOINTS_PER_LEG, c.TORQUE_LIMITS_PER_LEG)
    )
    home_q = _v(c.DEFAULT_POSE_PER_LEG * 4)
    return f"""  <actuator>
{motors}
  </actuator>
  <keyframe>
    <key name="home" qpos="0 0 {c.INIT_BASE_HEIGHT} 1 0 0 0 {home_q}" ctrl="{_v([0.0] * 12)}"/>
  </keyframe>
"""


def go2_xml(
    collision: str = "feet",
    timestep: float = 0.004,
    iterations: int | None = None,
    ls_iterations: int | None = None,
    cone: str | None = None,
) -> str:
    """The Go2 scene (robot + floor + lights + cameras) as an MJCF string.

    Solver defaults follow the variant: MJX training ("feet") uses Newton with 1 iteration,
    pyramidal cone and no Euler damping (as menagerie go2_mjx / Playground); "full" uses a
    stricter CPU setting (100 iterations, elliptic cone, impratio 100, as go2.xml).
    """
    if collision not in COLLISIONS:
        raise ValueError(f"collision must be one of {COLLISIONS}, got {collision!r}")
    feet = collision == "feet"
    frictionloss = 0.0 if feet else c.JOINT_FRICTIONLOSS
    return (
        f'<mujoco model="go2_{collision}">\n  <compiler angle="radian" autolimits="true"/>\n'
        + _option_xml(feet, timestep, iterations, ls_iterations, cone)
        + _VISUAL_AND_ASSETS
        + _defaults_xml(frictionloss)
        + _worldbody_xml(collision)
        + _actuators_xml()
        + "</mujoco>\n"
    )


@functools.lru_cache(maxsize=8)
def _cached_model(collision: str, timestep: float, iterations, ls_iterations, cone) -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_string(go2_xml(collision, timestep, iterations, ls_iterations, cone))


def load_mj_model(
    collision: str = "feet",
    timestep: float = 0.004,
    iterations: int | None = None,
    ls_iterations: int | None = None,
    cone: str | None = None,
) -> mujoco.MjModel:
    """Compile the Go2 scene. Returns a fresh copy, safe to modify."""
    return copy.copy(_cached_model(collision, timestep, iterations, ls_iterations, cone))


def total_robot_mass(model: mujoco.MjModel) -> float:
    return float(np.sum(model.body_mass[1:]))
