"""Deployable export: the NumPy policy matches the JAX policy to 1e-5, without JAX; deploy.json
carries the control facts; ONNX (when installed) computes the same actions; `maroesl export`."""

import json
import os
import subprocess
import sys

import jax
import numpy as np
import pytest

from maroesl_jax.env.go2 import OBS_SIZE, POLICY_OBS_LAYOUT
from maroesl_jax.env.params import EnvParams
from maroesl_jax.evaluation import export as E
from maroesl_jax.evaluation import policy_numpy as pn
from maroesl_jax.gait import GaitSpec
from maroesl_jax.ppo.networks import NetworkConfig, make_policy, policy_action
from maroesl_jax.ppo.normalizer import NormalizerState


def _trained_looking_policy(activation="elu", hidden=(64, 32), seed=0):
    """A policy whose actions are O(1) like a trained one (a fresh head is scaled by 0.01) with a real normalizer."""
    net = NetworkConfig(actor_hidden=hidden, critic_hidden=(8,), activation=activation)
    pol = make_policy(net, jax.random.PRNGKey(seed), OBS_SIZE, 12)
    params = jax.tree.map(lambda x: x, pol.actor_params)
    params["params"]["mean"]["kernel"] = params["params"]["mean"]["kernel"] * 5.0
    rng = np.random.default_rng(seed)
    norm = NormalizerState(
        mean=jax.numpy.asarray(rng.normal(size=OBS_SIZE), jax.numpy.float32),
        var=jax.numpy.asarray(rng.uniform(0.1, 3.0, OBS_SIZE), jax.numpy.float32),
        count=jax.numpy.float32(1000.0),
    )
    return pol.replace(actor_params=params, obs_norm=norm)


def _obs(n=256, seed=1):
    # Wide enough that some entries hit the +-obs_clip normalization clip.
    return np.random.default_rng(seed).normal(scale=4.0, size=(n, OBS_SIZE)).astype(np.float32)


@pytest.mark.parametrize("activation", ["elu", "swish", "tanh", "relu"])
def test_numpy_policy_matches_jax_to_1e5(activation):
    pol = _trained_looking_policy(activation)
    obs = _obs()
    jax_a = np.asarray(policy_action(pol, obs))
    np_a = E.numpy_policy(pol)(obs)
    assert np.abs(jax_a).max() > 0.5, "actions should not be trivially small"
    np.testing.assert_allclose(np_a, jax_a, atol=1e-5, rtol=0)
    np.testing.assert_allclose(E.numpy_policy(pol)(obs[0]), jax_a[0], atol=1e-5, rtol=0)


def test_export_refuses_a_stacked_population_and_non_finite_weights(tmp_path):
    pol = _trained_looking_policy()
    stacked = jax.tree.map(lambda x: np.stack([x, x]), pol)
    with pytest.raises(ValueError, match="one candidate's policy"):
        E.export_policy(stacked, str(tmp_path / "a"), onnx="no")
    broken = pol.replace(obs_norm=pol.obs_norm.replace(var=pol.obs_norm.var.at[3].set(np.nan)))
    with pytest.raises(ValueError, match="NaN or inf .* stayed alive"):
        E.export_policy(broken, str(tmp_path / "b"), onnx="no")
    assert not os.path.exists(tmp_path / "b")


def test_export_dir_runs_without_jax_and_matches(tmp_path):
    pol = _trained_looking_policy("elu", hidden=(512, 256, 128))
    res = E.export_policy(
        pol, str(tmp_path / "exp"), EnvParams(), gait_spec=GaitSpec.for_gait("bound"), onnx="no"
    )
    obs = _obs(64)
    np.save(tmp_path / "obs.npy", obs)
    # A fresh interpreter where importing jax fails: only numpy and the copied module are used.
    script = (
        "import sys, importlib.util, numpy as np\n"
        "sys.modules['jax'] = None; sys.modules['flax'] = None; sys.modules['maroesl_jax'] = None\n"
        f"spec = importlib.util.spec_from_file_location('policy_numpy', {res.module!r})\n"
        "mod = importlib.util.module_from_spec(spec); spec.loader.exec_module(mod)\n"
        f"pol = mod.NumpyPolicy.load({res.directory!r})\n"
        f"np.save({str(tmp_path / 'act.npy')!r}, pol(np.load({str(tmp_path / 'obs.npy')!r})))\n"
    )
    subprocess.run([sys.executable, "-c", script], check=True, cwd=str(tmp_path))
    np.testing.assert_allclose(
        np.load(tmp_path / "act.npy"), np.asarray(policy_action(pol, obs)), atol=1e-5, rtol=0
    )


def test_deploy_json_has_what_a_robot_loop_needs(tmp_path):
    params = EnvParams(kp=40.0, kd=0.8, action_scale=0.25)
    spec_g = GaitSpec.for_gait("pronk")
    res = E.export_policy(_trained_looking_policy(), str(tmp_path), params, gait_spec=spec_g, onnx="no")
    spec = json.load(open(res.spec))
    c = spec["control"]
    assert (c["kp"], c["kd"], c["action_scale"], c["action_clip"]) == (40.0, 0.8, 0.25, params.action_clip)
    assert c["ctrl_dt"] == params.ctrl_dt and c["pd_dt"] == params.sim_dt
    assert len(spec["default_joint_pos"]) == 12 and spec["default_joint_pos"][1] == pytest.approx(0.9)
    assert len(c["torque_limits"]) == 12 and all(
        lo < hi for lo, hi in zip(c["joint_lower"], c["joint_upper"])
    )
    layout = spec["observation"]["layout"]
    assert [(e["name"], e["size"]) for e in layout] == list(POLICY_OBS_LAYOUT)
    assert [e["start"] for e in layout] == list(np.cumsum([0] + [s for _, s in POLICY_OBS_LAYOUT])[:-1])
    assert spec["observation"]["size"] == OBS_SIZE
    assert spec["gait_clock"]["hz"] == spec_g.stride_hz
    assert spec["command"]["default"] == [spec_g.forward_speed, 0.0, 0.0]
    # The helpers follow it: targets are clipped to the joint range, torques to the limits.
    tgt = pn.joint_targets(spec, np.full(12, 100.0))
    assert np.all(tgt <= np.asarray(c["joint_upper"]) + 1e-12)
    tau = pn.pd_torque(spec, tgt, np.zeros(12), np.zeros(12))
    assert np.all(np.abs(tau) <= np.asarray(c["torque_limits"]) + 1e-12)


def test_controller_feeds_back_the_lagged_action():
    pol = _trained_looking_policy()
    spec = E.deploy_spec(
        EnvParams(),
        obs_size=OBS_SIZE,
        action_size=12,
        activation="elu",
        obs_clip=10.0,
        hidden=(64, 32),
        last_action_lag=2,
    )
    ctrl = pn.Go2Controller(E.numpy_policy(pol), spec)
    state = dict(
        quat_wxyz=[1, 0, 0, 0],
        gyro_body=np.zeros(3),
        q=np.asarray(spec["default_joint_pos"]),
        qd=np.zeros(12),
    )
    la = slice(30, 42)  # last_action's place in the layout
    o0 = ctrl.observation(**state)
    ctrl.step(**state)
    a0 = ctrl.history[-1].copy()
    o1 = ctrl.observation(**state)
    ctrl.step(**state)
    o2 = ctrl.observation(**state)
    assert np.all(o0[la] == 0) and np.all(o1[la] == 0)
    np.testing.assert_allclose(o2[la], a0)
    np.testing.assert_allclose(
        o2[-2:],
        [
            np.sin(2 * np.pi * 2 * 0.02 * spec["gait_clock"]["hz"]),
            np.cos(2 * np.pi * 2 * 0.02 * spec["gait_clock"]["hz"]),
        ],
    )


def test_onnx_graph_matches_numpy(tmp_path):
    onnx = pytest.importorskip("onnx")
    from onnx.reference import ReferenceEvaluator

    for activation in ("elu", "swish"):
        pol = _trained_looking_policy(activation)
        res = E.export_policy(pol, str(tmp_path / activation), EnvParams(), onnx="yes")
        assert res.onnx and os.path.exists(res.onnx)
        obs = _obs(32)
        (out,) = ReferenceEvaluator(onnx.load(res.onnx)).run(None, {"obs": obs})
        np.testing.assert_allclose(out, np.asarray(policy_action(pol, obs)), atol=1e-5, rtol=0)


def test_onnx_required_but_missing_is_explained(tmp_path, monkeypatch):
    monkeypatch.setattr(E, "onnx_available", lambda: False)
    with pytest.raises(RuntimeError, match="pip install"):
        E.export_policy(_trained_looking_policy(), str(tmp_path), onnx="yes")
    res = E.export_policy(_trained_looking_policy(), str(tmp_path), onnx="auto")
    assert res.onnx is None and "not installed" in json.load(open(res.spec))["onnx"]["note"]


def test_maroesl_export_cli_on_a_run_dir(tmp_path, capsys):
    from maroesl_jax.cli import main
    from maroesl_jax.ppo.checkpoint import save_policy

    pol = _trained_looking_policy()
    run = tmp_path / "run"
    trot = GaitSpec.for_gait("trot", forward_speed=0.274, stride_hz=2.51)  # as a clip's analysis gives
    save_policy(str(run / "final"), pol, metadata=dict(env_params={"kp": 35.0}, gait_spec=trot.to_dict()))
    assert main(["export", str(run), "--no-onnx"]) == 0
    out = json.loads(capsys.readouterr().out)
    spec = pn.load_spec(out["directory"])
    assert spec["control"]["kp"] == 35.0 and spec["gait_spec"]["name"] == "trot"
    # A policy that stores its GaitSpec was trained on that spec's one command, whatever the
    # stored EnvParams' default range says (here EnvParams' 0.6 m/s, as older runs recorded).
    want = [trot.forward_speed, 0.0, 0.0]
    assert spec["command"]["train_min"] == spec["command"]["train_max"] == want
    np.testing.assert_allclose(spec["command"]["default"], want)
    np.testing.assert_allclose(spec["gait_clock"]["hz"], trot.stride_hz)
    obs = _obs(8)
    np.testing.assert_allclose(
        pn.NumpyPolicy.load(out["directory"])(obs), np.asarray(policy_action(pol, obs)), atol=1e-5, rtol=0
    )
    # Two policies and no hint: the error lists them and says how to choose.
    save_policy(str(run / "cand_a"), pol)
    save_policy(str(run / "cand_b"), pol)
    os.rename(run / "final", run / "cand_c")
    assert main(["export", str(run)]) == 2
    assert "--policy" in capsys.readouterr().err
    assert main(["export", str(tmp_path / "nowhere")]) == 2


def test_a_finished_run_dir_stands_for_its_final_policy_even_when_moved(tmp_path):
    from maroesl_jax.ppo.checkpoint import save_policy

    pol = _trained_looking_policy()
    run = tmp_path / "run"
    kept, tuned = (
        run / "phase1/round0/policies/c02",
        run / "phase3/policies/c05",
    )  # four and three levels down
    save_policy(str(kept), pol)
    save_policy(str(tuned), pol)
    with pytest.raises(ValueError, match="several saved policies"):  # no summary yet (a run in progress)
        E.find_policy_dir(str(run))
    # The guard kept phase 1's policy; summaries before policy_rel named it relative to the old cwd.
    (run / "final").mkdir()
    (run / "summary.json").write_text(
        json.dumps(dict(run_dir="runs/old", policy="runs/old/phase1/round0/policies/c02"))
    )
    assert E.find_policy_dir(str(run)) == E.find_policy_dir(str(run / "final")) == str(kept)
    (run / "summary.json").write_text(
        json.dumps(dict(run_dir="elsewhere", policy="x", policy_rel="phase3/policies/c05"))
    )
    assert E.find_policy_dir(str(run)) == str(tuned)
    # A summary naming a policy outside the run folder, or not a path at all, is not followed.
    save_policy(str(tmp_path / "outside"), pol)
    for bad in ("../outside", str(tmp_path / "outside"), 3, None):
        (run / "summary.json").write_text(json.dumps(dict(policy_rel=bad)))
        with pytest.raises(ValueError, match="several saved policies"):
            E.find_policy_dir(str(run))
    (run / "summary.json").write_text("[1, 2]")
    with pytest.raises(ValueError, match="several saved policies"):
        E.find_policy_dir(str(run))
    # A baseline-sds round's policy sits four levels down: found when it is the only one.
    sds = tmp_path / "sds_run/sds/round1/policies/c01"
    save_policy(str(sds), pol)
    assert E.find_policy_dir(str(tmp_path / "sds_run")) == str(sds)
