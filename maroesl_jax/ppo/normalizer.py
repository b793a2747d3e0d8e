"""Running mean/variance of observations, as explicit state (merged batch-wise, Chan et al.)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class NormalizerState:
    """Running statistics of a [D] feature vector.

    mean: [D]; var: [D] (population variance); count: [] number of samples merged so far
    (float32). count 0 means "no data yet": the first update replaces mean and var.
    """

    mean: jax.Array
    var: jax.Array
    count: jax.Array


def init_normalizer(size: int) -> NormalizerState:
    return NormalizerState(
        mean=jnp.zeros((size,), jnp.float32),
        var=jnp.ones((size,), jnp.float32),
        count=jnp.zeros((), jnp.float32),
    )


def update_normalizer(
    state: NormalizerState, batch: jax.Array, max_count: float | None = None
) -> NormalizerState:
    """Merge a batch [..., D] into the statistics. Past max_count the statistics stay fixed."""
    x = batch.reshape(-1, batch.shape[-1]).astype(jnp.float32)
    n = jnp.asarray(x.shape[0], jnp.float32)
    b_mean = jnp.mean(x, axis=0)
    b_var = jnp.var(x, axis=0)
    total = state.count + n
    w = n / total
    delta = b_mean - state.mean
    mean = state.mean + w * delta
    # Parallel variance merge: M2 = M2_a + M2_b + delta^2 * n_a * n_b / n.
    var = (1.0 - w) * state.var + w * b_var + delta**2 * w * (1.0 - w)
    new = NormalizerState(mean=mean, var=var, count=total)
    if max_count is not None:
        frozen = state.count >= max_count
        new = jax.tree.map(lambda o, u: jnp.where(frozen, o, u), state, new)
    return new


def normalize(state: NormalizerState, x: jax.Array, clip: float = 10.0, eps: float = 1e-4) -> jax.Array:
    """(x - mean) / sqrt(var + eps), clipped to [-clip, clip]. eps keeps constant features finite."""
    return jnp.clip((x - state.mean) / jnp.sqrt(state.var + eps), -clip, clip)
