"""Standalone NumPy inference for an exported maroesl-jax Go2 policy (no JAX needed).

This file is copied next to the weights by `maroesl export`; it needs only numpy.

    from policy_numpy import Go2Controller
    ctrl = Go2Controller.load("export_dir")           # reads deploy.json + policy_weights.npz
    ctrl.reset()
    every ctrl_dt seconds (deploy.json: control.ctrl_dt):
        q_target = ctrl.step(quat_wxyz, gyro_body, q, qd)
        between control steps, at control.pd_dt (or on the motor driver with the same gains):
            tau = ctrl.pd_torque(q_target, q, qd)

Conventions (all written in deploy.json): joints FL, FR, RL, RR x (hip, thigh, calf); the
base quaternion is (w, x, y, z), body -> world; gyro_body is the base angular velocity in
the body frame (MuJoCo's free-joint qvel[3:6], an IMU gyro); q, qd are joint positions and
velocities in the order above.
"""

from __future__ import annotations

import json
import math
import os
from collections import deque

import numpy as np

WEIGHTS_FILE = "policy_weights.npz"
SPEC_FILE = "deploy.json"
DEPLOY_FORMAT = "maroesl-deploy-1"


def _elu(x):
    return np.where(x > 0, x, np.expm1(np.minimum(x, 0.0)))


def _swish(x):
    return x / (1.0 + np.exp(-x))


def _relu(x):
    return np.maximum(x, 0.0)


# Module-level functions, not lambdas: a NumpyPolicy pickles (sim2sim's worker processes).
ACTIVATIONS = {
    "elu": _elu,
    "swish": _swish,
    "silu": _swish,
    "tanh": np.tanh,
    "relu": _relu,
}


class NumpyPolicy:
    """obs [..., obs_size] (raw, unnormalized) -> deterministic action [..., action_size].

    Same computation as the JAX actor: normalize with the saved running statistics,
    clip to +-obs_clip, then Dense -> activation for each hidden layer and a linear
    "mean" head. Runs in float64 (the JAX policy runs in float32; they agree to ~1e-6).
    """

    def __init__(self, weights: dict, activation: str, obs_clip: float, norm_eps: float):
        if activation not in ACTIVATIONS:
            raise ValueError(f"unknown activation {activation!r}; this module knows {sorted(ACTIVATIONS)}")
        n_hidden = sum(1 for k in weights if k.startswith("hidden_") and k.endswith("_kernel"))
        self.hidden = [
            (
                np.asarray(weights[f"hidden_{i}_kernel"], np.float64),
                np.asarray(weights[f"hidden_{i}_bias"], np.float64),
            )
            for i in range(n_hidden)
        ]
        self.head = (
            np.asarray(weights["mean_kernel"], np.float64),
            np.asarray(weights["mean_bias"], np.float64),
        )
        self.obs_mean = np.asarray(weights["obs_mean"], np.float64)
        self.obs_std = np.sqrt(np.asarray(weights["obs_var"], np.float64) + norm_eps)
        self.log_std = np.asarray(weights["log_std"], np.float64) if "log_std" in weights else None
        self.act_fn = ACTIVATIONS[activation]
        self.obs_clip = float(obs_clip)
        self.obs_size = int(self.obs_mean.shape[-1])
        self.action_size = int(self.head[1].shape[-1])

    @classmethod
    def load(cls, directory: str) -> "NumpyPolicy":
        spec = load_spec(directory)
        p = spec["policy"]
        with np.load(os.path.join(directory, p.get("weights", WEIGHTS_FILE))) as z:
            weights = {k: z[k] for k in z.files}
        return cls(weights, p["activation"], p["obs_clip"], p["norm_eps"])

    def __call__(self, obs) -> np.ndarray:
        x = np.asarray(obs, np.float64)
        if x.shape[-1] != self.obs_size:
            raise ValueError(f"observation has {x.shape[-1]} entries, the policy expects {self.obs_size}")
        x = np.clip((x - self.obs_mean) / self.obs_std, -self.obs_clip, self.obs_clip)
        for kernel, bias in self.hidden:
            x = self.act_fn(x @ kernel + bias)
        kernel, bias = self.head
        return x @ kernel + bias


def load_spec(directory: str) -> dict:
    path = os.path.join(directory, SPEC_FILE)
    if not os.path.exists(path):
        raise FileNotFoundError(f"{directory} has no {SPEC_FILE}; write one with `maroesl export RUN_DIR`")
    with open(path) as f:
        spec = json.load(f)
    if spec.get("format") != DEPLOY_FORMAT:
        raise ValueError(f"{path}: format {spec.get('format')!r}, this module reads {DEPLOY_FORMAT!r}")
    return spec


# ----------------------------------------------------------------------------- observation parts


def projected_gravity(quat_wxyz) -> np.ndarray:
    """Gravity direction (0, 0, -1) in the body frame, from the base quaternion (body -> world)."""
    w, x, y, z = (float(v) for v in quat_wxyz)
    # Third row of R (world z axis in body coordinates), negated.
    return -np.array([2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y)])


def gait_clock(phase: float) -> np.ndarray:
    return np.array([math.sin(2.0 * math.pi * phase), math.cos(2.0 * math.pi * phase)])


def build_observation(spec: dict, *, quat_wxyz, gyro_body, q, qd, last_action, command, phase) -> np.ndarray:
    """The policy observation, in the order of spec["observation"]["layout"], each part
    multiplied by its scale."""
    parts = {
        "projected_gravity": projected_gravity(quat_wxyz),
        "base_ang_vel": np.asarray(gyro_body, np.float64),
        "joint_pos_minus_default": np.asarray(q, np.float64)
        - np.asarray(spec["default_joint_pos"], np.float64),
        "joint_vel": np.asarray(qd, np.float64),
        "last_action": np.asarray(last_action, np.float64),
        "command": np.asarray(command, np.float64),
        "gait_clock_sin_cos": gait_clock(phase),
    }
    out = []
    for entry in spec["observation"]["layout"]:
        name = entry["name"]
        if name not in parts:
            raise ValueError(
                f"deploy.json asks for observation part {name!r}, which this module cannot build"
            )
        v = parts[name]
        if v.shape != (entry["size"],):
            raise ValueError(f"observation part {name} has shape {v.shape}, deploy.json says {entry['size']}")
        out.append(v * float(entry.get("scale", 1.0)))
    return np.concatenate(out)


def joint_targets(spec: dict, action) -> np.ndarray:
    """q_target = clip(default + action_scale * clip(action, +-action_clip), joint range)."""
    c = spec["control"]
    a = np.clip(np.asarray(action, np.float64), -c["action_clip"], c["action_clip"])
    target = np.asarray(spec["default_joint_pos"], np.float64) + c["action_scale"] * a
    return np.clip(target, np.asarray(c["joint_lower"], np.float64), np.asarray(c["joint_upper"], np.float64))


def pd_torque(
    spec: dict, q_target, q, qd, kp_scale: float = 1.0, kd_scale: float = 1.0, motor_strength: float = 1.0
) -> np.ndarray:
    """tau = clip(motor_strength * (kp (q_target - q) - kd qd), +-torque_limits)."""
    c = spec["control"]
    tau = motor_strength * (
        c["kp"] * kp_scale * (np.asarray(q_target) - np.asarray(q)) - c["kd"] * kd_scale * np.asarray(qd)
    )
    lim = np.asarray(c["torque_limits"], np.float64)
    return np.clip(tau, -lim, lim)


class Go2Controller:
    """The robot-side control loop that deploy.json describes: observation bookkeeping (gait
    clock, action history), policy, joint targets, PD torques."""

    def __init__(self, policy: NumpyPolicy, spec: dict, command=None):
        self.policy, self.spec = policy, spec
        self.command = np.asarray(command if command is not None else spec["command"]["default"], np.float64)
        self.lag = int(spec["observation"]["last_action_lag"])
        self.hz = float(spec["gait_clock"]["hz"])
        self.dt = float(spec["control"]["ctrl_dt"])
        self.reset()

    @classmethod
    def load(cls, directory: str, command=None) -> "Go2Controller":
        return cls(NumpyPolicy.load(directory), load_spec(directory), command)

    def reset(self, phase: float = 0.0) -> None:
        self.phase = float(phase)
        n = self.policy.action_size
        # history[-1] is the newest action; the observation shows the one `lag` steps back.
        self.history = deque([np.zeros(n) for _ in range(self.lag)], maxlen=self.lag)

    def observation(self, quat_wxyz, gyro_body, q, qd) -> np.ndarray:
        return build_observation(
            self.spec,
            quat_wxyz=quat_wxyz,
            gyro_body=gyro_body,
            q=q,
            qd=qd,
            last_action=self.history[0],
            command=self.command,
            phase=self.phase,
        )

    def step(self, quat_wxyz, gyro_body, q, qd) -> np.ndarray:
        """One control step: returns the joint targets to hold until the next step."""
        action = self.policy(self.observation(quat_wxyz, gyro_body, q, qd))
        clip = self.spec["control"]["action_clip"]
        self.history.append(np.clip(action, -clip, clip))
        self.phase = (self.phase + self.hz * self.dt) % 1.0
        self.last_action = action
        return joint_targets(self.spec, action)

    def pd_torque(self, q_target, q, qd) -> np.ndarray:
        return pd_torque(self.spec, q_target, q, qd)
