"""PPO smoke test on the real Go2 MJX env (one compile, tiny batch): K = 2 candidates train,
stay finite, and the collected dataset relabels to its stored rewards."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from maroesl_jax import ppo

pytestmark = pytest.mark.slow


def upright_reward(s):
    up = -s.projected_gravity[..., 2]
    height = -jnp.abs(s.base_height - 0.3)
    return (up + height) * s.dt, {"upright": up * s.dt, "height": height * s.dt}


def forward_reward(s):
    v = s.base_lin_vel[..., 0]
    return v * s.dt, {"forward": v * s.dt}


def test_go2_population_smoke(go2_env):
    from maroesl_jax.env import go2

    cfg = ppo.PPOConfig.tiny(
        num_envs=4, unroll_length=4, dataset=ppo.DatasetConfig(collect=True, env_fraction=0.5)
    )
    trainer = ppo.make_train(cfg, go2_env, [upright_reward, forward_reward], go2)
    assert (trainer.obs_size, trainer.privileged_obs_size) == (
        go2.obs_size(go2_env),
        go2.privileged_obs_size(go2_env),
    )
    state = trainer.init(jax.random.PRNGKey(0))
    state, metrics, data = trainer.train_chunk(state)
    for name in ("loss", "value_loss", "kl", "step_reward", "reward/upright", "reward/forward"):
        assert metrics[name].shape == (2, 2) and np.all(np.isfinite(metrics[name])), name
    assert np.all(np.asarray(state.alive))
    assert np.asarray(state.iteration).tolist() == [2, 2]
    np.testing.assert_array_equal(metrics["reward/forward"][:, 0], 0.0)
    ds = jax.tree.map(lambda x: np.asarray(x).reshape(-1, *np.shape(x)[4:]), data)
    assert ds.obs.shape == (2 * 2 * 4 * 2, trainer.obs_size)
    for k, fn in enumerate([upright_reward, forward_reward]):
        rows = ds.take(np.asarray(ds.candidate_id) == k)
        relabeled, _ = fn(jax.tree.map(jnp.asarray, rows.reward_state))
        np.testing.assert_allclose(rows.reward, relabeled, rtol=1e-5, atol=1e-6)
