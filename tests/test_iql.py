"""IQL units on synthetic data (no MJX): losses, update order, target, masks, reward
normalisation, vmapped-vs-separate equivalence, learning direction, NaN freeze, config errors."""

import logging
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from maroesl_jax import iql
from maroesl_jax.env.reward_state import random_reward_state
from maroesl_jax.iql.learner import Batch
from maroesl_jax.iql.losses import actor_loss, awr_weights, expectile_loss, expectile_weight, td_target
from maroesl_jax.ppo.dataset import Dataset
from maroesl_jax.ppo.networks import NetworkConfig, policy_action
from maroesl_jax.ppo.normalizer import init_normalizer

OBS, PRIV, ACT = 5, 7, 3


def synthetic_data(n: int, k: int, seed: int = 0, mask=None) -> iql.DeviceData:
    r = np.random.default_rng(seed)
    f = lambda *s: jnp.asarray(r.normal(size=s), jnp.float32)  # noqa: E731
    return iql.DeviceData(
        obs=f(n, OBS),
        privileged_obs=f(n, PRIV),
        action=f(n, ACT),
        next_privileged_obs=f(n, PRIV),
        mask=jnp.ones(n) if mask is None else jnp.asarray(mask, jnp.float32),
        rewards=f(k, n),
    )


def synthetic_dataset(n: int, seed: int = 0, terminated=None, truncated=None) -> Dataset:
    r = np.random.default_rng(seed)
    f = lambda *s: r.normal(size=s).astype(np.float32)  # noqa: E731
    zeros = np.zeros(n, np.float32)
    term = zeros if terminated is None else np.asarray(terminated, np.float32)
    trunc = zeros if truncated is None else np.asarray(truncated, np.float32)
    return Dataset(
        obs=3.0 + 2.0 * f(n, OBS),
        privileged_obs=f(n, PRIV),
        action=f(n, ACT),
        next_obs=f(n, OBS),
        next_privileged_obs=f(n, PRIV),
        reward=f(n),
        done=np.maximum(term, trunc),
        terminated=term,
        truncated=trunc,
        reward_state=jax.tree.map(np.asarray, random_reward_state(jax.random.PRNGKey(seed), n)),
        candidate_id=np.zeros(n, np.int32),
        iteration=np.zeros(n, np.int32),
        source_id=np.zeros(n, np.int32),
    )


# --- losses --------------------------------------------------------------------------------------


def test_expectile_loss_is_asymmetric():
    d = jnp.array([-2.0, -1.0, 0.0, 1.0, 2.0])
    np.testing.assert_allclose(expectile_loss(d, 0.7), [0.3 * 4, 0.3, 0.0, 0.7, 0.7 * 4], rtol=1e-6)
    np.testing.assert_allclose(expectile_loss(d, 0.5), 0.5 * d**2)  # 0.5: plain (half) squared error
    np.testing.assert_allclose(expectile_weight(d, 0.9), [0.1, 0.1, 0.1, 0.9, 0.9], rtol=1e-6)

    # Its minimiser over a constant is the expectile: for samples {0, 1}, tau * (1 - v) = (1 - tau) * v.
    x = jnp.array([0.0, 1.0, 0.0, 1.0])

    def fit(tau):
        loss = lambda v: jnp.mean(expectile_loss(x - v, tau))  # noqa: E731
        v = 0.5
        for _ in range(300):
            v = v - 0.5 * jax.grad(loss)(v)
        return float(v)

    assert fit(0.5) == pytest.approx(0.5, abs=1e-4)
    assert fit(0.7) == pytest.approx(0.7, abs=1e-4)
    assert fit(0.9) == pytest.approx(0.9, abs=1e-4)
    assert fit(0.3) == pytest.approx(0.3, abs=1e-4)


def test_awr_weights_are_clipped_and_constant():
    adv = jnp.array([-1.0, 0.0, 1.0, 10.0, 1e4])
    w = awr_weights(adv, beta=3.0, max_weight=100.0)
    np.testing.assert_allclose(w, [math.exp(-3), 1.0, math.exp(3), 100.0, 100.0], rtol=1e-5)
    assert np.all(np.isfinite(w))
    np.testing.assert_allclose(awr_weights(adv, beta=0.0, max_weight=100.0), 1.0)  # beta 0: behaviour cloning

    # The weights are constants: no gradient flows from the actor loss into the advantage.
    learner = iql.make_learner(iql.IQLConfig.tiny(), OBS, PRIV, ACT)
    params = learner.init_one(jax.random.PRNGKey(0)).actor
    obs, act = jnp.ones((5, OBS)), jnp.ones((5, ACT))
    g = jax.grad(
        lambda a: actor_loss(params, learner.nets.actor.apply, obs, act, awr_weights(a, 3.0, 100.0))[0]
    )(adv)
    np.testing.assert_array_equal(g, 0.0)


def test_td_target_bootstraps_on_truncation_not_on_termination():
    r, next_v = jnp.array([1.0, 1.0]), jnp.array([10.0, 10.0])
    # mask = 1 - terminated: row 0 fell (no bootstrap), row 1 was cut by the time limit (bootstrap).
    np.testing.assert_allclose(td_target(r, jnp.array([0.0, 1.0]), next_v, 0.99), [1.0, 1.0 + 9.9], rtol=1e-6)


def test_device_mask_comes_from_terminated_only():
    n = 6
    term, trunc = [0, 1, 0, 0, 1, 0], [0, 0, 1, 1, 0, 0]
    ds = synthetic_dataset(n, terminated=term, truncated=trunc)
    data, stats = iql.make_device_data(ds, np.zeros((1, n)), iql.IQLConfig.tiny(termination_penalty=0.0))
    np.testing.assert_array_equal(data.mask, 1.0 - np.asarray(term, np.float32))
    assert stats.terminals == 2 and stats.truncations == 2
    # Observations are normalised with the dataset's own statistics (PPO's normalize).
    np.testing.assert_allclose(stats.obs_norm.mean, ds.obs.mean(axis=0), rtol=1e-5)
    np.testing.assert_allclose(data.obs.mean(axis=0), 0.0, atol=1e-4)


# --- one update step: order and target ------------------------------------------------------------


def test_update_step_order_and_target():
    cfg = iql.IQLConfig.tiny(tau=0.1)
    learner = iql.make_learner(cfg, OBS, PRIV, ACT)
    state = learner.init_one(jax.random.PRNGKey(1))
    # A target that differs from Q, so the Polyak step is visible.
    state = state.replace(q_target=jax.tree.map(lambda x: x + 0.05, state.q))
    d = synthetic_data(16, 1, seed=3, mask=[1.0, 0.0] * 8)
    batch = Batch(
        obs=d.obs,
        privileged_obs=d.privileged_obs,
        action=d.action,
        reward=d.rewards[0],
        next_privileged_obs=d.next_privileged_obs,
        mask=d.mask,
    )
    new, m = jax.jit(learner.update_step)(state, batch)
    nets = learner.nets

    # Every network moved; the step counter advanced.
    for name in ("actor", "q", "v"):
        diff = jax.tree.map(
            lambda a, b: float(jnp.abs(a - b).max()), getattr(new, name), getattr(state, name)
        )
        assert max(jax.tree.leaves(diff)) > 0, name
    assert int(new.step) == 1

    # (1) before (2) and (3): the actor's advantage and the Q target use the UPDATED V.
    qt = jnp.minimum(*nets.q.apply(state.q_target, batch.privileged_obs, batch.action))
    adv_new = jnp.mean(qt - nets.v.apply(new.v, batch.privileged_obs))
    adv_old = jnp.mean(qt - nets.v.apply(state.v, batch.privileged_obs))
    assert float(m["advantage"]) == pytest.approx(float(adv_new), rel=1e-5, abs=1e-6)
    assert abs(float(adv_new - adv_old)) > 1e-4
    target_new = td_target(
        batch.reward, batch.mask, nets.v.apply(new.v, batch.next_privileged_obs), cfg.gamma
    )
    target_old = td_target(
        batch.reward, batch.mask, nets.v.apply(state.v, batch.next_privileged_obs), cfg.gamma
    )
    assert float(m["q_target"]) == pytest.approx(float(target_new.mean()), rel=1e-5, abs=1e-6)
    assert abs(float(target_new.mean() - target_old.mean())) > 1e-4
    # (2) and (3) read the pre-step Q: the value step's target is the old target network.
    assert float(m["v_loss"]) == pytest.approx(
        float(jnp.mean(expectile_loss(qt - nets.v.apply(state.v, batch.privileged_obs), cfg.expectile))),
        rel=1e-5,
    )

    # (4) Polyak: target <- (1 - tau) * target + tau * updated Q; it moves, but not onto Q.
    want = jax.tree.map(lambda t, q: (1 - cfg.tau) * t + cfg.tau * q, state.q_target, new.q)
    for a, b in zip(jax.tree.leaves(new.q_target), jax.tree.leaves(want)):
        np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-7)

    def max_diff(x, y):
        return max(float(jnp.abs(a - b).max()) for a, b in zip(jax.tree.leaves(x), jax.tree.leaves(y)))

    moved, off_q = max_diff(new.q_target, state.q_target), max_diff(new.q_target, new.q)
    assert moved > 0 and off_q > 0


# --- data ----------------------------------------------------------------------------------------


def test_rewards_are_normalised_per_candidate_without_offset():
    n = 400
    rng = np.random.default_rng(0)
    base = rng.normal(size=n).astype(np.float32)
    term = np.zeros(n, np.float32)
    term[::50] = 1.0
    rewards = np.stack([base, 10.0 * base, np.zeros(n, np.float32)])
    cfg = iql.IQLConfig.tiny(termination_penalty=0.0)
    norm, scales, summary = iql.prepare_rewards(rewards, term, cfg)
    np.testing.assert_allclose(norm[0], norm[1], rtol=1e-5, atol=1e-6)  # scale no longer matters
    assert scales[0] == pytest.approx(10.0 * scales[1], rel=1e-5)
    alive = term == 0
    p5, p95 = np.percentile(norm[0][alive], [5, 95])  # measured on non-terminal steps
    assert p95 - p5 == pytest.approx(1.0, rel=1e-5)
    assert np.all(norm[2] == 0.0) and scales[2] == 1.0 and "constant" in summary[2]["note"]  # zero stays zero
    # A non-zero constant is constant too (float32 rounding must not make it look sparse).
    for value, size in ((0.1, 2000), (0.7, 1000), (-0.2, 999)):
        for mode in ("step_spread", "std"):
            n_c, s_c, sum_c = iql.prepare_rewards(
                np.full((1, size), value, np.float32),
                np.zeros(size),
                iql.IQLConfig.tiny(termination_penalty=0.0, reward_norm=mode),
            )
            assert s_c[0] == 1.0 and "constant" in sum_c[0]["note"], (value, size, mode, s_c)
    # The termination penalty is applied before scaling; the scale is a pure factor.
    cfg2 = iql.IQLConfig.tiny(termination_penalty=2.0)
    norm2, scales2, _ = iql.prepare_rewards(rewards[:1], term, cfg2)
    np.testing.assert_allclose(norm2[0], scales2[0] * (base - 2.0 * term), rtol=1e-5, atol=1e-6)
    assert scales2[0] == pytest.approx(scales[0], rel=1e-6)  # falls do not change the scale
    # std mode and none mode
    no_penalty = dict(termination_penalty=0.0)
    n_std, _, _ = iql.prepare_rewards(rewards[:2], term, iql.IQLConfig.tiny(reward_norm="std", **no_penalty))
    assert np.std(n_std[0][alive]) == pytest.approx(1.0, rel=1e-4)
    n_none, s_none, _ = iql.prepare_rewards(
        rewards[:2], term, iql.IQLConfig.tiny(reward_norm="none", **no_penalty)
    )
    np.testing.assert_array_equal(n_none, rewards[:2])
    np.testing.assert_array_equal(s_none, 1.0)


def test_data_errors_are_clear():
    ds = synthetic_dataset(8)
    cfg = iql.IQLConfig.tiny()
    with pytest.raises(ValueError, match=r"\[K, N\] with N = 8"):
        iql.make_device_data(ds, np.zeros((2, 5)), cfg)
    bad = np.zeros((2, 8))
    bad[1, 3] = np.nan
    with pytest.raises(ValueError, match=r"reward rows \[1\]"):
        iql.make_device_data(ds, bad, cfg)
    with pytest.raises(ValueError, match="empty"):
        iql.make_device_data(ds.take(slice(0, 0)), np.zeros((1, 0)), cfg)
    nan_obs = ds.replace(obs=np.where(np.arange(8)[:, None] == 2, np.nan, ds.obs))
    with pytest.raises(ValueError, match="dataset.obs has 5 NaN"):
        iql.make_device_data(nan_obs, np.zeros((1, 8)), cfg)
    inf_action = ds.replace(action=np.where(np.arange(8)[:, None] == 4, np.inf, ds.action))
    with pytest.raises(ValueError, match=f"dataset.action has {ds.action.shape[1]} NaN/inf"):
        iql.make_device_data(inf_action, np.zeros((1, 8)), cfg)
    # Plain reward callables are relabeled one by one.
    r = iql.relabel_rewards(ds, [lambda s: (s.base_height, {}), lambda s: (2.0 * s.base_height, {})])
    assert r.shape == (2, 8)
    np.testing.assert_allclose(r[1], 2.0 * np.asarray(ds.reward_state.base_height), rtol=1e-6)


def test_config_validation():
    with pytest.raises(ValueError, match="not a multiple of chunk_steps"):
        iql.IQLConfig(num_steps=1000, chunk_steps=300)
    with pytest.raises(ValueError, match="expectile"):
        iql.IQLConfig.tiny(expectile=1.0)
    with pytest.raises(ValueError, match="reward_norm"):
        iql.IQLConfig.tiny(reward_norm="minmax")
    from maroesl_jax.ppo.config import PPOConfig

    iql.IQLConfig.tiny().check_ppo_compatible(PPOConfig.tiny())  # same tiny networks: fine
    with pytest.raises(ValueError, match="network"):
        iql.IQLConfig().check_ppo_compatible(PPOConfig.tiny())
    learner = iql.make_learner(iql.IQLConfig.tiny(), OBS, PRIV, ACT)
    with pytest.raises(ValueError, match=r"\[K, 2\]"):
        learner.init(jax.random.PRNGKey(0))


# --- K candidates in one program -------------------------------------------------------------------


@pytest.mark.parametrize("shared", [True, False])
def test_vmapped_k3_matches_three_separate_runs(shared):
    cfg = iql.IQLConfig.tiny(num_steps=40, chunk_steps=20, batch_size=16, shared_indices=shared)
    learner = iql.make_learner(cfg, OBS, PRIV, ACT)
    data = synthetic_data(64, 3, seed=5, mask=(np.arange(64) % 7 != 0))
    keys = jax.random.split(jax.random.PRNGKey(11), 3)
    key = jax.random.PRNGKey(12)
    together = iql.train(learner, data, key, states=learner.init(keys), progress=False)
    assert together.history["q_loss"].shape == (2, 3)
    for k in range(3):
        alone = iql.train(
            learner, data.select([k]), key, states=learner.init(keys[k : k + 1]), progress=False
        )
        got = iql.select_states(together.states, [k])
        for name in ("actor", "q", "q_target", "v"):
            for a, b in zip(
                jax.tree.leaves(getattr(got, name)), jax.tree.leaves(getattr(alone.states, name))
            ):
                np.testing.assert_allclose(a, b, rtol=2e-4, atol=2e-5, err_msg=f"candidate {k} {name}")
        np.testing.assert_allclose(together.history["q_loss"][:, k], alone.history["q_loss"][:, 0], rtol=2e-4)
    # Not vacuous: different rewards gave different learners.
    v0, v1 = (jax.tree.leaves(iql.select_states(together.states, [k]).v)[0] for k in (0, 1))
    assert float(jnp.abs(v0 - v1).max()) > 1e-3


def test_unrolled_loop_computes_the_same_steps():
    # scan_unroll only changes how the compiled loop is laid out, not the math.
    base = iql.IQLConfig.tiny(num_steps=20, chunk_steps=20, batch_size=16)
    data = synthetic_data(64, 2, seed=6)
    keys, key = jax.random.split(jax.random.PRNGKey(3), 2), jax.random.PRNGKey(4)
    runs = []
    for unroll in (1, 3, 50):  # 3 leaves a remainder of the 20 steps; 50 is clamped to the chunk
        learner = iql.make_learner(
            iql.IQLConfig.tiny(num_steps=20, chunk_steps=20, batch_size=16, scan_unroll=unroll),
            OBS,
            PRIV,
            ACT,
        )
        runs.append(iql.train(learner, data, key, states=learner.init(keys), progress=False).states)
    for other in runs[1:]:
        for a, b in zip(jax.tree.leaves(runs[0].actor), jax.tree.leaves(other.actor)):
            np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-6)
        assert int(other.step[0]) == base.num_steps
    with pytest.raises(ValueError, match="scan_unroll"):
        iql.IQLConfig.tiny(scan_unroll=0)


# --- learning direction and NaN handling (one compiled program) -----------------------------------

BANDIT_N = 4096


def bandit_data(nan_row: bool = False) -> iql.DeviceData:
    """One-step problems (every transition terminal): behaviour actions ~ N(0, 1), and candidate 0
    is rewarded for a = +0.8 * obs[0], candidate 1 for a = -0.8 * obs[0]."""
    r = np.random.default_rng(7)
    obs = r.normal(size=(BANDIT_N, OBS)).astype(np.float32)
    act = r.normal(size=(BANDIT_N, ACT)).astype(np.float32)
    target = 0.8 * obs[:, :1]
    rewards = np.stack([-np.sum((act - target) ** 2, -1), -np.sum((act + target) ** 2, -1)]).astype(
        np.float32
    )
    if nan_row:
        rewards[1, 100:] = np.nan
    priv = np.concatenate([obs, np.zeros((BANDIT_N, PRIV - OBS), np.float32)], axis=1)
    return iql.DeviceData(
        obs=jnp.asarray(obs),
        privileged_obs=jnp.asarray(priv),
        action=jnp.asarray(act),
        next_privileged_obs=jnp.asarray(priv),
        mask=jnp.zeros(BANDIT_N),
        rewards=jnp.asarray(rewards),
    )


@pytest.fixture(scope="module")
def bandit_learner():
    cfg = iql.IQLConfig.tiny(
        num_steps=1500,
        chunk_steps=500,
        batch_size=64,
        actor_lr=1e-3,
        q_lr=1e-3,
        value_lr=1e-3,
        network=NetworkConfig(actor_hidden=(32, 32), critic_hidden=(32, 32), init_std=0.5),
    )
    return iql.make_learner(cfg, OBS, PRIV, ACT)


def test_iql_follows_each_candidates_reward(bandit_learner):
    data = bandit_data()
    res = iql.train(bandit_learner, data, jax.random.PRNGKey(0), progress=False)
    assert res.stopped == [] and res.steps == 1500 and res.steps_per_s > 0
    obs = jax.random.normal(jax.random.PRNGKey(3), (256, OBS))
    target = 0.8 * obs[:, :1]
    stats = iql.DataStats(
        obs_norm=init_normalizer(OBS),
        privileged_norm=None,
        reward_scale=np.ones(2),
        reward_summary=[{}, {}],
        transitions=BANDIT_N,
        terminals=BANDIT_N,
        truncations=0,
        obs_clip=10.0,
    )
    base = float(jnp.mean(target**2))  # error of behaviour cloning's mean action (0)
    for k, sign in ((0, 1.0), (1, -1.0)):
        pol = bandit_learner.policy(res.states, stats, k)
        err = float(jnp.mean((policy_action(pol, obs) - sign * target) ** 2))
        # Ideal IQL on this data (true Q, true 0.7-expectile V, weights clipped at 100) reaches
        # about 0.3 * base; behaviour cloning stays at 1.0 * base; the wrong candidate's target 4 * base.
        assert err < 0.45 * base, (k, err, base)
        corr = np.corrcoef(np.asarray(policy_action(pol, obs)[:, 0]), sign * np.asarray(target[:, 0]))[0, 1]
        assert corr > 0.8, (k, corr)
    # Losses fell; V (the 0.7-expectile of Q over dataset actions) sits above the mean Q, and
    # above most of its targets; log-std stayed in bounds.
    assert res.history["q_loss"][-1].max() < res.history["q_loss"][0].min()
    assert np.all(res.history["v_mean"][-1] > res.history["q_mean"][-1] + 0.3)
    assert np.all(res.history["v_above_fraction"][-1] > 0.5)
    log_std = np.asarray(res.states.actor["params"]["log_std"])
    assert np.all(log_std >= -5.0) and np.all(log_std <= 2.0)


def test_nan_candidate_is_frozen_and_others_train(bandit_learner):
    data = bandit_data(nan_row=True)
    init = bandit_learner.init(jax.random.split(jax.random.PRNGKey(1), 2))
    init_v = np.asarray(jax.tree.leaves(init.v)[0])
    res = iql.train(bandit_learner, data, jax.random.PRNGKey(0), states=init, progress=False)
    assert res.stopped == [1]
    alive = np.asarray(res.states.alive)
    assert alive.tolist() == [True, False]
    assert all(np.all(np.isfinite(x)) for x in jax.tree.leaves(res.states.v))
    np.testing.assert_array_equal(
        np.asarray(jax.tree.leaves(res.states.v)[0])[1], init_v[1]
    )  # kept its start
    assert int(res.states.step[0]) == 1500 and int(res.states.step[1]) == 0


# --- padded datasets: one program for every dataset size ----------------------------------------


def test_a_padded_dataset_trains_as_the_unpadded_one_and_never_samples_its_padding():
    cfg = iql.IQLConfig.tiny(num_steps=40, chunk_steps=20, batch_size=16)
    learner = iql.make_learner(cfg, OBS, PRIV, ACT)
    data = synthetic_data(50, 2, seed=3)
    keys, key = jax.random.split(jax.random.PRNGKey(1), 2), jax.random.PRNGKey(2)
    plain = iql.train(learner, data, key, states=learner.init(keys), progress=False)
    padded = data.padded(80)
    assert padded.num_rows == 80 and padded.num_transitions == 50
    np.testing.assert_array_equal(padded.rewards[:, 50:], 0.0)
    got = iql.train(learner, padded, key, states=learner.init(keys), progress=False)
    for a, b in zip(jax.tree.leaves(plain.states.q), jax.tree.leaves(got.states.q)):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6)
    # Padding rows of huge rewards would move the critic if a minibatch ever drew one.
    poisoned = padded.replace(rewards=padded.rewards.at[:, 50:].set(1e6))
    bad = iql.train(learner, poisoned, key, states=learner.init(keys), progress=False)
    for a, b in zip(jax.tree.leaves(got.states.q), jax.tree.leaves(bad.states.q)):
        np.testing.assert_array_equal(a, b)
    with pytest.raises(ValueError, match="cannot pad"):
        data.padded(10)


def test_datasets_of_two_sizes_padded_alike_share_the_program_built_ahead(tmp_path, caplog):
    # pipeline.precompile builds IQL's programs before phase 1 has collected anything, and a phase 1
    # that stops at the bar collects a dataset of its own size: the padded copies of any size must
    # load those programs (a fresh persistent cache, so that a miss shows; the compiler logs each
    # program's hit or miss by name, and the small eager ops around them miss as they always do).
    from jax.experimental.compilation_cache import compilation_cache as cc

    # The default configuration donates the states to the chunk, as here.
    cfg = iql.IQLConfig.tiny(num_steps=40, chunk_steps=20, batch_size=16, donate_state=True)
    before = (jax.config.jax_compilation_cache_dir, jax.config.jax_persistent_cache_min_compile_time_secs)
    jax.config.update("jax_compilation_cache_dir", str(tmp_path / "cache"))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    cc.reset_cache()
    caplog.set_level(logging.DEBUG, logger="jax._src.compiler")

    def looked_up():
        found = [r.getMessage() for r in caplog.records if "compilation cache" in r.getMessage().lower()]
        caplog.clear()
        return [(m.split("'")[1], "MISS" in m) for m in found if " for '" in m]

    try:
        iql.make_learner(cfg, OBS, PRIV, ACT).precompile(96, 2)
        ahead = looked_up()
        runs = []
        for n in (40, 70):
            jax.clear_caches()  # as a later process would start: only the disk cache is shared
            ds = synthetic_dataset(n, seed=n)
            data, _ = iql.make_device_data(ds, np.ones((2, n), np.float32), cfg, rows=96)
            iql.train(iql.make_learner(cfg, OBS, PRIV, ACT), data, jax.random.PRNGKey(0), progress=False)
            runs.append(looked_up())
    finally:
        jax.config.update("jax_compilation_cache_dir", before[0])
        jax.config.update("jax_persistent_cache_min_compile_time_secs", before[1])
        cc.reset_cache()
    programs = {"jit_init_one", "jit_chunk"}
    assert {name for name, miss in ahead if miss} >= programs, ahead
    for run in runs:
        assert {name for name, miss in run if not miss} >= programs, run
        assert not {name for name, miss in run if miss} & programs, run
