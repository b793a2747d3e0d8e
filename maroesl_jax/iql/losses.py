"""IQL's three losses as pure functions (Kostrikov et al. 2022, section 4 and appendix).

value_loss:  expectile regression of V(s) towards min(Q1_target, Q2_target)(s, a).
actor_loss:  advantage-weighted regression, weights exp(beta * (Q_target_min - V_new)) clipped.
q_loss:      squared TD error of both Qs against r + gamma * (1 - terminal) * V_new(s').
Shapes: a batch of B transitions; every loss is a mean over B.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp

from maroesl_jax.ppo.networks import gaussian_log_prob


def expectile_weight(diff: jax.Array, expectile: float) -> jax.Array:
    """|expectile - 1(diff < 0)|: `expectile` where the target is above the prediction."""
    return jnp.where(diff > 0, expectile, 1.0 - expectile)


def expectile_loss(diff: jax.Array, expectile: float) -> jax.Array:
    """Asymmetric squared loss of diff = target - prediction (elementwise)."""
    return expectile_weight(diff, expectile) * jnp.square(diff)


def awr_weights(advantage: jax.Array, beta: float, max_weight: float) -> jax.Array:
    """min(exp(beta * advantage), max_weight), treated as constants (no gradient).

    The exponent is clipped at log(max_weight) first, so a huge advantage gives max_weight
    instead of inf (same result as the paper's min(exp(.), max), without the overflow).
    """
    z = jnp.minimum(beta * advantage, jnp.log(max_weight))
    return jax.lax.stop_gradient(jnp.exp(z))


def value_loss(
    v_params: Any, v_apply, privileged_obs: jax.Array, q_target_min: jax.Array, expectile: float
) -> tuple[jax.Array, dict]:
    v = v_apply(v_params, privileged_obs)
    diff = jax.lax.stop_gradient(q_target_min) - v
    loss = jnp.mean(expectile_loss(diff, expectile))
    return loss, dict(
        v_loss=loss, v_mean=jnp.mean(v), v_above_fraction=jnp.mean((diff < 0).astype(jnp.float32))
    )


def actor_loss(
    actor_params: Any, actor_apply, obs: jax.Array, action: jax.Array, weights: jax.Array
) -> tuple[jax.Array, dict]:
    mean, log_std = actor_apply(actor_params, obs)
    log_prob = gaussian_log_prob(mean, log_std, action)
    loss = -jnp.mean(weights * log_prob)
    return loss, dict(actor_loss=loss, log_prob=jnp.mean(log_prob), log_std=jnp.mean(log_std))


def q_loss(
    q_params: Any, q_apply, privileged_obs: jax.Array, action: jax.Array, target: jax.Array
) -> tuple[jax.Array, dict]:
    q1, q2 = q_apply(q_params, privileged_obs, action)
    target = jax.lax.stop_gradient(target)
    loss = jnp.mean(jnp.square(q1 - target)) + jnp.mean(jnp.square(q2 - target))
    return loss, dict(q_loss=loss, q_mean=0.5 * jnp.mean(q1 + q2), q_target=jnp.mean(target))


def td_target(reward: jax.Array, mask: jax.Array, next_v: jax.Array, gamma: float) -> jax.Array:
    """r + gamma * mask * V(s'); mask = 1 - terminated (a time-limit truncation still bootstraps)."""
    return reward + gamma * mask * next_v
