"""Small pytree and PRNG-key helpers shared by the PPO and IQL programs."""

import contextlib
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np


def raw_key(key: jax.Array) -> jax.Array:
    """A uint32 key array, whether given a new-style typed key or a raw one."""
    key = jnp.asarray(key)
    if jnp.issubdtype(key.dtype, jax.dtypes.prng_key):
        key = jax.random.key_data(key)
    return key


def on_first_device(tree):
    """Every leaf committed to the first local device. A program lowered for NumPy (or uncommitted)
    leaves differs in its text, and so in its compile-cache key, from one lowered for device
    arrays: inputs that may come either way (loaded from disk, or sliced from a training state)
    go through this to share one compiled program. A replicated array that spans other hosts
    (a multi-host mesh) gives its local copy."""

    def local(x):
        if isinstance(x, jax.Array) and not x.is_fully_addressable and x.sharding.is_fully_replicated:
            return x.addressable_data(0)
        return x

    return jax.device_put(jax.tree.map(local, tree), jax.local_devices()[0])


def on_host_cpu():
    """A context (for this thread) in which eager ops and jit calls run on the host's CPU, where
    JAX has one. For small checks run op by op: on a GPU each of their dozens of tiny programs
    compiles a kernel of its own (320 compiles, 37 s, in the design stages of one H200 run)."""
    try:
        cpu = jax.devices("cpu")[0]
    except RuntimeError:
        return contextlib.nullcontext()
    return jax.default_device(cpu)


def abstract_on_first_device(tree):
    """Shapes and dtypes (arrays or ShapeDtypeStructs) as on_first_device would place them: what a
    program is lowered for ahead of its inputs, so that its text, and so its compile-cache key,
    is that of the real call's."""
    device = jax.sharding.SingleDeviceSharding(jax.local_devices()[0])
    return jax.tree.map(
        lambda x: jax.ShapeDtypeStruct(
            x.shape, x.dtype, weak_type=getattr(x, "weak_type", False), sharding=device
        ),
        tree,
    )


def all_finite(tree) -> jax.Array:
    """True when no float leaf of `tree` holds a NaN or inf."""
    leaves = [jnp.all(jnp.isfinite(x)) for x in jax.tree.leaves(tree) if jnp.issubdtype(x.dtype, jnp.inexact)]
    return jnp.all(jnp.stack(leaves)) if leaves else jnp.asarray(True)


def checked(assertion: Callable, *args, message: str, **kwargs) -> None:
    """Run a chex assertion (chex.assert_shape, assert_tree_all_finite, ...) on args; when it fails,
    raise ValueError(message) with chex's finding appended, so a user reads what to fix first."""
    try:
        assertion(*args, **kwargs)
    except AssertionError as e:
        detail = str(e).replace("[Chex] ", "", 1)
        raise ValueError(f"{message} ({detail})") from None


def where_tree(pred, new, old):
    """Leafwise jnp.where(pred, new, old): keep a candidate's last good state when an update fails."""
    return jax.tree.map(lambda n, o: jnp.where(pred, n, o), new, old)


class StaticArray:
    """A read-only NumPy array that can be static pytree metadata (or a jit static argument).

    JAX compares and hashes metadata to find a compiled program; a bare ndarray there fails
    ("truth value of an array is ambiguous") as soon as two equal-looking objects meet. This
    compares and hashes by shape, dtype and bytes, so two envs built alike share programs.
    """

    __slots__ = ("array", "_key")

    def __init__(self, array):
        a = np.array(array)
        a.setflags(write=False)
        self.array = a
        self._key = (a.shape, a.dtype.str, a.tobytes())

    @property
    def shape(self) -> tuple:
        return self.array.shape

    def __eq__(self, other) -> bool:
        return isinstance(other, StaticArray) and self._key == other._key

    def __hash__(self) -> int:
        return hash(self._key)

    def __repr__(self) -> str:
        return f"StaticArray(shape={self.array.shape}, dtype={self.array.dtype})"
