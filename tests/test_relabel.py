"""K candidates in one call: stack_rewards (PPO) and relabel (datasets), against online rewards."""

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from maroesl_jax.env.reward_state import random_reward_state
from maroesl_jax.gait import GaitSpec
from maroesl_jax.rewards.compiler import compile_reward
from maroesl_jax.rewards.relabel import choose_chunk_size, input_bytes_read, relabel, stack_rewards
from maroesl_jax.rewards.templates import DEFAULT_WEIGHTS, reward_source

SMALL = [
    "def compute_reward(s):\n    h = -jnp.square(s.base_height - 0.3)\n    return h, {'height': h}\n",
    "def compute_reward(s):\n    v = exp_kernel(jnp.square(s.command[:, 0] - s.base_lin_vel[:, 0]), 0.25)\n"
    "    r = -0.01 * jnp.sum(jnp.square(s.action - s.last_action), axis=-1)\n"
    "    return v + r, {'vel': v, 'rate': r}\n",
    "def compute_reward(s):\n    c = jnp.mean(s.foot_contact.astype(jnp.float32), axis=-1)\n"
    "    return 2.0 * c, {'height': c}\n",
]


@pytest.fixture(scope="module")
def small_fns():
    return [compile_reward(src) for src in SMALL]


@pytest.fixture(scope="module")
def dataset():
    return random_reward_state(jax.random.PRNGKey(0), 1000)


def test_stack_rewards_unions_components_and_pads_with_zeros(small_fns, dataset):
    stacked = stack_rewards(small_fns)
    assert stacked.component_names == ("height", "rate", "vel")
    np.testing.assert_array_equal(stacked.component_mask(), [[1, 0, 0], [0, 1, 1], [1, 0, 0]])
    s = jax.tree.map(lambda x: x[:8], dataset)
    for k, fn in enumerate(small_fns):
        total, comps = jax.jit(stacked)(k, s)
        ref_total, ref_comps = fn(s)
        np.testing.assert_allclose(total, ref_total, rtol=1e-6)
        for name in stacked.component_names:
            expected = ref_comps[name] if name in ref_comps else np.zeros(8)
            np.testing.assert_allclose(comps[name], expected, rtol=1e-6)


def test_stacked_reward_vmaps_over_a_candidate_axis(small_fns, dataset):
    stacked = stack_rewards(small_fns)
    members = jnp.array([2, 0, 1, 1])
    s = jax.tree.map(lambda x: x[:20].reshape((4, 5, *x.shape[1:])), dataset)  # [members, envs]
    total, comps = jax.jit(jax.vmap(stacked))(members, s)
    chex.assert_shape([total, *comps.values()], (4, 5))
    for m, k in enumerate(np.asarray(members)):
        member = jax.tree.map(lambda x: x[m], s)
        np.testing.assert_allclose(total[m], small_fns[k](member)[0], rtol=1e-6)


def test_relabel_names_a_field_whose_leading_shape_differs(small_fns, dataset):
    uneven = dataset.replace(base_lin_vel=dataset.base_lin_vel[:999])
    with pytest.raises(ValueError, match=r"leading shape \(1000,\) of base_height.*'base_lin_vel'"):
        relabel(uneven, small_fns)


def test_relabel_k_candidates_in_one_call_matches_each_candidate(small_fns, dataset):
    out = relabel(dataset, small_fns)
    chex.assert_shape([out.totals, *out.components.values()], (3, 1000))
    assert set(out.components) == {"height", "rate", "vel"}
    for k, fn in enumerate(small_fns):
        total, comps = fn(dataset)
        np.testing.assert_allclose(out.totals[k], total, rtol=1e-5, atol=1e-7)
        for name, value in comps.items():
            np.testing.assert_allclose(out.components[name][k], value, rtol=1e-5, atol=1e-7)
    np.testing.assert_array_equal(out.components["vel"][0], 0.0)  # candidate 0 has no 'vel'


def test_chunked_relabel_equals_unchunked_including_the_tail(small_fns, dataset):
    whole = relabel(dataset, small_fns)
    chunked = relabel(dataset, small_fns, chunk_size=300)  # 3 chunks and a tail of 100
    chex.assert_trees_all_close(chunked, whole, rtol=1e-6, atol=1e-7)
    totals_only = relabel(dataset, small_fns, with_components=False, chunk_size=256)
    assert totals_only.components == {}
    np.testing.assert_allclose(totals_only.totals, whole.totals, rtol=1e-6, atol=1e-7)


def test_chunk_size_follows_the_memory_budget(small_fns):
    stacked = stack_rewards(small_fns)
    assert choose_chunk_size(stacked, 10_000) == 10_000  # fits: no chunking
    chunk = choose_chunk_size(stacked, 10_000_000, max_temp_bytes=2**20)
    assert 1024 <= chunk < 10_000_000 and chunk & (chunk - 1) == 0
    read = input_bytes_read(stacked, 10)
    # height, command, base_lin_vel, action, last_action, foot_contact
    assert read == 10 * (4 + 12 + 12 + 48 + 48 + 4)


def test_relabel_of_a_scanned_rollout_reproduces_the_online_rewards(small_fns):
    """A lax.scan 'rollout' whose states evolve step to step, rewards computed online inside the
    scan, then relabeled all at once from the stored [T, E] states (no physics needed)."""
    fns = small_fns
    t_steps, n_envs = 40, 6
    start = random_reward_state(jax.random.PRNGKey(1), n_envs)

    def step(s, key):
        k1, k2 = jax.random.split(key)
        action = jax.random.uniform(k1, s.action.shape, minval=-1, maxval=1)
        nxt = s.replace(
            last_action=s.action,
            action=action,
            gait_phase=jnp.mod(s.gait_phase + s.gait_hz * s.dt, 1.0),
            base_lin_vel=s.base_lin_vel + 0.1 * jax.random.normal(k2, s.base_lin_vel.shape),
            last_contact=s.foot_contact,
            foot_contact=jnp.roll(s.foot_contact, 1, axis=-1),
        )
        online = jnp.stack([fn(nxt)[0] for fn in fns])
        return nxt, (nxt, online)

    _, (stored, online) = jax.jit(
        lambda s: jax.lax.scan(step, s, jax.random.split(jax.random.PRNGKey(2), t_steps))
    )(start)
    out = relabel(stored, fns)
    assert out.totals.shape == (3, t_steps, n_envs)
    np.testing.assert_allclose(out.totals, jnp.moveaxis(online, 1, 0), rtol=1e-5, atol=1e-6)


@pytest.mark.slow
def test_relabel_reproduces_online_rewards_of_a_go2_rollout(go2_env):
    """The real MJX env: rewards of several templates computed inside the jitted rollout (per step)
    equal the rewards relabeled afterwards from the stored RewardStates."""
    from maroesl_jax.env import go2

    specs = [GaitSpec.for_gait("trot"), GaitSpec.for_gait("bound"), GaitSpec.for_gait("walk")]
    weights = [
        DEFAULT_WEIGHTS,
        DEFAULT_WEIGHTS.replace(clip_at_zero=True),
        DEFAULT_WEIGHTS.replace(feet_clearance=-40.0),
    ]
    fns = [compile_reward(reward_source(s, w)) for s, w in zip(specs, weights)]
    stacked = stack_rewards(fns)
    n_envs, t_steps = 4, 50
    task = go2.task_from_gait(specs[0])

    def rollout(key):
        k_reset, k_act = jax.random.split(key)
        state = jax.vmap(lambda k: go2.reset(go2_env, k, task))(jax.random.split(k_reset, n_envs))

        def body(state, k):
            action = 0.5 * jax.random.normal(k, (n_envs, 12))
            state = jax.vmap(lambda st, a: go2.step(go2_env, st, a))(state, action)
            online_total, online_comps = stacked.all(state.reward_state)  # [K, E]
            return state, (state.reward_state, online_total, online_comps)

        _, out = jax.lax.scan(body, state, jax.random.split(k_act, t_steps))
        return out

    stored, online_total, online_comps = jax.jit(rollout)(jax.random.PRNGKey(0))
    assert np.all(np.isfinite(np.asarray(online_total)))
    assert np.asarray(stored.foot_contact).any() and not np.asarray(stored.foot_contact).all()  # feet move
    out = relabel(stored, fns)  # [K, T, E]
    np.testing.assert_allclose(out.totals, jnp.moveaxis(online_total, 1, 0), rtol=1e-5, atol=1e-6)
    for name in stacked.component_names:
        np.testing.assert_allclose(
            out.components[name], jnp.moveaxis(online_comps[name], 1, 0), rtol=1e-5, atol=1e-6
        )
