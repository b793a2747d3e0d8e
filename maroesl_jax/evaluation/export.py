"""Deployable export of a trained policy: NumPy module + weights + a JSON a robot loop follows.

    paths = export_policy(policy, "out/", env_params, gait_spec=spec)

writes into out/:
  policy_numpy.py      standalone inference + observation/PD helpers (numpy only)
  policy_weights.npz   hidden_{i}_kernel/bias, mean_kernel/bias, log_std, obs_mean, obs_var
  deploy.json          observation layout and scales, default joint positions, Kp/Kd, action
                       scale and clip, torque limits, joint ranges, control and PD rates, gait
                       clock, command, network facts
  policy.onnx          the same network as an ONNX graph (when the `onnx` package is installed)

ONNX: the graph is written with the `onnx` package's helper API from the exported NumPy
weights (raw obs in, deterministic action out, normalization included). jax2onnx (the
maintained JAX->ONNX converter) pins orbax-checkpoint<0.11.37, which conflicts with this
project's orbax 0.12; jax2tf + tf2onnx would need TensorFlow. An MLP is small enough that
writing its graph directly is exact and has no such constraints.
"""

from __future__ import annotations

import dataclasses
import glob
import inspect
import json
import os
import shutil
from typing import Any

import numpy as np

from maroesl_jax.evaluation import policy_numpy

ONNX_FILE = "policy.onnx"
ONNX_OPSET = 17


# ----------------------------------------------------------------------------- weights


def _params_tree(actor_params: Any) -> dict:
    tree = actor_params.get("params", actor_params) if hasattr(actor_params, "get") else actor_params
    return {k: tree[k] for k in tree}


def _norm_eps() -> float:
    from maroesl_jax.ppo.normalizer import normalize

    return float(inspect.signature(normalize).parameters["eps"].default)


def policy_arrays(policy) -> dict[str, np.ndarray]:
    """The actor and its obs normalizer as flat float32 arrays (policy_numpy's npz layout)."""
    tree = _params_tree(policy.actor_params)
    hidden = sorted((k for k in tree if k.startswith("hidden_")), key=lambda k: int(k.split("_")[1]))
    if "mean" not in tree or not hidden:
        raise ValueError(
            f"actor params {sorted(tree)} do not follow the actor layout of maroesl_jax.ppo.networks "
            "(hidden_0..hidden_n, mean, log_std)"
        )
    out = {}
    for k in hidden:
        out[f"{k}_kernel"] = np.asarray(tree[k]["kernel"], np.float32)
        out[f"{k}_bias"] = np.asarray(tree[k]["bias"], np.float32)
    out["mean_kernel"] = np.asarray(tree["mean"]["kernel"], np.float32)
    out["mean_bias"] = np.asarray(tree["mean"]["bias"], np.float32)
    if "log_std" in tree:
        out["log_std"] = np.asarray(tree["log_std"], np.float32)
    out["obs_mean"] = np.asarray(policy.obs_norm.mean, np.float32)
    out["obs_var"] = np.asarray(policy.obs_norm.var, np.float32)
    _check_arrays(out)
    if out["obs_mean"].shape[-1] != out["hidden_0_kernel"].shape[0]:
        raise ValueError(
            f"normalizer size {out['obs_mean'].shape[-1]} does not match the actor input "
            f"{out['hidden_0_kernel'].shape[0]}"
        )
    return out


def _check_arrays(out: dict[str, np.ndarray]) -> None:
    """One candidate's policy (rank-2 kernels, rank-1 biases and statistics), with finite numbers."""
    import chex

    from maroesl_jax.treeutil import checked

    kernels = [k for k in out if k.endswith("_kernel")]
    vectors = [k for k in out if k not in kernels]
    checked(
        chex.assert_rank,
        [out[k] for k in kernels] + [out[k] for k in vectors],
        [2] * len(kernels) + [1] * len(vectors),
        message="export takes one candidate's policy, e.g. Trainer.policy(state, k), not the stacked population "
        "of Trainer.policies(state)",
    )
    checked(
        chex.assert_tree_all_finite,
        out,
        message="the policy holds NaN or inf weights or normalizer statistics; export a candidate that stayed "
        "alive (alive = 1 in its run's metrics)",
    )


def numpy_policy(policy) -> policy_numpy.NumpyPolicy:
    """A NumpyPolicy straight from a JAX Policy (no files)."""
    return policy_numpy.NumpyPolicy(
        policy_arrays(policy), policy.net.activation, policy.net.obs_clip, _norm_eps()
    )


def policy_from_arrays(arrays: dict, activation: str, obs_clip: float):
    """The JAX Policy back from exported arrays (for the MJX side of sim-to-sim on an export)."""
    import jax.numpy as jnp

    from maroesl_jax.ppo.networks import NetworkConfig, Policy
    from maroesl_jax.ppo.normalizer import NormalizerState

    n_hidden = sum(1 for k in arrays if k.startswith("hidden_") and k.endswith("_kernel"))
    params = {
        f"hidden_{i}": {
            "kernel": jnp.asarray(arrays[f"hidden_{i}_kernel"]),
            "bias": jnp.asarray(arrays[f"hidden_{i}_bias"]),
        }
        for i in range(n_hidden)
    }
    params["mean"] = {"kernel": jnp.asarray(arrays["mean_kernel"]), "bias": jnp.asarray(arrays["mean_bias"])}
    action_size = int(arrays["mean_bias"].shape[-1])
    params["log_std"] = jnp.asarray(arrays.get("log_std", np.zeros(action_size, np.float32)))
    hidden = tuple(int(arrays[f"hidden_{i}_kernel"].shape[1]) for i in range(n_hidden))
    net = NetworkConfig(actor_hidden=hidden, activation=activation, obs_clip=float(obs_clip))
    norm = NormalizerState(
        mean=jnp.asarray(arrays["obs_mean"]), var=jnp.asarray(arrays["obs_var"]), count=jnp.float32(1.0)
    )
    return Policy(actor_params={"params": params}, obs_norm=norm, net=net, action_size=action_size)


# ----------------------------------------------------------------------------- deploy spec

OBS_DESCRIPTIONS = {
    "projected_gravity": "gravity direction (0, 0, -1) rotated into the base frame: R(quat)^T (0, 0, -1)",
    "base_ang_vel": "base angular velocity in the base frame, rad/s (IMU gyro; MuJoCo free-joint qvel[3:6])",
    "joint_pos_minus_default": "joint positions minus default_joint_pos, rad",
    "joint_vel": "joint velocities, rad/s",
    "last_action": "a previous policy action, clipped to +-action_clip (see last_action_lag)",
    "command": "commanded base velocity: forward m/s, lateral m/s, yaw rate rad/s",
    "gait_clock_sin_cos": "sin(2 pi phase), cos(2 pi phase) of the gait clock",
}


def _obs_layout(obs_size: int) -> list[dict]:
    """The env's policy observation as named slices; it must add up to what the policy takes."""
    from maroesl_jax.env.go2 import POLICY_OBS_LAYOUT

    layout, start = [], 0
    for name, size in POLICY_OBS_LAYOUT:
        layout.append(
            dict(name=name, start=start, size=size, scale=1.0, description=OBS_DESCRIPTIONS.get(name, ""))
        )
        start += size
    if start != obs_size:
        raise ValueError(
            f"the env's observation layout has {start} entries but the policy takes {obs_size}; "
            "export with the env version the policy was trained on"
        )
    return layout


def _default_command(p, gait_spec, command):
    """The command the robot starts with: the given one, the gait's speed, or mid training range."""
    if command is not None:
        return command
    if gait_spec is not None:
        return [float(gait_spec.forward_speed), 0.0, 0.0]
    return [0.5 * (lo + hi) for lo, hi in zip(p.command_min, p.command_max)]


def _control_section(p) -> dict:
    """The PD loop the policy's actions drive (joint limits from the MuJoCo model)."""
    from maroesl_jax.env import constants as c
    from maroesl_jax.env.go2_model import load_mj_model

    model = load_mj_model("feet")
    jnt = np.asarray(model.jnt_range[1:])
    return {
        "ctrl_dt": float(p.ctrl_dt),
        "pd_dt": float(p.sim_dt),
        "kp": float(p.kp),
        "kd": float(p.kd),
        "action_scale": float(p.action_scale),
        "action_clip": float(p.action_clip),
        "torque_limits": [round(float(x), 6) for x in p.torque_limits],
        "joint_lower": [float(x) for x in jnt[:, 0]],
        "joint_upper": [float(x) for x in jnt[:, 1]],
        "joint_target": "q_target = clip(default_joint_pos + action_scale * clip(action, -action_clip, "
        "action_clip), joint_lower, joint_upper), held for one control step",
        "torque": "tau = clip(kp * (q_target - q) - kd * qd, -torque_limits, torque_limits), every pd_dt",
        "note": f"the simulated plant adds joint damping {c.JOINT_DAMPING} N*m*s/rad and armature "
        f"{c.JOINT_ARMATURE} kg*m^2; they are not part of the controller",
    }


def _observation_section(p, obs_size: int, layout: list[dict], last_action_lag: int | None) -> dict:
    from maroesl_jax.env.go2 import LAST_ACTION_LAG

    n = p.obs_noise
    return {
        "size": int(obs_size),
        "layout": layout,
        "last_action_lag": int(LAST_ACTION_LAG if last_action_lag is None else last_action_lag),
        "last_action_rule": "the last_action part at control step k is the clipped action of step "
        "k - last_action_lag (zeros before the first actions)",
        "normalization": "inside the policy (obs_mean, obs_var in the weights); scales here are 1",
        "training_noise": {
            "gravity": n.gravity,
            "ang_vel": n.ang_vel,
            "joint_pos": n.joint_pos,
            "joint_vel": n.joint_vel,
            "kind": "uniform +-scale",
        },
    }


def _policy_section(activation: str, hidden: tuple[int, ...], obs_clip: float) -> dict:
    return {
        "module": "policy_numpy.py",
        "weights": policy_numpy.WEIGHTS_FILE,
        "activation": activation,
        "hidden": [int(h) for h in hidden],
        "obs_clip": float(obs_clip),
        "norm_eps": _norm_eps(),
        "output": "deterministic action = Gaussian mean (no tanh)",
        "inference": "x = clip((obs - obs_mean) / sqrt(obs_var + norm_eps), -obs_clip, obs_clip); "
        "x = act(x @ W_i + b_i) per hidden layer; action = x @ W_mean + b_mean",
    }


def deploy_spec(
    env_params,
    *,
    obs_size: int,
    action_size: int,
    activation: str,
    obs_clip: float,
    hidden: tuple[int, ...],
    gait_spec=None,
    command=None,
    last_action_lag: int | None = None,
    source: dict | None = None,
) -> dict:
    """The JSON a robot-side loop follows (policy_numpy.Go2Controller reads it)."""
    from maroesl_jax.env import constants as c

    # The layout check runs first: a mismatched env fails before the MuJoCo model loads.
    layout = _obs_layout(obs_size)
    p = env_params
    control = _control_section(p)
    hz = float(gait_spec.stride_hz) if gait_spec is not None else float(p.gait_hz)
    command = _default_command(p, gait_spec, command)
    return {
        "format": policy_numpy.DEPLOY_FORMAT,
        "robot": "unitree_go2",
        "joint_names": list(c.JOINT_NAMES),
        "joint_order": "FL, FR, RL, RR x (hip abduction, thigh, calf)",
        "default_joint_pos": [round(float(x), 6) for x in c.DEFAULT_JOINT_POS],
        "control": control,
        "observation": _observation_section(p, obs_size, layout, last_action_lag),
        "gait_clock": {
            "hz": hz,
            "phase_at_reset": 0.0,
            "rule": "after each control step phase = (phase + hz * ctrl_dt) mod 1; the observation "
            "of step k uses the phase after k steps",
        },
        "command": {
            "default": [float(x) for x in command],
            "train_min": list(p.command_min),
            "train_max": list(p.command_max),
        },
        "policy": _policy_section(activation, hidden, obs_clip),
        "gait_spec": gait_spec.to_dict() if gait_spec is not None else None,
        "source": source or {},
    }


# ----------------------------------------------------------------------------- ONNX


def onnx_available() -> bool:
    try:
        import onnx  # noqa: F401
    except ImportError:
        return False
    return True


def onnx_model(arrays: dict, activation: str, obs_clip: float, norm_eps: float):
    """An onnx.ModelProto computing the deterministic action from raw obs [N, obs_size]."""
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    obs_size = int(arrays["obs_mean"].shape[-1])
    action_size = int(arrays["mean_bias"].shape[-1])
    inits, nodes = [], []

    def const(name, value):
        inits.append(numpy_helper.from_array(np.asarray(value, np.float32), name=name))
        return name

    std = np.sqrt(arrays["obs_var"].astype(np.float64) + norm_eps).astype(np.float32)
    nodes.append(helper.make_node("Sub", ["obs", const("obs_mean", arrays["obs_mean"])], ["centred"]))
    nodes.append(helper.make_node("Div", ["centred", const("obs_std", std)], ["scaled"]))
    nodes.append(
        helper.make_node("Clip", ["scaled", const("clip_lo", -obs_clip), const("clip_hi", obs_clip)], ["x0"])
    )
    x = "x0"
    n_hidden = sum(1 for k in arrays if k.startswith("hidden_") and k.endswith("_kernel"))
    for i in range(n_hidden):
        k, b = const(f"W{i}", arrays[f"hidden_{i}_kernel"]), const(f"b{i}", arrays[f"hidden_{i}_bias"])
        nodes.append(helper.make_node("MatMul", [x, k], [f"mm{i}"]))
        nodes.append(helper.make_node("Add", [f"mm{i}", b], [f"pre{i}"]))
        out = f"h{i}"
        if activation == "elu":
            nodes.append(helper.make_node("Elu", [f"pre{i}"], [out], alpha=1.0))
        elif activation in ("swish", "silu"):
            nodes.append(helper.make_node("Sigmoid", [f"pre{i}"], [f"sig{i}"]))
            nodes.append(helper.make_node("Mul", [f"pre{i}", f"sig{i}"], [out]))
        elif activation == "tanh":
            nodes.append(helper.make_node("Tanh", [f"pre{i}"], [out]))
        elif activation == "relu":
            nodes.append(helper.make_node("Relu", [f"pre{i}"], [out]))
        else:
            raise ValueError(f"no ONNX mapping for activation {activation!r}")
        x = out
    nodes.append(helper.make_node("MatMul", [x, const("W_mean", arrays["mean_kernel"])], ["mm_mean"]))
    nodes.append(helper.make_node("Add", ["mm_mean", const("b_mean", arrays["mean_bias"])], ["action"]))
    graph = helper.make_graph(
        nodes,
        "maroesl_go2_policy",
        [helper.make_tensor_value_info("obs", TensorProto.FLOAT, ["batch", obs_size])],
        [helper.make_tensor_value_info("action", TensorProto.FLOAT, ["batch", action_size])],
        inits,
    )
    model = helper.make_model(
        graph, opset_imports=[helper.make_opsetid("", ONNX_OPSET)], producer_name="maroesl-jax"
    )
    onnx.checker.check_model(model)
    return model


# ----------------------------------------------------------------------------- export


@dataclasses.dataclass(frozen=True)
class ExportResult:
    directory: str
    module: str
    weights: str
    spec: str
    onnx: str | None
    onnx_note: str


def export_policy(
    policy,
    out_dir: str,
    env_params=None,
    *,
    gait_spec=None,
    command=None,
    onnx: str = "auto",
    source: dict | None = None,
) -> ExportResult:
    """Write the deployable files for a JAX `Policy` into out_dir (created; files replaced).

    env_params: the EnvParams the policy was trained with (default EnvParams()).
    onnx: "auto" (write it when the onnx package is installed), "yes" (required) or "no".
    """
    from maroesl_jax.env.params import EnvParams

    if onnx not in ("auto", "yes", "no"):
        raise ValueError(f"onnx must be 'auto', 'yes' or 'no', got {onnx!r}")
    env_params = env_params or EnvParams()
    arrays = policy_arrays(policy)
    os.makedirs(out_dir, exist_ok=True)
    weights = os.path.join(out_dir, policy_numpy.WEIGHTS_FILE)
    np.savez(weights, **arrays)
    module = os.path.join(out_dir, "policy_numpy.py")
    shutil.copyfile(policy_numpy.__file__, module)
    hidden = tuple(
        int(arrays[f"hidden_{i}_bias"].shape[0])
        for i in range(sum(1 for k in arrays if k.startswith("hidden_") and k.endswith("_bias")))
    )
    spec = deploy_spec(
        env_params,
        obs_size=int(arrays["obs_mean"].shape[0]),
        action_size=int(arrays["mean_bias"].shape[0]),
        activation=policy.net.activation,
        obs_clip=policy.net.obs_clip,
        hidden=hidden,
        gait_spec=gait_spec,
        command=command,
        source=source,
    )
    onnx_path, note = None, "not written (onnx=no)"
    if onnx != "no":
        if onnx_available():
            import onnx as onnx_lib

            model = onnx_model(arrays, policy.net.activation, policy.net.obs_clip, _norm_eps())
            onnx_path = os.path.join(out_dir, ONNX_FILE)
            onnx_lib.save(model, onnx_path)
            note = f"written with the onnx helper API (opset {ONNX_OPSET}) from the exported weights"
        elif onnx == "yes":
            raise RuntimeError(
                "ONNX export needs the onnx package: pip install 'maroesl-jax[onnx]' (or pip install "
                "onnx), or export with --no-onnx"
            )
        else:
            note = "skipped: the onnx package is not installed (pip install onnx)"
    spec["onnx"] = {
        "file": ONNX_FILE if onnx_path else None,
        "opset": ONNX_OPSET,
        "note": note,
        "inputs": "obs float32 [batch, obs_size], raw (normalization is inside the graph)",
        "outputs": "action float32 [batch, action_size], deterministic",
    }
    spec_path = os.path.join(out_dir, policy_numpy.SPEC_FILE)
    with open(spec_path, "w") as f:
        json.dump(spec, f, indent=1)
    return ExportResult(
        directory=os.path.abspath(out_dir),
        module=module,
        weights=weights,
        spec=spec_path,
        onnx=onnx_path,
        onnx_note=note,
    )


# ----------------------------------------------------------------------------- run directories

_NAME_HINTS = ("final", "finetune", "fine_tune", "ppo_finetune", "policy", "best")


def _relative_to(path, base) -> str | None:
    if not (isinstance(path, str) and isinstance(base, str)):
        return None
    path, base = os.path.normpath(path), os.path.normpath(base)
    return os.path.relpath(path, base) if path.startswith(base + os.sep) else None


def _inside(root: str, rel) -> str | None:
    """root/rel when rel is a path that stays inside root (no absolute path, no '..' out)."""
    if not isinstance(rel, str):
        return None
    path = os.path.normpath(os.path.join(root, rel))
    return path if path.startswith(os.path.normpath(root) + os.sep) else None


def _run_final_policy(run_dir: str) -> str | None:
    """The final policy that a finished `learn` / `baseline-sds` run names in its summary.json.

    Given the run folder or its final/ folder (the final evaluation's). Resolved inside run_dir,
    so a run folder that was moved or copied still finds its own policy."""
    roots = [run_dir] + ([os.path.dirname(run_dir)] if os.path.basename(run_dir) == "final" else [])
    for root in roots:
        summary = _json_file(os.path.join(root, "summary.json"))
        summary = summary if isinstance(summary, dict) else {}
        path = _inside(root, summary.get("policy_rel"))
        if not isinstance(summary.get("policy_rel"), str):  # older summaries: under the run dir's old path
            path = _inside(root, _relative_to(summary.get("policy"), summary.get("run_dir")))
        if path is not None and os.path.exists(os.path.join(path, "policy.json")):
            return path
    return None


def find_policy_dir(run_dir: str, name: str | None = None) -> str:
    """The saved-policy directory (save_policy's: policy.json + params/) in a run directory.

    run_dir itself; in a finished `learn` / `baseline-sds` run (or its final/ folder), the final
    policy its summary.json names; else the one policy up to four levels below (checkpoint folders
    skipped). With several, `name` (a sub-path) picks one; otherwise a folder named
    final/finetune/policy/best wins, and a remaining tie is an error that lists the candidates.
    """
    run_dir = os.path.abspath(run_dir)
    if os.path.isfile(run_dir):
        raise FileNotFoundError(
            f"{run_dir} is a file; give a saved-policy folder (policy.json + params/) or a "
            "learn / baseline-sds run folder (`maroesl learn VIDEO --out DIR` makes one)"
        )
    if not os.path.isdir(run_dir):
        raise FileNotFoundError(f"run directory {run_dir} does not exist")
    if name is not None:
        path = os.path.join(run_dir, name)
        if not os.path.exists(os.path.join(path, "policy.json")):
            raise FileNotFoundError(f"{path} holds no saved policy (policy.json)")
        return path
    if os.path.exists(os.path.join(run_dir, "policy.json")):
        return run_dir
    final = _run_final_policy(run_dir)
    if final is not None:
        return final
    found = sorted(
        {
            os.path.dirname(p)
            for depth in ("*", "*/*", "*/*/*", "*/*/*/*")
            for p in glob.glob(os.path.join(run_dir, depth, "policy.json"))
            if "checkpoints" not in os.path.relpath(p, run_dir).split(os.sep)
        }
    )
    if os.path.exists(os.path.join(run_dir, "run.json")):  # a learn run without summary.json: not finished
        some = ", ".join(os.path.relpath(p, run_dir) for p in found[:3]) or "none yet"
        raise ValueError(
            f"{run_dir} is a learn / baseline-sds run that has not finished, so it has no final policy "
            "yet; rerun its learn command to finish it, or give one of its saved policies "
            f"({some}) as {run_dir}/SUBDIR or with --policy SUBDIR"
        )
    if not found:
        raise FileNotFoundError(
            f"no saved policy (policy.json from maroesl_jax.ppo.save_policy) in {run_dir} or the "
            "four folder levels below it"
        )
    if len(found) == 1:
        return found[0]
    for hint in _NAME_HINTS:
        hits = [p for p in found if os.path.basename(p).lower() == hint]
        if len(hits) == 1:
            return hits[0]
    rel = [os.path.relpath(p, run_dir) for p in found]
    raise ValueError(
        f"{run_dir} holds several saved policies: {rel}; give one of those folders "
        "(`maroesl export` also takes --policy SUBDIR)"
    )


def _json_file(path: str) -> dict:
    try:
        with open(path) as f:
            return json.load(f)
    except (OSError, json.JSONDecodeError):
        return {}


def run_metadata(policy_dir: str, run_dir: str | None = None) -> tuple[Any, Any, dict]:
    """(EnvParams, GaitSpec or None, notes) from the policy's metadata or the run's config.json.

    Looks for `env_params` (an EnvParams dict, as dataclasses.asdict or make_params takes)
    and `gait_spec` (GaitSpec.to_dict()) in policy.json's user metadata, then in
    config.json's metadata; falls back to EnvParams() and no gait spec, saying so in notes.
    """
    from maroesl_jax.env.params import EnvParams, make_params
    from maroesl_jax.gait import GaitSpec

    sources = [_json_file(os.path.join(policy_dir, "policy.json")).get("user", {})]
    for d in {policy_dir, run_dir or policy_dir, os.path.dirname(policy_dir)}:
        cfg = _json_file(os.path.join(d, "config.json"))
        sources.append(cfg.get("metadata", {}))
        sources.append(cfg)
    notes: dict = {}
    env_params, spec = None, None
    for src in sources:
        if env_params is None and isinstance(src.get("env_params"), dict):
            env_params = make_params(src["env_params"])
            notes["env_params"] = "from run metadata"
        if spec is None and isinstance(src.get("gait_spec"), dict):
            spec = GaitSpec.from_dict(src["gait_spec"])
            notes["gait_spec"] = "from run metadata"
    if env_params is None:
        env_params = EnvParams()
        notes["env_params"] = "defaults (the run stored no env_params)"
    if spec is None:
        notes["gait_spec"] = "none stored; gait clock and command come from env_params"
    return env_params, spec, notes


def export_run(
    run_dir: str,
    out_dir: str | None = None,
    *,
    policy_name: str | None = None,
    onnx: str = "auto",
    gait: str | None = None,
) -> ExportResult:
    """`maroesl export RUN_DIR`: find the saved policy and its metadata, write the export."""
    from maroesl_jax.gait import GaitSpec
    from maroesl_jax.ppo.checkpoint import load_policy

    policy_dir = find_policy_dir(run_dir, policy_name)
    policy, _ = load_policy(policy_dir)
    env_params, spec, notes = run_metadata(policy_dir, run_dir)
    if spec is not None:
        # Every trainer that stores a GaitSpec trains on task_from_gait(spec), one fixed command;
        # older policies recorded EnvParams' default command range instead.
        from maroesl_jax.env.go2 import params_for_gait

        env_params = params_for_gait(env_params, spec)
        notes["command"] = "the stored GaitSpec's fixed command and clock (what the policy was trained on)"
    if gait is not None:
        spec = GaitSpec.for_gait(gait)
        notes["gait_spec"] = f"--gait {gait} (defaults of that gait)"
        notes["command"] = "train range from the run's env_params; the default command and clock are --gait's"
    out_dir = out_dir or os.path.join(run_dir, "export")
    return export_policy(
        policy, out_dir, env_params, gait_spec=spec, onnx=onnx, source=dict(policy_dir=policy_dir, **notes)
    )
