"""CPU-MuJoCo runner: same observation, same PD law and same loop as the MJX env; smoke runs."""

import dataclasses
import json
import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from maroesl_jax.env import constants as c
from maroesl_jax.env import go2
from maroesl_jax.env.params import EnvParams
from maroesl_jax.evaluation import cpu_models as CM
from maroesl_jax.evaluation import sim2sim as S

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _env_obs(env, qpos, qvel, last_action, command, phase):
    """The env's own observation of a state: reward_state + observe, noise off."""
    data = mjx.forward(env.model, env.init_data.replace(qpos=qpos, qvel=qvel))
    z4 = jnp.zeros(4)
    rs = go2.reward_state(
        env,
        data,
        torque=jnp.zeros(12),
        action=last_action,
        last_action=jnp.zeros(12),
        contact=jnp.ones(4, bool),
        last_contact=jnp.ones(4, bool),
        foot_force=z4,
        air_time=z4,
        contact_time=z4,
        command=command,
        gait_phase=phase,
        gait_hz=jnp.float32(2.5),
    )
    dom = go2.sample_domain(env.params, jax.random.PRNGKey(0))
    obs, _ = go2.observe(env, rs, dom, jax.random.PRNGKey(1))
    return obs


def test_observation_matches_the_env_to_1e5(go2_env):
    spec = S.control_spec(go2_env.params)
    rng = np.random.default_rng(0)
    env_obs = jax.jit(lambda *a: _env_obs(go2_env, *a))
    for _ in range(4):
        qpos = np.asarray(go2_env.init_data.qpos, np.float64).copy()
        qpos[:3] += rng.normal(scale=0.05, size=3)
        quat = rng.normal(size=4)
        qpos[3:7] = quat / np.linalg.norm(quat)  # any orientation, not only upright
        qpos[7:] += rng.normal(scale=0.3, size=12)
        qvel = rng.normal(scale=1.5, size=18)
        last_action, command, phase = rng.normal(size=12), rng.normal(size=3), float(rng.random())
        ours = S.observation(spec, qpos, qvel, last_action, command, phase)
        theirs = np.asarray(
            env_obs(
                jnp.asarray(qpos, jnp.float32),
                jnp.asarray(qvel, jnp.float32),
                jnp.asarray(last_action, jnp.float32),
                jnp.asarray(command, jnp.float32),
                jnp.float32(phase),
            )
        )
        assert ours.shape == theirs.shape == (go2.OBS_SIZE,)
        np.testing.assert_allclose(ours, theirs, atol=1e-5, rtol=1e-5)


def test_control_loop_bookkeeping_matches_env_steps(go2_env, go2_batched):
    """Action history (LAST_ACTION_LAG), gait clock and command as env.go2.step keeps them."""
    reset, step = go2_batched
    spec = S.control_spec(go2_env.params)
    hz = float(go2_env.params.gait_hz)
    state = reset(jax.random.split(jax.random.PRNGKey(3), 1))
    rng = np.random.default_rng(1)
    history = [np.zeros(12) for _ in range(go2.LAST_ACTION_LAG)]
    phase = 0.0
    for k in range(5):
        qpos, qvel = np.asarray(state.data.qpos[0], np.float64), np.asarray(state.data.qvel[0], np.float64)
        ours = S.observation(spec, qpos, qvel, history[0], np.asarray(state.command[0]), phase)
        np.testing.assert_allclose(
            ours, np.asarray(state.obs[0]), atol=1e-5, rtol=1e-5, err_msg=f"control step {k}"
        )
        action = rng.uniform(-0.5, 0.5, 12)
        state = step(state, jnp.asarray(action[None], jnp.float32))
        history = history[1:] + [action]
        phase = (phase + hz * go2_env.params.ctrl_dt) % 1.0


def test_pd_physics_matches_mjx_on_the_training_model(go2_env, go2_batched):
    """Same model and solver (feet, dt 0.004): one control step of CPU PD == one MJX step."""
    reset, step = go2_batched
    p = go2_env.params
    state = reset(jax.random.split(jax.random.PRNGKey(4), 1))
    action = np.random.default_rng(2).uniform(-1, 1, 12)
    nxt = step(state, jnp.asarray(action[None], jnp.float32))
    from maroesl_jax.env.go2_model import load_mj_model

    m = load_mj_model("feet", timestep=p.sim_dt)
    d = mujoco.MjData(m)
    d.qpos[:] = np.asarray(state.data.qpos[0])
    d.qvel[:] = np.asarray(state.data.qvel[0])
    target = np.clip(c.DEFAULT_JOINT_POS + p.action_scale * action, m.jnt_range[1:, 0], m.jnt_range[1:, 1])
    S.pd_physics(m, d, target, p)
    np.testing.assert_allclose(d.qpos, np.asarray(nxt.data.qpos[0]), atol=1e-5)  # measured: ~1e-7
    assert np.abs(d.qpos[7:] - np.asarray(state.data.qpos[0, 7:])).max() > 0.02, (
        "the step should move the joints"
    )


def test_cpu_rollout_stands_with_zero_action_and_randomization_runs():
    params = EnvParams()
    cfg = S.Sim2SimConfig(n_episodes=1, episode_s=2.0, randomize=False, obs_noise=False)
    rep, arr = S.run_cpu(lambda obs: np.zeros(12), params, None, cfg)
    assert rep.falls == 0 and arr.qpos.shape == (100, 1, 19)
    assert 0.22 < arr.qpos[-1, 0, 2] < 0.28 and arr.contacts[-10:].all()
    assert abs(rep.mean_forward_speed) < 0.05
    # Randomization + pushes + noise, a policy that kicks hard: it runs, and falls are counted.
    push = params.replace(randomization=dataclasses.replace(params.randomization, push_interval_s=0.2))
    rng = np.random.default_rng(0)
    cfg = S.Sim2SimConfig(n_episodes=2, episode_s=2.0, seed=3)
    rep, arr = S.run_cpu(lambda obs: rng.uniform(-4, 4, 12), push, None, cfg)
    assert arr.terminated.shape == (100, 2) and rep.falls == int(arr.terminated.sum())
    assert np.isfinite(arr.qpos).all()


def test_domain_draws_stay_in_the_training_ranges():
    r = EnvParams().randomization
    rng = np.random.default_rng(0)
    plant = S.cpu_plant()
    m, feet = plant.model, plant.feet
    nominal = S.Nominal.of(m)
    for _ in range(20):
        dom = S.sample_domain(rng, r)
        assert r.friction[0] <= dom.friction <= r.friction[1]
        S.apply_domain(m, nominal, dom, feet)
        assert np.allclose(m.geom_friction[feet, 0], dom.friction)
        total = m.body_mass[1:].sum()
        assert abs(total - (nominal.mass[1:].sum() * dom.link_mass_scale + dom.base_mass_offset)) < 1e-9


@pytest.mark.slow
def test_sim_to_sim_script_smoke_with_an_untrained_policy(tmp_path):
    """experiments/sim_to_sim.py runs MJX and CPU MuJoCo and prints one JSON line."""
    from maroesl_jax.ppo.checkpoint import save_policy
    from maroesl_jax.ppo.networks import NetworkConfig, make_policy

    pol = make_policy(
        NetworkConfig(actor_hidden=(32,), critic_hidden=(8,)), jax.random.PRNGKey(0), go2.OBS_SIZE, 12
    )
    save_policy(str(tmp_path / "pol"), pol)
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    out = subprocess.run(
        [
            sys.executable,
            os.path.join(ROOT, "experiments", "sim_to_sim.py"),
            str(tmp_path / "pol"),
            "--tiny",
            "--gait",
            "trot",
            "--figures",
            str(tmp_path / "fig"),
        ],
        check=True,
        capture_output=True,
        text=True,
        env=env,
        cwd=ROOT,
        timeout=600,
    )
    res = json.loads(out.stdout.strip().splitlines()[-1])
    for sim in ("mjx", "cpu_mujoco"):
        r = res[sim]
        assert r["episodes"] == 2 and isinstance(r["falls"], int) and r["gait_score"] is not None
    assert "comparison" in res and os.path.exists(tmp_path / "fig" / "contacts_cpu_mujoco.png")


def test_summarize_names_the_majority_gait_of_its_slots():
    from maroesl_jax.gait import GaitSpec
    from maroesl_jax.rewards.gait_metrics import contacts_from_spec

    dt, T = 0.02, 400
    trot, pace = GaitSpec.for_gait("trot"), GaitSpec.for_gait("pace")
    contacts = np.stack([contacts_from_spec(s, T * dt, dt) for s in (pace, trot, trot)], axis=1)
    z = np.zeros((T, 3, 3))
    arr = S.RolloutArrays(
        qpos=np.zeros((T, 3, 19)),
        base_lin_vel=z,
        contacts=contacts,
        foot_height=np.zeros((T, 3, 4)),
        command=z,
        terminated=np.zeros((T, 3), bool),
        dt=dt,
    )
    rep = S.summarize(arr, "cpu_mujoco", trot)
    assert rep.gait_class == ["pace", "trot", "trot"]
    assert rep.majority_class == "trot" and rep.to_dict()["majority_class"] == "trot"


# ----------------------------------------------------------------------------- Menagerie's Go2 (issue 26)


def _menagerie_or_skip():
    try:
        return CM.menagerie_path()
    except CM.ModelNotFoundError as e:
        pytest.skip(str(e))


def test_menagerie_plant_maps_joints_motors_and_feet_by_name():
    _menagerie_or_skip()
    plant = CM.menagerie_plant()
    m = plant.model
    names = lambda kind, ids: [mujoco.mj_id2name(m, kind, int(i)) for i in ids]  # noqa: E731
    joint_of_qadr = {
        int(m.jnt_qposadr[j]): mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, j) for j in range(m.njnt)
    }
    assert [joint_of_qadr[int(a)] for a in plant.qadr] == list(c.JOINT_NAMES)
    assert names(mujoco.mjtObj.mjOBJ_JOINT, m.actuator_trnid[plant.actuators, 0]) == list(c.JOINT_NAMES)
    assert names(mujoco.mjtObj.mjOBJ_GEOM, plant.feet) == list(c.LEGS)
    np.testing.assert_allclose(plant.torque_limits, c.TORQUE_LIMITS, rtol=1e-6)
    # the start: our standing pose, the lowest foot as far above the floor as on our model
    np.testing.assert_allclose(plant.home_qpos[plant.qadr], c.DEFAULT_JOINT_POS, atol=1e-7)
    ours = CM.our_plant()
    assert abs(plant.home_qpos[2] - ours.home_qpos[2]) < 1e-3


def _reordered_xml() -> str:
    """Our full model with the legs written RR, RL, FR, FL and the motors in reverse order."""
    from maroesl_jax.env.go2_model import go2_xml

    xml = go2_xml("full", timestep=0.002)
    marker = '\n      <body name="'
    start, end = xml.index(marker), xml.index("\n    </body>\n  </worldbody>")
    legs = [marker + b for b in xml[start:end].split(marker)[1:]]
    lines = xml[end:].split("\n")
    motors = [i for i, line in enumerate(lines) if "<motor " in line]
    for i, line in zip(motors, [lines[i] for i in motors][::-1]):
        lines[i] = line
    return xml[:start] + "".join(legs[::-1]) + "\n".join(lines)


def test_plant_reorders_a_model_whose_joints_and_motors_are_listed_differently():
    """Name mapping, not index: the same robot written in another order moves the same way."""
    m = mujoco.MjModel.from_xml_string(_reordered_xml())
    plant = CM.plant_from_model(m, "reordered", "test", home_qpos=None)
    assert list(plant.qadr) == [16, 17, 18, 13, 14, 15, 10, 11, 12, 7, 8, 9]
    assert list(plant.actuators) == list(range(11, -1, -1))
    ours = CM.our_plant("full")
    np.testing.assert_allclose(plant.our_qpos(plant.home_qpos), ours.home_qpos, atol=1e-6)
    cfg = S.Sim2SimConfig(n_episodes=1, episode_s=0.5, randomize=False, obs_noise=False)
    runs = []
    for pl in (ours, plant):
        rng = np.random.default_rng(0)
        runs.append(S.run_cpu_rollout(lambda obs: rng.uniform(-1, 1, 12), EnvParams(), None, cfg, plant=pl))
    np.testing.assert_allclose(runs[1].qpos, runs[0].qpos, atol=1e-4)
    assert np.abs(runs[0].qpos[-1, 0, 7:] - ours.home_qpos[7:]).max() > 0.05, (
        "the actions should move the joints"
    )


def test_menagerie_stands_under_our_pd_for_5_s():
    """The harness on a model we did not write: zero action holds the standing pose."""
    _menagerie_or_skip()
    cfg = S.Sim2SimConfig(n_episodes=1, episode_s=5.0, randomize=False, obs_noise=False, model="menagerie")
    rep, arr = S.run_cpu(lambda obs: np.zeros(12), EnvParams(), None, cfg)
    assert rep.falls == 0 and arr.contacts[50:].all()
    assert 0.22 < arr.qpos[-1, 0, 2] < 0.28 and abs(rep.mean_forward_speed) < 0.05
    # same masses, joint dynamics and feet as our full model: it settles into the same crouch
    _, ours = S.run_cpu(lambda obs: np.zeros(12), EnvParams(), None, dataclasses.replace(cfg, model="ours"))
    np.testing.assert_allclose(arr.qpos[-1, 0], ours.qpos[-1, 0], atol=1e-3)


def test_missing_menagerie_model_names_the_path_and_how_to_pass_one(tmp_path, monkeypatch):
    monkeypatch.delenv(CM.MENAGERIE_ENV, raising=False)
    with pytest.raises(CM.ModelNotFoundError, match="--target-model PATH"):
        CM.menagerie_path(str(tmp_path / "nowhere"))
    monkeypatch.setenv(CM.MENAGERIE_ENV, str(tmp_path))
    with pytest.raises(CM.ModelNotFoundError, match=str(tmp_path)):
        CM.menagerie_path()


def test_ablations_edit_a_copy():
    _menagerie_or_skip()
    plant = CM.menagerie_plant()
    ab = CM.ablated(plant, ("no_frictionloss", "feet_condim3"))
    assert (ab.model.dof_frictionloss[ab.dadr] == 0).all() and (ab.model.geom_condim[ab.feet] == 3).all()
    assert (plant.model.dof_frictionloss[plant.dadr] == 0.2).all() and (
        plant.model.geom_condim[plant.feet] == 6
    ).all()
    with pytest.raises(ValueError, match="unknown ablation"):
        CM.ablated(plant, ("no_gravity",))


def _untrained_policy(path):
    from maroesl_jax.ppo.checkpoint import save_policy
    from maroesl_jax.ppo.networks import NetworkConfig, make_policy

    pol = make_policy(
        NetworkConfig(actor_hidden=(32,), critic_hidden=(8,)), jax.random.PRNGKey(0), go2.OBS_SIZE, 12
    )
    save_policy(str(path), pol)
    return str(path)


def _script(*args, env=None):
    env = dict(os.environ, JAX_PLATFORMS="cpu", **(env or {}))
    return subprocess.run(
        [sys.executable, os.path.join(ROOT, "experiments", "sim_to_sim.py"), *args],
        capture_output=True,
        text=True,
        env=env,
        cwd=ROOT,
        timeout=600,
    )


def test_sim_to_sim_script_runs_both_cpu_models_or_says_where_menagerie_is_missing(tmp_path):
    _menagerie_or_skip()
    pol = _untrained_policy(tmp_path / "pol")
    out = _script(pol, "--tiny", "--gait", "trot", "--skip-mjx", "--model", "ours,menagerie")
    assert out.returncode == 0, out.stderr
    res = json.loads(out.stdout.strip().splitlines()[-1])
    assert res["comparison"]["simulators"] == ["cpu_mujoco", "cpu_mujoco_menagerie"]
    assert res["cpu_mujoco_menagerie"]["simulator"] == "cpu_mujoco_menagerie"
    assert res["menagerie_model"].endswith(".xml")
    assert res["cpu_mujoco_menagerie"]["episodes"] == 2 and "CPU / CPU Menagerie" in res["markdown_header"]
    out = _script(
        pol, "--tiny", "--skip-mjx", "--model", "menagerie", env={CM.MENAGERIE_ENV: str(tmp_path / "none")}
    )
    assert (
        out.returncode == 2 and str(tmp_path / "none") in out.stderr and "--target-model PATH" in out.stderr
    )


TROT_POLICY = os.path.join(ROOT, "benchmarks", "policies", "trot")


@pytest.mark.parametrize("model", ["ours", "menagerie"])
def test_committed_trot_policy_walks_on_both_cpu_models(model):
    """The committed trot (benchmarks/policies/trot, a `maroesl export`) for 5 s in CPU MuJoCo,
    nominal physics: no fall, the trot's contact pattern, and it moves forward."""
    if not os.path.exists(os.path.join(TROT_POLICY, "deploy.json")):
        pytest.skip(
            f"no committed trot policy at {TROT_POLICY} (benchmarks/policies/trot: a `maroesl export`)"
        )
    if model == "menagerie":
        _menagerie_or_skip()
    _, policy_fn, info = S.load_policy_any(TROT_POLICY)
    params, spec = S.policy_setting(info)
    cfg = S.Sim2SimConfig(n_episodes=1, episode_s=5.0, randomize=False, obs_noise=False, model=model)
    rep, _ = S.run_cpu(policy_fn, params, spec, cfg)
    assert rep.falls == 0, rep
    assert rep.majority_class == "trot" and rep.gait_score > 0.8, rep
    assert rep.speed_error < 0.25, rep


def _random_numpy_policy(seed: int = 0):
    from maroesl_jax.evaluation.policy_numpy import NumpyPolicy

    rng = np.random.default_rng(seed)
    weights = dict(
        hidden_0_kernel=rng.normal(0, 0.3, (go2.OBS_SIZE, 16)),
        hidden_0_bias=np.zeros(16),
        mean_kernel=rng.normal(0, 0.3, (16, c.ACTION_SIZE)),
        mean_bias=np.zeros(c.ACTION_SIZE),
        obs_mean=np.zeros(go2.OBS_SIZE),
        obs_var=np.ones(go2.OBS_SIZE),
    )
    return NumpyPolicy(weights, "elu", 5.0, 1e-8)


def test_cpu_slots_in_worker_processes_give_the_same_rollout(monkeypatch):
    """Each slot draws from its own generator: two spawned workers give what one process gives,
    randomization, pushes and noise on; a closure policy (not picklable) runs in-process."""
    import multiprocessing

    pools = []
    real_context = multiprocessing.get_context

    class CountingContext:
        def __init__(self, method):
            self.ctx = real_context(method)

        def Pool(self, n, **kw):  # noqa: N802 - multiprocessing's name
            pools.append(n)
            return self.ctx.Pool(n, **kw)

    monkeypatch.setattr(multiprocessing, "get_context", CountingContext)
    policy = _random_numpy_policy()
    cfg = S.Sim2SimConfig(n_episodes=3, episode_s=0.6, sim_dt=0.004, iterations=20, ls_iterations=10)
    p = dataclasses.replace(
        EnvParams(), randomization=dataclasses.replace(EnvParams().randomization, push_interval_s=0.2)
    )
    one = S.run_cpu_rollout(policy, p, None, cfg)
    assert pools == []
    two = S.run_cpu_rollout(policy, p, None, dataclasses.replace(cfg, workers=2))
    assert pools == [2], "the slots should have run in two worker processes"
    for name in ("qpos", "base_lin_vel", "contacts", "foot_height", "terminated"):
        np.testing.assert_array_equal(getattr(two, name), getattr(one, name), err_msg=name)
    assert np.abs(one.qpos[-1, 0] - one.qpos[-1, 1]).max() > 1e-3, "slots should differ (own draws)"
    closure = S.run_cpu_rollout(lambda obs: policy(obs), p, None, dataclasses.replace(cfg, workers=2))
    np.testing.assert_array_equal(closure.qpos, one.qpos)
    assert pools == [2], "a closure cannot travel to a worker: it runs here"


def test_worker_count_follows_the_rollout_size_and_the_cores_this_process_may_use():
    assert 1 <= S.usable_cores() <= (os.cpu_count() or 1)
    assert S.auto_workers(2, 1.0, 8) == 1  # too small to be worth spawning workers
    assert S.auto_workers(10, 20.0, 3) == 3  # one per core
    assert S.auto_workers(4, 20.0, 16) == 4  # at most one per episode
