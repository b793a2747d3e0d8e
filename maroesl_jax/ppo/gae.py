"""Generalized advantage estimation with termination and truncation kept apart."""

from __future__ import annotations

import jax
import jax.numpy as jnp


def compute_gae(
    rewards: jax.Array,
    values: jax.Array,
    next_values: jax.Array,
    terminated: jax.Array,
    done: jax.Array,
    gamma: float,
    lam: float,
) -> tuple[jax.Array, jax.Array]:
    """Advantages and value targets, all arrays [T, B] in time order.

    values[t] = V(s_t); next_values[t] = V(s'_t), the value of the observation that followed
    step t *before* any auto-reset (so a time-limit truncation bootstraps from the real next
    state, and the last step of the unroll bootstraps from V(s_T)).
    terminated[t] = 1 where the episode ended in a terminal state (no bootstrap);
    done[t] = 1 where it ended for any reason (terminal or truncated): the recursion stops there.

      delta_t = r_t + gamma * (1 - terminated_t) * next_values_t - values_t
      A_t     = delta_t + gamma * lam * (1 - done_t) * A_{t+1},   A_T = 0
    Returns (advantages [T, B], returns = advantages + values [T, B]).
    """
    deltas = rewards + gamma * (1.0 - terminated) * next_values - values
    decay = gamma * lam * (1.0 - done)

    def backward(adv_next, x):
        delta, d = x
        adv = delta + d * adv_next
        return adv, adv

    _, advantages = jax.lax.scan(backward, jnp.zeros_like(deltas[0]), (deltas, decay), reverse=True)
    return advantages, advantages + values
