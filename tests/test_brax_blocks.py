"""Our PPO blocks next to brax's (brax.training 0.14.2) on the same inputs, vmapped over a K axis
and jitted: where they agree, and the differences that keep brax's block out of maroesl_jax
(docs/architecture.md, "Brax and chex: where they are used and where not", gives the numbers).
brax is a dev dependency: the package never imports it."""

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

pytest.importorskip("brax.training")
from brax.training import distribution as brax_distribution  # noqa: E402
from brax.training import networks as brax_networks  # noqa: E402
from brax.training.acme import running_statistics as rs  # noqa: E402
from brax.training.agents.ppo import losses as brax_losses  # noqa: E402
from flax import linen as nn  # noqa: E402

from maroesl_jax.ppo.gae import compute_gae  # noqa: E402
from maroesl_jax.ppo.networks import (
    NetworkConfig,
    gaussian_entropy,
    gaussian_kl,
    gaussian_log_prob,  # noqa: E402
    init_actor_params,
    init_critic_params,
    make_actor,
    make_critic,
)
from maroesl_jax.ppo.normalizer import init_normalizer, normalize, update_normalizer  # noqa: E402

K = 3
EPS = 1e-4  # normalize's default eps


def _stack(fn, *args):
    """fn vmapped over a leading K axis of every argument, and jitted."""
    return jax.jit(jax.vmap(fn))(*args)


# --- running statistics -------------------------------------------------------------------------


def _obs_batches(key, n_batches=4):
    """[n_batches, K, 256, 6] observations: centred features and offset ones (|mean| >> std)."""
    mean = jnp.array([0.0, 0.0, 5.0, -0.99, 0.27, 2.0])
    std = jnp.array([1.0, 3.0, 0.1, 0.01, 0.005, 0.5])
    x = jax.random.normal(key, (n_batches, K, 256, 6))
    return (x * std + mean).astype(jnp.float32)


def test_normalize_equals_brax_normalize_bit_for_bit_under_vmap():
    batches = _obs_batches(jax.random.PRNGKey(0))
    ours = jax.vmap(lambda _: init_normalizer(6))(jnp.arange(K))
    for b in batches:
        ours = _stack(update_normalizer, ours, b)
    x = batches[0] * 30.0  # far outside the statistics, so the clip matters too
    got = _stack(lambda s, x: normalize(s, x, clip=10.0), ours, x)
    want = _stack(
        lambda s, x: rs.normalize(
            x, rs.NestedMeanStd(mean=s.mean, std=jnp.sqrt(s.var + EPS)), max_abs_value=10.0
        ),
        ours,
        x,
    )
    chex.assert_shape(got, (K, 256, 6))
    chex.assert_trees_all_equal(got, want)


def test_brax_welford_loses_precision_on_offset_features_where_ours_does_not():
    """The reason update_normalizer stays ours: brax's first update sums (x - 0) * (x - mean), which
    cancels for features whose mean is far from 0 relative to their spread (gravity, base height)."""
    b = _obs_batches(jax.random.PRNGKey(1), n_batches=1)[0]
    truth = np.asarray(b, np.float64).var(axis=1)
    ours = _stack(update_normalizer, jax.vmap(lambda _: init_normalizer(6))(jnp.arange(K)), b)
    brax = _stack(rs.update, jax.vmap(lambda _: rs.init_state(jnp.zeros(6), std_eps=0.0))(jnp.arange(K)), b)
    brax_var = np.asarray(brax.summed_variance) / 256.0
    ours_err = np.abs(np.asarray(ours.var) - truth) / truth
    brax_err = np.abs(brax_var - truth) / truth
    assert ours_err.max() < 1e-6
    assert brax_err[:, :2].max() < 1e-6  # centred features: both at float rounding
    assert brax_err[:, 2:].max() > 1e-4  # offset features: brax is off by 1e-4 .. 1e-3 relative


def test_brax_running_statistics_semantics_that_differ_from_ours():
    # An empty normalizer: ours divides by sqrt(1 + eps), brax's by 1.
    assert float(rs.init_state(jnp.zeros(1), std_eps=EPS).std[0]) == 1.0
    assert float(jnp.sqrt(init_normalizer(1).var + EPS)[0]) != 1.0
    # brax's until_count is ignored in its (default) Welford mode; our max_count freezes the statistics.
    ones, fives = jnp.ones((10, 2)), 5.0 * jnp.ones((10, 2))
    brax = rs.update(rs.update(rs.init_state(jnp.zeros(2)), ones), fives, until_count=5)
    ours = update_normalizer(update_normalizer(init_normalizer(2), ones), fives, max_count=5)
    np.testing.assert_allclose(brax.mean, 3.0)
    np.testing.assert_allclose(ours.mean, 1.0)


# --- GAE ----------------------------------------------------------------------------------------


def _rollout(key, p_term, p_trunc, t=16, b=32):
    ks = jax.random.split(key, 5)
    r = jax.random.normal(ks[0], (K, t, b))
    v = jax.random.normal(ks[1], (K, t, b))
    boot = jax.random.normal(ks[2], (K, b))
    term = (jax.random.uniform(ks[3], (K, t, b)) < p_term).astype(jnp.float32)
    trunc = (jax.random.uniform(ks[4], (K, t, b)) < p_trunc).astype(jnp.float32) * (1.0 - term)
    # Without resets in between, the successor of step t is step t+1 (and the bootstrap at the end).
    nv = jnp.concatenate([v[:, 1:], boot[:, None]], axis=1)
    return r, v, nv, boot, term, trunc


@pytest.mark.parametrize("lam", [1.0, 0.95])
def test_gae_targets_equal_brax_without_truncation_advantages_only_at_lambda_1(lam):
    r, v, nv, boot, term, trunc = _rollout(jax.random.PRNGKey(2), p_term=0.05, p_trunc=0.0)
    adv, target = _stack(lambda *a: compute_gae(*a, 0.97, lam), r, v, nv, term, term)
    vs, brax_adv = _stack(
        lambda tr, te, r, v, b: brax_losses.compute_gae(tr, te, r, v, b, lam, 0.97), trunc, term, r, v, boot
    )
    chex.assert_shape([adv, target, vs, brax_adv], (K, 16, 32))
    chex.assert_trees_all_equal(target, vs)
    if lam == 1.0:
        chex.assert_trees_all_close(adv, brax_adv, atol=1e-5)
    else:  # brax's advantage is r + gamma * v_lambda(t+1) - V(t), not GAE's delta + gamma * lam * A(t+1)
        assert float(jnp.max(jnp.abs(adv - brax_adv))) > 1e-2


def test_gae_truncation_semantics_differ_from_brax():
    """We bootstrap a truncated step from its real successor; brax zeroes its advantage and target."""
    r, v, nv, boot, term, trunc = _rollout(jax.random.PRNGKey(3), p_term=0.05, p_trunc=0.05)
    done = jnp.maximum(term, trunc)
    adv, _ = _stack(lambda *a: compute_gae(*a, 0.97, 0.95), r, v, nv, term, done)
    _, brax_adv = _stack(
        lambda tr, te, r, v, b: brax_losses.compute_gae(tr, te, r, v, b, 0.95, 0.97), trunc, term, r, v, boot
    )
    truncated = trunc > 0
    assert bool(jnp.all(brax_adv[truncated] == 0.0))
    assert float(jnp.max(jnp.abs(adv[truncated]))) > 0.1


# --- action distribution ------------------------------------------------------------------------


def _gaussian(key, a=12, b=64):
    ks = jax.random.split(key, 3)
    mean = jax.random.normal(ks[0], (K, b, a))
    log_std = 0.5 * jax.random.normal(ks[1], (K, a)) - 0.5
    x = mean + jnp.exp(log_std)[:, None] * jax.random.normal(ks[2], (K, b, a))
    return mean, log_std, x


def test_gaussian_log_prob_entropy_and_sample_match_brax_normal_distribution():
    mean, log_std, x = _gaussian(jax.random.PRNGKey(4))
    dist = brax_distribution.NormalDistribution(12)
    ours = _stack(gaussian_log_prob, mean, log_std, x)
    brax = _stack(lambda m, ls, x: dist.log_prob((m, jnp.exp(ls)), x), mean, log_std, x)
    chex.assert_trees_all_close(ours, brax, rtol=1e-6, atol=1e-5)  # float rounding: log(exp(s)) vs s
    brax_entropy = jax.vmap(
        lambda m, ls: brax_distribution._NormalDistribution(m, jnp.exp(ls)).entropy().sum(-1)
    )
    ours_entropy = jnp.broadcast_to(jax.vmap(gaussian_entropy)(log_std)[:, None], (K, 64))
    chex.assert_trees_all_close(ours_entropy, brax_entropy(mean, log_std), rtol=1e-6)
    key = jax.random.PRNGKey(5)
    brax_sample = dist.sample_no_postprocessing((mean[0], jnp.exp(log_std[0])), key)
    ours_sample = mean[0] + jnp.exp(log_std[0]) * jax.random.normal(key, mean[0].shape)
    chex.assert_trees_all_equal(ours_sample, brax_sample)


def test_brax_kl_and_tanh_normal_differ_from_ours():
    mean, log_std, x = _gaussian(jax.random.PRNGKey(6))
    p = brax_distribution._NormalDistribution(mean[0], jnp.exp(log_std[0]))
    # brax adds 1e-5 inside the log: KL(p || p) = 12 * 1e-5 instead of 0 (our anchor and adaptive lr read it).
    assert float(p.kl_divergence(p).mean()) > 1e-4
    assert float(gaussian_kl(mean[0], log_std[0], mean[0], log_std[0]).max()) == 0.0
    # The tanh-normal reads the actor's output as [mean, raw scale], std = softplus(raw) + 0.001,
    # and squashes actions into (-1, 1): other log-probs and other actions on the same numbers.
    tanh = brax_distribution.NormalTanhDistribution(12)
    params = jnp.concatenate([mean, jnp.broadcast_to(log_std[:, None], mean.shape)], axis=-1)
    brax_lp = _stack(lambda p, x: tanh.log_prob(p, x), params, x)
    assert float(jnp.max(jnp.abs(brax_lp - _stack(gaussian_log_prob, mean, log_std, x)))) > 1.0
    assert float(jnp.max(jnp.abs(tanh.mode(params)))) < 1.0 < float(jnp.max(jnp.abs(mean)))


# --- networks -----------------------------------------------------------------------------------

NET = NetworkConfig(actor_hidden=(32, 16), critic_hidden=(32, 16), activation="elu")


def test_networks_agree_with_brax_on_the_same_weights_but_not_on_layout_or_init():
    key = jax.random.PRNGKey(7)
    obs = jax.random.normal(key, (K, 8, 10))
    actor_p = jax.vmap(lambda k: init_actor_params(NET, k, 10, 4))(jax.random.split(key, K))
    critic_p = jax.vmap(lambda k: init_critic_params(NET, k, 10))(jax.random.split(key, K))
    lecun_normal = nn.initializers.lecun_normal()  # flax Dense's default, which ours use
    policy = brax_networks.make_policy_network(
        4,
        10,
        hidden_layer_sizes=NET.actor_hidden,
        activation=nn.elu,
        kernel_init=lecun_normal,
        distribution_type="normal",
        noise_std_type="log",
        mean_kernel_init=nn.initializers.variance_scaling(0.01, "fan_in", "uniform"),
    )
    value = brax_networks.make_value_network(
        10, hidden_layer_sizes=NET.critic_hidden, activation=nn.elu, kernel_init=lecun_normal
    )

    def as_brax_policy(p):
        p = p["params"]
        return {
            "params": {
                "MLP_0": {"hidden_0": p["hidden_0"], "hidden_1": p["hidden_1"]},
                "Dense_0": p["mean"],
                "std_logparam": {"log_value": p["log_std"]},
            }
        }

    def as_brax_value(p):
        p = p["params"]
        return {"params": {"hidden_0": p["hidden_0"], "hidden_1": p["hidden_1"], "hidden_2": p["value"]}}

    mean, log_std = _stack(make_actor(NET, 4).apply, actor_p, obs)
    brax_mean, brax_std = _stack(lambda p, o: policy.apply(None, as_brax_policy(p), o), actor_p, obs)
    chex.assert_trees_all_equal(mean, brax_mean)
    chex.assert_trees_all_close(jnp.broadcast_to(jnp.exp(log_std)[:, None], mean.shape), brax_std)
    chex.assert_trees_all_equal(
        _stack(make_critic(NET).apply, critic_p, obs),
        _stack(lambda p, o: value.apply(None, as_brax_value(p), o), critic_p, obs),
    )
    # Layout: brax nests the policy trunk under MLP_0 and names the critic's last layer hidden_2, so
    # its params are not our checkpoints' and exports' tree; flax derives init keys from those
    # names, so the same key gives other initial weights.
    brax_init = policy.init(key)
    assert set(brax_init["params"]) == {"MLP_0", "Dense_0", "std_logparam"}
    ours_init = init_actor_params(NET, key, 10, 4)
    assert not np.allclose(
        brax_init["params"]["MLP_0"]["hidden_0"]["kernel"], ours_init["params"]["hidden_0"]["kernel"]
    )
    assert not np.allclose(
        value.init(key)["params"]["hidden_2"]["kernel"],
        init_critic_params(NET, key, 10)["params"]["value"]["kernel"],
    )
