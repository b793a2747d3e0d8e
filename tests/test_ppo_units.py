"""PPO building blocks: GAE, normalizer, distribution, loss, networks, dataset files."""

import math

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from maroesl_jax.env.reward_state import random_reward_state
from maroesl_jax.ppo import losses
from maroesl_jax.ppo.config import DatasetConfig, PPOConfig
from maroesl_jax.ppo.dataset import Dataset, concat_datasets, dataset_counts, load_dataset, save_dataset
from maroesl_jax.ppo.gae import compute_gae
from maroesl_jax.ppo.networks import (
    NetworkConfig,
    gaussian_entropy,
    gaussian_kl,
    gaussian_log_prob,
    init_actor_params,
    init_critic_params,
    make_actor,
    make_critic,
    make_policy,
    policy_action,
)
from maroesl_jax.ppo.normalizer import init_normalizer, normalize, update_normalizer
from maroesl_jax.ppo.train import stack_reward_fns


def naive_gae(r, v, nv, term, done, gamma, lam):
    T, B = r.shape
    adv = np.zeros((T, B))
    for b in range(B):
        nxt = 0.0
        for t in reversed(range(T)):
            delta = r[t, b] + gamma * (1 - term[t, b]) * nv[t, b] - v[t, b]
            nxt = delta + gamma * lam * (1 - done[t, b]) * nxt
            adv[t, b] = nxt
    return adv


def test_gae_matches_loop_with_terminations_and_truncations():
    rng = np.random.default_rng(0)
    T, B = 7, 5
    r, v, nv = (rng.normal(size=(T, B)) for _ in range(3))
    term = (rng.random((T, B)) < 0.15).astype(np.float32)
    trunc = ((rng.random((T, B)) < 0.15) & (term == 0)).astype(np.float32)
    done = np.maximum(term, trunc)
    adv, ret = compute_gae(*(jnp.asarray(x) for x in (r, v, nv, term, done)), 0.97, 0.9)
    np.testing.assert_allclose(adv, naive_gae(r, v, nv, term, done, 0.97, 0.9), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(ret, np.asarray(adv) + v, rtol=1e-6)


def test_gae_hand_derived_truncation_bootstraps_termination_does_not():
    # Two steps, gamma 0.5, lambda 1. Column 0: truncated at t=0 (bootstrap V(s')=4, recursion stops).
    # Column 1: terminated at t=0 (no bootstrap). Column 2: no end (t=0 chains into t=1).
    r = jnp.array([[1.0, 1.0, 1.0], [0.0, 0.0, 0.0]])
    v = jnp.zeros((2, 3))
    nv = jnp.array([[4.0, 4.0, 0.0], [2.0, 2.0, 2.0]])
    term = jnp.array([[0.0, 1.0, 0.0], [0.0, 0.0, 0.0]])
    done = jnp.array([[1.0, 1.0, 0.0], [0.0, 0.0, 0.0]])
    adv, _ = compute_gae(r, v, nv, term, done, 0.5, 1.0)
    # col 0: 1 + 0.5*4 = 3; col 1: 1; col 2: delta0 = 1 + 0 = 1, A1 = 0.5*2 = 1 -> A0 = 1 + 0.5*1 = 1.5
    np.testing.assert_allclose(adv[0], [3.0, 1.0, 1.5])
    np.testing.assert_allclose(adv[1], [1.0, 1.0, 1.0])


def test_normalizer_merges_batches_like_numpy():
    rng = np.random.default_rng(1)
    batches = [rng.normal(3.0, 2.0, size=(n, 4)).astype(np.float32) for n in (5, 17, 64)]
    st = init_normalizer(4)
    for b in batches:
        st = update_normalizer(st, jnp.asarray(b))
    allx = np.concatenate(batches)
    np.testing.assert_allclose(st.mean, allx.mean(0), rtol=1e-5)
    np.testing.assert_allclose(st.var, allx.var(0), rtol=1e-4)
    assert float(st.count) == allx.shape[0]
    z = normalize(st, jnp.asarray(allx))
    np.testing.assert_allclose(np.asarray(z).mean(0), 0.0, atol=1e-4)
    frozen = update_normalizer(st, jnp.ones((3, 4)) * 100.0, max_count=10.0)
    np.testing.assert_array_equal(frozen.mean, st.mean)
    assert float(normalize(st, jnp.full((4,), 1e6)).max()) == 10.0  # clipped


def test_gaussian_formulas():
    mean, log_std = jnp.array([0.3, -1.0]), jnp.array([0.1, -0.5])
    x = jnp.array([0.0, -0.7])
    ref = jax.scipy.stats.norm.logpdf(x, mean, jnp.exp(log_std)).sum()
    np.testing.assert_allclose(gaussian_log_prob(mean, log_std, x), ref, rtol=1e-6)
    ref_h = (0.5 * jnp.log(2 * jnp.pi * jnp.e * jnp.exp(2 * log_std))).sum()
    np.testing.assert_allclose(gaussian_entropy(log_std), ref_h, rtol=1e-6)
    assert abs(float(gaussian_kl(mean, log_std, mean, log_std))) < 1e-7
    # KL(N(0,1) || N(1,1)) = 0.5 per dim
    np.testing.assert_allclose(
        gaussian_kl(jnp.zeros(3), jnp.zeros(3), jnp.ones(3), jnp.zeros(3)), 1.5, rtol=1e-6
    )


def test_actor_layout_and_policy_action():
    net = NetworkConfig(actor_hidden=(16, 8), critic_hidden=(8,), init_std=0.5)
    params = init_actor_params(net, jax.random.PRNGKey(0), 5, 3)
    shapes = jax.tree.map(lambda x: x.shape, params)["params"]
    assert shapes == {
        "hidden_0": {"kernel": (5, 16), "bias": (16,)},
        "hidden_1": {"kernel": (16, 8), "bias": (8,)},
        "mean": {"kernel": (8, 3), "bias": (3,)},
        "log_std": (3,),
    }
    np.testing.assert_allclose(params["params"]["log_std"], math.log(0.5), rtol=1e-6)
    pol = make_policy(net, jax.random.PRNGKey(0), 5, 3)
    obs = jax.random.normal(jax.random.PRNGKey(1), (4, 5))
    mean = policy_action(pol, obs)
    direct, _ = make_actor(net, 3).apply(pol.actor_params, normalize(pol.obs_norm, obs))
    np.testing.assert_allclose(mean, direct, rtol=1e-6)
    sample = policy_action(pol, obs, jax.random.PRNGKey(2), deterministic=False)
    assert sample.shape == (4, 3) and not np.allclose(sample, mean)
    with pytest.raises(ValueError, match="PRNG key"):
        policy_action(pol, obs, deterministic=False)
    with pytest.raises(ValueError, match="activation"):
        NetworkConfig(activation="gelu6")


def test_loss_at_rollout_params_has_unit_ratio_and_zero_kl():
    net = NetworkConfig(actor_hidden=(8,), critic_hidden=(8,))
    actor = make_actor(net, 2)
    critic = make_critic(net)
    params = {
        "actor": init_actor_params(net, jax.random.PRNGKey(0), 3, 2),
        "critic": init_critic_params(net, jax.random.PRNGKey(1), 4),
    }
    k = jax.random.split(jax.random.PRNGKey(2), 4)
    obs, priv = jax.random.normal(k[0], (32, 3)), jax.random.normal(k[1], (32, 4))
    mean, log_std = actor.apply(params["actor"], obs)
    action = mean + jnp.exp(log_std) * jax.random.normal(k[2], mean.shape)
    value = critic.apply(params["critic"], priv)
    adv = jax.random.normal(k[3], (32,))
    batch = losses.PPOBatch(
        obs=obs,
        privileged_obs=priv,
        action=action,
        old_log_prob=gaussian_log_prob(mean, log_std, action),
        old_mean=mean,
        old_value=value,
        advantage=adv,
        target=value + 1.0,
        anchor_mean=mean,
    )
    cfg = PPOConfig.tiny(anchor="kl", anchor_coef=1.0)
    loss = jax.jit(lambda p, w: losses.ppo_loss(p, batch, actor, critic, cfg, log_std, log_std, w))
    total, aux = loss(params, jnp.asarray(1.0))
    assert abs(float(aux["kl"])) < 1e-6 and float(aux["clip_frac"]) == 0.0
    assert abs(float(aux["policy_loss"])) < 1e-5  # -mean(normalized advantage)
    np.testing.assert_allclose(
        aux["value_loss"], 0.5, rtol=1e-5
    )  # target = value + 1, no clipping at 0 change
    assert abs(float(aux["anchor_loss"])) < 1e-6
    # With the actor switched off (value warm-up) the actor gradient is exactly zero.
    g = jax.jit(jax.grad(lambda p: loss(p, jnp.asarray(0.0))[0]))(params)
    assert all(float(jnp.abs(x).max()) == 0.0 for x in jax.tree.leaves(g["actor"]))
    assert any(float(jnp.abs(x).max()) > 0.0 for x in jax.tree.leaves(g["critic"]))


def test_config_validation_messages():
    with pytest.raises(ValueError, match="divisible"):
        PPOConfig.tiny(num_envs=3, unroll_length=3, num_minibatches=2)
    with pytest.raises(ValueError, match="multiple of chunk_iters"):
        PPOConfig.tiny(num_iterations=5, chunk_iters=2)
    with pytest.raises(ValueError, match="lr_schedule"):
        PPOConfig.tiny(lr_schedule="cosine")
    with pytest.raises(ValueError, match="dataset.every"):
        PPOConfig.tiny(chunk_iters=4, num_iterations=4, dataset=DatasetConfig(collect=True, every=3))
    cfg = PPOConfig()
    assert (cfg.num_envs, cfg.gamma, cfg.gae_lambda, cfg.entropy_coef, cfg.learning_rate) == (
        4096,
        0.99,
        0.95,
        0.01,
        1e-3,
    )
    assert cfg.network.actor_hidden == (512, 256, 128) and cfg.network.activation == "elu"


def test_stack_reward_fns_pads_components_and_switches():
    def a(s):
        return s.base_height, {"h": s.base_height}

    def b(s):
        return 2.0 * s.base_lin_vel[..., 0], {"v": s.base_lin_vel[..., 0], "h": 0.0 * s.base_height}

    f, names = stack_reward_fns([a, b])
    assert names == ("h", "v")
    f = jax.jit(f)
    s = random_reward_state(jax.random.PRNGKey(0), 6)
    t0, c0 = f(jnp.int32(0), s)
    t1, c1 = f(jnp.int32(1), s)
    np.testing.assert_allclose(t0, s.base_height)
    np.testing.assert_allclose(t1, 2.0 * s.base_lin_vel[:, 0])
    np.testing.assert_array_equal(c0["v"], 0.0)
    tv, cv = jax.vmap(f, in_axes=(0, None))(jnp.arange(2), s)
    chex.assert_shape([tv, *cv.values()], (2, 6))
    np.testing.assert_allclose(tv[1], t1)


def _fake_dataset(n, cid, seed=0):
    rng = np.random.default_rng(seed)
    rs = jax.tree.map(np.asarray, random_reward_state(jax.random.PRNGKey(seed), n))
    f = lambda *shape: rng.normal(size=(n, *shape)).astype(np.float32)  # noqa: E731
    flags = (rng.random(n) < 0.2).astype(np.float32)
    return Dataset(
        obs=f(5),
        privileged_obs=f(7),
        action=f(3),
        next_obs=f(5),
        next_privileged_obs=f(7),
        reward=rng.normal(size=n).astype(np.float32),
        done=flags,
        terminated=flags,
        truncated=np.zeros(n, np.float32),
        reward_state=rs,
        candidate_id=np.full(n, cid, np.int32),
        iteration=np.arange(n, dtype=np.int32),
        source_id=np.zeros(n, np.int32),
    )


def test_dataset_concat_save_load_roundtrip(tmp_path):
    a, b = _fake_dataset(6, 0, 0), _fake_dataset(4, 1, 1)
    ab = concat_datasets([a, b], tag_sources=True)
    assert len(ab) == 10 and list(ab.source_id) == [0] * 6 + [1] * 4
    assert dataset_counts(ab)["per_candidate"] == {0: 6, 1: 4}
    path = save_dataset(str(tmp_path / "d"), ab, metadata={"env": {"ctrl_dt": 0.02}, "gait": "trot"})
    back, meta = load_dataset(path)
    for x, y in zip(jax.tree.leaves(ab), jax.tree.leaves(back)):
        np.testing.assert_array_equal(x, y)
    assert meta["counts"]["transitions"] == 10 and meta["user"]["gait"] == "trot"
    assert meta["versions"]["jax"] == jax.__version__ and meta["obs_size"] == 5
    assert len(ab.for_candidate(1)) == 4
    with pytest.raises(ValueError, match="different obs"):
        concat_datasets([a, a.replace(obs=np.zeros((6, 9), np.float32))])


def test_load_dataset_says_which_rows_or_widths_disagree(tmp_path):
    a = _fake_dataset(6, 0)
    short = save_dataset(str(tmp_path / "short"), a.replace(reward=a.reward[:5]))
    with pytest.raises(ValueError, match=r"every array must have 5 rows.*'obs'"):
        load_dataset(short)
    path = save_dataset(str(tmp_path / "wide"), a)
    with np.load(path) as z:
        arrays = dict(z)
    arrays["next_obs"] = np.zeros((6, 4), np.float32)
    np.savez(path, **arrays)
    with pytest.raises(
        ValueError, match=r"obs and next_obs must be \[6, 5\] as the file's metadata obs_size says"
    ):
        load_dataset(path)


def test_stack_reward_fns_rejects_outputs_of_another_shape():
    def per_foot(s):  # forgot to reduce the feet axis
        return s.base_height, {"clearance": s.foot_height}

    f, _ = stack_reward_fns([per_foot])
    s = random_reward_state(jax.random.PRNGKey(0), 6)
    with pytest.raises(
        ValueError, match=r"'per_foot': its component 'clearance' must have the batch shape \(6,\)"
    ):
        jax.jit(f)(0, s)


def test_stack_reward_fns_uses_compiled_rewards():
    from maroesl_jax.gait import GaitSpec
    from maroesl_jax.rewards import compile_reward, reward_source

    trot = compile_reward(reward_source(GaitSpec.for_gait("trot")), isolate=False)
    fns = [trot, trot]  # one compile (cached); the compiled-reward path is what is tested
    f, names = stack_reward_fns(fns)
    assert names == fns[0].component_names
    s = random_reward_state(jax.random.PRNGKey(0), 5)
    total, comps = jax.jit(f)(jnp.int32(1), s)
    np.testing.assert_allclose(total, fns[1](s)[0], rtol=1e-6)
    assert set(comps) == set(names)


def test_progress_line_gives_time_left_once_compiled():
    import io

    from maroesl_jax.ppo.logging import Progress

    metrics = dict(episode_return=np.ones((2, 3)), step_reward=np.ones((2, 3)), falls=np.zeros((2, 3)))
    p = Progress(100, stream=io.StringIO())
    # 50 of 100 iterations at 100 steps each, 100 steps/s: 50 iterations x 1 s left.
    assert "| ETA 50 s |" in p.update(50, 5000, 100.0, metrics)
    assert "| ETA 1.5 min |" in p.update(10, 1000, 100.0, metrics)  # 90 iterations left
    assert "ETA" not in p.update(10, 1000, 60.0, metrics, note="incl. compile")
    assert "ETA" not in p.update(100, 10000, 100.0, metrics)
