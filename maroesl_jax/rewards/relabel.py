"""K reward candidates at once: `stack_rewards` for PPO, `relabel` for a stored dataset.

Both make the component dict uniform across candidates: the union of all component names (in
first-appearance order over the candidates), with zeros where a candidate lacks a term, so the
outputs of different candidates have one structure and can be stacked, switched or vmapped.

PPO usage (one candidate per population member, candidates as a vmap axis):

    stacked = stack_rewards(fns)                        # K compiled RewardFns
    total, comps = stacked(k, s)                        # k: int (or traced int32) candidate index
    # per member: k_members [M] int32, s_members with leading [M, N_envs]
    total, comps = jax.vmap(stacked)(k_members, s_members)   # [M, N_envs], {name: [M, N_envs]}

Under vmap with a batched index, lax.switch becomes a select: every candidate's reward is
evaluated for every member and the right one kept, i.e. the reward costs K times one reward.
Rewards are cheap next to the physics, so that is usually fine; when it is not, call the K
RewardFns on their own members' states instead. Out-of-range indices are clamped by lax.switch.

Relabeling: `relabel(states, fns)` evaluates all K candidates over a whole dataset of
RewardStates with any leading shape ([T] or [T, N_envs]) in ONE jitted call and returns [K, ...]
arrays. The candidates are stacked inside the program; when the dataset is large the program
loops over chunks of transitions (lax.fori_loop writing into preallocated outputs), so peak
temporary memory stays below `max_temp_bytes`.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Sequence

import chex
import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from maroesl_jax.env.reward_state import RewardState, random_reward_state
from maroesl_jax.rewards.compiler import RewardFn, batch_shape
from maroesl_jax.rewards.constants import constant_table
from maroesl_jax.treeutil import checked

DEFAULT_MAX_TEMP_BYTES = 2 * 2**30
MIN_CHUNK = 1024
_PROBE_TRANSITIONS = 4096


@dataclasses.dataclass(frozen=True)
class StackedReward:
    """K compiled rewards behind one index: `stacked(k, s) -> (total, {name: term})`.

    component_names: union of the candidates' component names; every call returns all of them
    (zeros where candidate k has no such term). Hashable, so it can be a static jit argument.
    """

    fns: tuple[RewardFn, ...]
    component_names: tuple[str, ...]

    def __len__(self):
        return len(self.fns)

    def component_mask(self) -> np.ndarray:
        """[K, C] bool: True where candidate k really has component c (False = zero padding)."""
        return np.array(
            [[n in fn.component_names for n in self.component_names] for fn in self.fns], dtype=bool
        )

    def constant_table(self) -> np.ndarray:
        """[K, P] float32: each candidate's module-level floats (rewards.constants), the `table`
        argument below. Passed as a program input, rewards that differ only in these numbers
        (two skills from one template) share one compiled program."""
        return constant_table([fn.constants for fn in self.fns])

    def _padded(self, i: int, s: RewardState, table=None):
        fn = self.fns[i]
        total, comps = fn(s) if table is None else fn.call_with(table[i], s)
        return total, {n: comps[n] if n in comps else jnp.zeros_like(total) for n in self.component_names}

    def __call__(self, k, s: RewardState, table=None):
        """Reward of candidate k (an int or int32 scalar) on the batch s (any leading shape);
        with `table` (constant_table(), possibly traced) the constants are read from it."""
        branches = [functools.partial(self._padded, i, table=table) for i in range(len(self.fns))]
        return jax.lax.switch(jnp.asarray(k, jnp.int32), branches, s)

    def all(self, s: RewardState, table=None):
        """Every candidate on the same batch: totals [K, ...], {name: [K, ...]}."""
        outs = [self._padded(i, s, table) for i in range(len(self.fns))]
        totals = jnp.stack([t for t, _ in outs])
        comps = {n: jnp.stack([c[n] for _, c in outs]) for n in self.component_names}
        return totals, comps


def stack_rewards(fns: Sequence[RewardFn] | RewardFn) -> StackedReward:
    """Put K compiled rewards behind one candidate index (see the module docstring)."""
    if isinstance(fns, StackedReward):
        return fns
    if isinstance(fns, RewardFn):
        fns = (fns,)
    fns = tuple(fns)
    if not fns:
        raise ValueError("stack_rewards needs at least one compiled reward (a RewardFn from compile_reward)")
    bad = [type(f).__name__ for f in fns if not isinstance(f, RewardFn)]
    if bad:
        raise TypeError(f"stack_rewards takes RewardFn objects from compile_reward(source), got {bad[0]}")
    names: list[str] = []
    for fn in fns:
        names += [n for n in fn.component_names if n not in names]
    return StackedReward(fns=fns, component_names=tuple(names))


@struct.dataclass
class Relabeled:
    """Rewards of K candidates over a dataset. totals: [K, *lead]; components: {name: [K, *lead]}
    (zeros where a candidate lacks the term; empty when relabel(..., with_components=False))."""

    totals: jax.Array
    components: dict


def _evaluate(stacked: StackedReward, s: RewardState, with_components: bool, table=None):
    totals, comps = stacked.all(s, table)
    return totals, (comps if with_components else {})


@functools.partial(jax.jit, static_argnames=("stacked", "chunk", "with_components"))
def relabel_flat(
    flat: RewardState, table: jax.Array, stacked: StackedReward, chunk: int, with_components: bool
):
    """The jitted program `relabel` runs. flat: a RewardState with one leading axis T; table:
    stacked.constant_table(), an input, so skills from one template share one program. Returns
    totals [K, T], {name: [K, T]}."""
    t = flat.base_height.shape[0]
    if chunk >= t:
        return _evaluate(stacked, flat, with_components, table)
    k = len(stacked)
    n_full = t // chunk
    names = stacked.component_names if with_components else ()
    out_totals = jnp.zeros((k, t), jnp.float32)
    out_comps = {n: jnp.zeros((k, t), jnp.float32) for n in names}

    def write(outs, start, totals, comps):
        out_t, out_c = outs
        out_t = jax.lax.dynamic_update_slice_in_dim(out_t, totals, start, axis=1)
        out_c = {n: jax.lax.dynamic_update_slice_in_dim(out_c[n], comps[n], start, axis=1) for n in names}
        return out_t, out_c

    def body(i, outs):
        start = i * chunk
        piece = jax.tree.map(lambda x: jax.lax.dynamic_slice_in_dim(x, start, chunk, axis=0), flat)
        return write(outs, start, *_evaluate(stacked, piece, with_components, table))

    outs = jax.lax.fori_loop(0, n_full, body, (out_totals, out_comps))
    if n_full * chunk < t:  # the tail, with a static shape of its own
        tail = jax.tree.map(lambda x: x[n_full * chunk :], flat)
        outs = write(outs, n_full * chunk, *_evaluate(stacked, tail, with_components, table))
    return outs


@functools.lru_cache(maxsize=64)
def _upper_bound_bytes_per_transition(stacked: StackedReward, with_components: bool) -> float:
    """Sum of all intermediate sizes per transition if nothing were fused (an upper bound)."""
    probe = jax.eval_shape(lambda key: random_reward_state(key, 8), jax.random.PRNGKey(0))
    closed = jax.make_jaxpr(lambda s: _evaluate(stacked, s, with_components))(probe)
    total = 0
    for jaxpr in _all_jaxprs(closed.jaxpr):
        for eqn in jaxpr.eqns:
            for v in eqn.outvars:
                aval = v.aval
                if hasattr(aval, "shape"):
                    total += math.prod(aval.shape) * aval.dtype.itemsize
    return total / 8


def _all_jaxprs(jaxpr):
    yield jaxpr
    for sub in jax.extend.core.subjaxprs(jaxpr):
        yield from _all_jaxprs(sub)


@functools.lru_cache(maxsize=64)
def _compiled_temp_bytes_per_transition(
    stacked: StackedReward, with_components: bool, backend: str
) -> float | None:
    """Temporary memory per transition of the compiled (fused) program, from XLA's memory analysis."""
    probe = jax.eval_shape(lambda key: random_reward_state(key, _PROBE_TRANSITIONS), jax.random.PRNGKey(0))
    try:
        compiled = jax.jit(lambda s: _evaluate(stacked, s, with_components)).lower(probe).compile()
        stats = compiled.memory_analysis()
        temp = getattr(stats, "temp_size_in_bytes", None)
    except Exception:  # noqa: BLE001 - not every backend reports memory; fall back to the bound
        return None
    return None if temp is None else max(float(temp), 0.0) / _PROBE_TRANSITIONS


def choose_chunk_size(
    stacked: StackedReward,
    transitions: int,
    with_components: bool = True,
    max_temp_bytes: int = DEFAULT_MAX_TEMP_BYTES,
) -> int:
    """Largest power-of-two chunk of transitions whose temporaries fit in max_temp_bytes (or all)."""
    bound = _upper_bound_bytes_per_transition(stacked, with_components)
    if bound * transitions <= max_temp_bytes:
        return transitions
    per = _compiled_temp_bytes_per_transition(stacked, with_components, jax.default_backend())
    per = bound if per is None else max(per, 1.0)
    if per * transitions <= max_temp_bytes:
        return transitions
    chunk = 2 ** int(math.floor(math.log2(max(max_temp_bytes / per, 1.0))))
    return int(min(max(chunk, MIN_CHUNK), transitions))


def relabel(
    states: RewardState,
    fns: Sequence[RewardFn] | StackedReward | RewardFn,
    *,
    with_components: bool = True,
    chunk_size: int | None = None,
    max_temp_bytes: int = DEFAULT_MAX_TEMP_BYTES,
) -> Relabeled:
    """Rewards of K candidates for every stored transition, in one jitted call.

    states: RewardState with any leading shape, e.g. [T] or [T, N_envs].
    fns: K compiled rewards (or a StackedReward).
    chunk_size: transitions per chunk; None picks the largest that keeps temporaries under
    max_temp_bytes (usually no chunking at all).
    Returns Relabeled(totals [K, *lead], components {name: [K, *lead]}).
    """
    if not isinstance(states, RewardState):
        raise TypeError(
            f"relabel needs a RewardState (with leading [T, ...] axes), got {type(states).__name__}"
        )
    stacked = stack_rewards(fns)
    lead = batch_shape(states)
    checked(
        chex.assert_tree_shape_prefix,
        states,
        lead,
        message=f"relabel: every RewardState field needs the leading shape {lead} of base_height "
        "(one entry per stored transition); the states were stacked or sliced unevenly",
    )
    t = math.prod(lead)
    if t == 0:
        raise ValueError("relabel got an empty dataset (0 transitions)")
    flat = jax.tree.map(lambda x: x.reshape((t, *x.shape[len(lead) :])), states)
    if chunk_size is None:
        chunk_size = choose_chunk_size(stacked, t, with_components, max_temp_bytes)
    if chunk_size < 1:
        raise ValueError(f"chunk_size must be >= 1, got {chunk_size}")
    totals, comps = relabel_flat(
        flat, jnp.asarray(stacked.constant_table()), stacked, int(min(chunk_size, t)), with_components
    )
    shape = (len(stacked), *lead)
    return Relabeled(totals=totals.reshape(shape), components={n: v.reshape(shape) for n, v in comps.items()})


def input_bytes_read(stacked: StackedReward, transitions: int) -> int:
    """Bytes of the RewardState fields that at least one candidate reads, for `transitions` rows:
    the unavoidable memory traffic of relabeling (each input byte read once)."""
    probe = jax.eval_shape(lambda key: random_reward_state(key, 8), jax.random.PRNGKey(0))
    leaves, _ = jax.tree.flatten(probe)
    closed = jax.make_jaxpr(lambda s: stacked.all(s))(probe)
    is_var = lambda v: isinstance(v, jax.extend.core.Var)  # noqa: E731 - literals are not inputs
    used = {v for eqn in closed.jaxpr.eqns for v in eqn.invars if is_var(v)}
    used |= {v for v in closed.jaxpr.outvars if is_var(v)}
    per_row = sum(
        math.prod(leaf.shape[1:]) * leaf.dtype.itemsize
        for var, leaf in zip(closed.jaxpr.invars, leaves)
        if var in used
    )
    return per_row * transitions
