"""Small pytree and PRNG-key helpers shared by the PPO and IQL programs."""

import jax
import jax.numpy as jnp


def raw_key(key: jax.Array) -> jax.Array:
    """A uint32 key array, whether given a new-style typed key or a raw one."""
    key = jnp.asarray(key)
    if jnp.issubdtype(key.dtype, jax.dtypes.prng_key):
        key = jax.random.key_data(key)
    return key


def all_finite(tree) -> jax.Array:
    """True when no float leaf of `tree` holds a NaN or inf."""
    leaves = [jnp.all(jnp.isfinite(x)) for x in jax.tree.leaves(tree) if jnp.issubdtype(x.dtype, jnp.inexact)]
    return jnp.all(jnp.stack(leaves)) if leaves else jnp.asarray(True)


def where_tree(pred, new, old):
    """Leafwise jnp.where(pred, new, old): keep a candidate's last good state when an update fails."""
    return jax.tree.map(lambda n, o: jnp.where(pred, n, o), new, old)
