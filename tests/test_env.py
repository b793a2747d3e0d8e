import dataclasses
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from maroesl_jax.env import go2
from maroesl_jax.env.params import EnvParams, make_params
from maroesl_jax.env.reward_state import FIELD_NAMES, RewardState, reward_state_doc

N = 4


def _run(step, state, actions):
    heights, dones = [], []
    for a in actions:
        state = step(state, a)
        heights.append(np.asarray(state.reward_state.base_height))
        dones.append(np.asarray(state.done))
    return state, np.stack(heights), np.stack(dones)


def test_stands_for_five_seconds_with_zero_action(go2_batched):
    reset, step = go2_batched
    state = reset(jax.random.split(jax.random.PRNGKey(0), N))
    state, heights, dones = _run(step, state, [jnp.zeros((N, 12))] * 250)
    assert dones.sum() == 0, "the robot fell or the episode ended while standing"
    settled = heights[50:]
    assert settled.min() > 0.20 and settled.max() < 0.32, (settled.min(), settled.max())
    assert np.ptp(settled[-50:]) < 0.005  # settled, not drifting
    rs = state.reward_state
    assert np.all(np.asarray(rs.foot_contact)), "all four feet should be on the ground"
    np.testing.assert_allclose(np.asarray(rs.foot_force).sum(-1), 15.206 * 9.81, rtol=0.05)
    np.testing.assert_allclose(np.asarray(rs.projected_gravity)[:, 2], -1.0, atol=0.01)


def test_shapes(go2_batched):
    reset, step = go2_batched
    state = reset(jax.random.split(jax.random.PRNGKey(1), N))
    state = step(state, jnp.zeros((N, 12)))
    assert state.obs.shape == (N, go2.OBS_SIZE) == (N, 47)
    assert state.privileged_obs.shape == (N, go2.PRIVILEGED_OBS_SIZE)
    assert state.done.shape == state.truncated.shape == state.terminated.shape == (N,)
    rs = state.reward_state
    for f in dataclasses.fields(RewardState):
        assert getattr(rs, f.name).shape == (N, *f.metadata["shape"]), f.name
    assert rs.foot_contact.dtype == jnp.bool_


def test_same_key_same_trajectory(go2_env_dr):
    reset = jax.jit(jax.vmap(lambda k: go2.reset(go2_env_dr, k)))
    step = jax.jit(jax.vmap(lambda s, a: go2.step(go2_env_dr, s, a)))
    actions = [jax.random.normal(jax.random.PRNGKey(i), (N, 12)) * 0.3 for i in range(12)]

    def traj(seed):
        s = reset(jax.random.split(jax.random.PRNGKey(seed), N))
        out = []
        for a in actions:
            s = step(s, a)
            out.append(np.asarray(s.data.qpos))
        return np.stack(out)

    a, b, other = traj(3), traj(3), traj(4)
    np.testing.assert_array_equal(a, b)
    assert np.abs(a - other).max() > 1e-3


def test_domain_randomization_in_range(go2_env_dr):
    r = go2_env_dr.params.randomization
    doms = jax.vmap(lambda k: go2.sample_domain(go2_env_dr.params, k))(
        jax.random.split(jax.random.PRNGKey(0), 2000)
    )
    for name in ("friction", "base_mass_offset", "link_mass_scale", "kp_scale", "kd_scale", "motor_strength"):
        lo, hi = getattr(r, name)
        v = np.asarray(getattr(doms, name))
        assert v.min() >= lo and v.max() <= hi, name
        assert v.max() - v.min() > 0.8 * (hi - lo), f"{name} does not cover its range"
    com = np.asarray(doms.com_offset)
    assert np.abs(com).max() <= r.com_offset
    assert 0.1 < np.asarray(doms.latency).mean() < 0.3
    # The randomized model carries the draw.
    m = go2.randomized_model(go2_env_dr, jax.tree.map(lambda x: x[0], doms))
    base_mass = float(m.body_mass[1])
    expected = float(go2_env_dr.model.body_mass[1]) * float(doms.link_mass_scale[0]) + float(
        doms.base_mass_offset[0]
    )
    assert base_mass == pytest.approx(expected, rel=1e-5)


def test_auto_reset_on_time_limit(go2_env_dr):
    reset = jax.jit(jax.vmap(lambda k: go2.reset(go2_env_dr, k)))
    step = jax.jit(jax.vmap(lambda s, a: go2.step(go2_env_dr, s, a)))
    s = reset(jax.random.split(jax.random.PRNGKey(5), N))
    truncs = []
    for _ in range(go2_env_dr.params.episode_length):
        prev = s
        s = step(s, jnp.zeros((N, 12)))
        truncs.append(np.asarray(s.truncated))
    done = np.asarray(s.done).astype(bool)
    # Every env that was not terminated earlier truncates exactly at the limit and restarts.
    assert np.asarray(s.truncated)[done & ~np.asarray(s.terminated).astype(bool)].all()
    assert (np.asarray(s.episode_step)[done] == 0).all()
    assert not np.allclose(np.asarray(s.final_obs)[done], np.asarray(s.obs)[done])
    # The terminal reward_state still describes the last step, not the reset pose.
    np.testing.assert_allclose(np.asarray(s.reward_state.base_pos)[done][:, 2] > 0.15, True)
    del prev, truncs


def test_reward_state_doc_lists_every_field():
    doc = reward_state_doc()
    for name in FIELD_NAMES:
        assert f"s.{name} " in doc, name
    assert "FL, FR, RL, RR" in doc


@pytest.mark.parametrize(
    "bad, fragment",
    [
        (dict(ctrl_dt=0.021), "whole multiple"),
        (dict(kp=-1.0), "kp must be"),
        (dict(kd=-0.1), "kd must be"),
        (dict(randomization={"frictoin": (0.4, 1.0)}), "unknown randomization key"),
        (dict(bogus=1), "unknown EnvParams key"),
        (dict(randomization={"friction": (1.0, 0.4)}), "low <= high"),
    ],
)
def test_bad_params_raise_value_error(bad, fragment):
    with pytest.raises(ValueError, match=fragment):
        make_params(bad)


def test_direct_construction_is_validated():
    with pytest.raises(ValueError, match="whole multiple"):
        EnvParams(ctrl_dt=0.01, sim_dt=0.003)


def test_envs_built_alike_share_compiled_programs(go2_env):
    # Static NumPy fields once made a second, equal env crash jit ("truth value of an array is
    # ambiguous"); now equal envs compare equal and reuse the program, different ones do not.
    from maroesl_jax.env.params import no_randomization

    traces = []

    @jax.jit
    def timestep(env):
        traces.append(1)
        return env.model.opt.timestep

    twin = go2.make_env(no_randomization(go2_env.params))
    assert float(timestep(go2_env)) == float(timestep(twin)) == pytest.approx(go2_env.params.sim_dt)
    assert len(traces) == 1
    other = go2.make_env(no_randomization(dataclasses.replace(go2_env.params, kp=go2_env.params.kp + 5.0)))
    timestep(other)
    assert len(traces) == 2


def test_importing_the_env_prints_no_notes_on_mujocos_optional_warp_backend():
    import subprocess
    import sys

    res = subprocess.run(
        [sys.executable, "-c", "import maroesl_jax.env.go2"],
        capture_output=True,
        text=True,
        env=dict(os.environ, JAX_PLATFORMS="cpu"),
        timeout=120,
    )
    assert res.returncode == 0, res.stderr[-2000:]
    assert "warp" not in res.stdout + res.stderr


def test_the_evaluation_env_draws_each_start_but_keeps_the_physics_nominal(go2_env):
    # With every randomization off, a deterministic policy runs one episode n times; the
    # evaluation env (nominal_dynamics) draws the starts and nothing else.
    from maroesl_jax.env.params import nominal_dynamics

    env = go2.make_env(nominal_dynamics(go2_env.params))
    keys = jax.random.split(jax.random.PRNGKey(3), 4)
    reset = jax.jit(jax.vmap(lambda k: go2.reset(env, k)))
    s = reset(keys)
    qpos, phase = np.asarray(s.data.qpos), np.asarray(s.gait_phase)
    assert np.ptp(qpos[:, 7:], axis=0).max() > 0.01 and np.ptp(phase) > 0.01  # four different starts
    nominal = jax.jit(jax.vmap(lambda k: go2.reset(go2_env, k)))(keys)
    for field in ("friction", "base_mass_offset", "com_offset", "link_mass_scale", "kp_scale", "latency"):
        np.testing.assert_array_equal(getattr(s.domain, field), getattr(nominal.domain, field), err_msg=field)
    assert go2.randomized_model(env, jax.tree.map(lambda x: x[0], s.domain)) is env.model
    assert not env.params.randomization.dynamics and env.params.obs_noise == go2_env.params.obs_noise
