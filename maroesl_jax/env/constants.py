"""Go2 constants, from ../shared/reference/go2_facts.md (MuJoCo Menagerie unitree_go2).

Order everywhere: legs FL, FR, RL, RR; joints per leg (hip abduction, thigh, calf).
"""

import numpy as np

LEGS = ("FL", "FR", "RL", "RR")
JOINTS_PER_LEG = ("hip", "thigh", "calf")
JOINT_NAMES = tuple(f"{leg}_{j}_joint" for leg in LEGS for j in JOINTS_PER_LEG)
FOOT_GEOMS = tuple(f"{leg}_foot" for leg in LEGS)
NUM_JOINTS = 12
ACTION_SIZE = 12

# Link geometry (m).
HIP_OFFSET_X = 0.1934
HIP_OFFSET_Y = 0.0465
THIGH_OFFSET_Y = 0.0955
THIGH_LENGTH = 0.213
CALF_LENGTH = 0.213
FOOT_OFFSET_X = -0.002
FOOT_RADIUS = 0.022
BASE_HALF_EXTENTS = (0.1881, 0.04675, 0.057)

# Joint ranges (rad), go2.xml: abduction, front thigh, rear thigh, knee.
HIP_RANGE = (-1.0472, 1.0472)
FRONT_THIGH_RANGE = (-1.5708, 3.4907)
REAR_THIGH_RANGE = (-0.5236, 4.5379)
CALF_RANGE = (-2.7227, -0.83776)
JOINT_DAMPING = 2.0
JOINT_ARMATURE = 0.01
JOINT_FRICTIONLOSS = 0.2  # full model only; MJX training model drops it, as go2_mjx.xml does

# Motor torque limits (N*m): abduction, thigh, knee (go2.xml ctrlrange).
TORQUE_LIMITS_PER_LEG = (23.7, 23.7, 45.43)
TORQUE_LIMITS = np.array(TORQUE_LIMITS_PER_LEG * 4, dtype=np.float32)

# Standing pose (menagerie keyframe "home").
DEFAULT_POSE_PER_LEG = (0.0, 0.9, -1.8)
DEFAULT_JOINT_POS = np.array(DEFAULT_POSE_PER_LEG * 4, dtype=np.float32)
# Base height where the feet (r 0.022) just touch in the home pose: 0.2884 m; start a bit above.
INIT_BASE_HEIGHT = 0.29

GRAVITY = 9.81  # m/s^2, the models' and the reference motions' gravity
TOTAL_MASS = 15.206408

# Leg colours (RGBA) so rendered videos show which leg is which.
LEG_RGBA = {
    "FL": (0.85, 0.20, 0.20, 1.0),  # red
    "FR": (0.20, 0.65, 0.25, 1.0),  # green
    "RL": (0.20, 0.40, 0.90, 1.0),  # blue
    "RR": (0.95, 0.70, 0.10, 1.0),  # amber
}
TRUNK_RGBA = (0.35, 0.36, 0.40, 1.0)
