"""A reward's module-level numbers as inputs of the program instead of constants baked into it.

Two skills' rewards often differ only in their numbers: the built-in templates for a trot and a
bound share every line but GAIT_OFFSETS, DUTY, STRIDE_HZ and FORWARD_SPEED. Traced as written,
each number is a literal in the XLA program, so the second skill's PPO and relabel programs miss
the persistent compilation cache and compile again (minutes on a GPU). Read from an argument,
the programs are the same and the second skill loads them from the cache.

Only floats are lifted, and flat tuples, lists and str-keyed dicts of floats: an int may be a
shape, an axis or a loop count, which must stay static. Code that needs a float to be concrete
(`if DUTY > 0.5:`) keeps its constants baked (`lift` finds that out by tracing it).
"""

from __future__ import annotations

import types
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np


def _is_float_group(value: Any) -> bool:
    if isinstance(value, float):
        return True
    if isinstance(value, (tuple, list)):
        return bool(value) and all(isinstance(v, float) for v in value)
    if isinstance(value, dict):
        return bool(value) and all(isinstance(k, str) and isinstance(v, float) for k, v in value.items())
    return False


def module_floats(fn: Callable) -> dict[str, Any]:
    """{name: value} of the floats (and float groups) among `fn`'s module globals, by name."""
    return {k: v for k, v in sorted(fn.__globals__.items()) if not k.startswith("__") and _is_float_group(v)}


def rebind(fn: Callable, values: dict[str, Any]) -> Callable:
    """`fn` running against a copy of its module's globals with `values` in place: every
    function of that module is rebuilt on the copy, so helpers defined beside `fn` see the
    same values. The original module is left alone."""
    module = fn.__globals__
    scope = dict(module, **values)

    def rebuild(f: types.FunctionType) -> types.FunctionType:
        g = types.FunctionType(f.__code__, scope, f.__name__, f.__defaults__, f.__closure__)
        g.__kwdefaults__ = f.__kwdefaults__
        return g

    for name, obj in module.items():
        if isinstance(obj, types.FunctionType) and obj.__globals__ is module:
            scope[name] = rebuild(obj)
    rebuilt = scope.get(fn.__name__)
    if not (isinstance(rebuilt, types.FunctionType) and rebuilt.__code__ is fn.__code__):
        rebuilt = rebuild(fn)
    return rebuilt


class LiftedConstants:
    """The floats of one reward, flattened: `vector` [P] float32 and how to put them back.

    Groups keep their own order (a dict's insertion order, which reward code may rely on through
    .values() or .items()), not a sorted one."""

    def __init__(self, values: dict[str, Any]):
        self.names = tuple(values)
        self._layout = [(name, _group_layout(v)) for name, v in values.items()]
        leaves = [x for v in values.values() for x in _group_leaves(v)]
        self.vector = np.asarray(leaves, np.float32).reshape(-1)

    def __len__(self) -> int:
        return int(self.vector.size)

    def values(self, vector) -> dict[str, Any]:
        """The dict of values with the (traced) entries of `vector` [>= P] in place."""
        out, i = {}, 0
        for name, (kind, keys) in self._layout:
            n = 1 if kind == "float" else len(keys)
            leaves = [vector[j] for j in range(i, i + n)]
            i += n
            out[name] = (
                leaves[0]
                if kind == "float"
                else tuple(leaves)
                if kind == "tuple"
                else list(leaves)
                if kind == "list"
                else dict(zip(keys, leaves))
            )
        return out


def _group_layout(v: Any) -> tuple[str, tuple]:
    if isinstance(v, float):
        return "float", ()
    if isinstance(v, dict):
        return "dict", tuple(v)
    return ("tuple" if isinstance(v, tuple) else "list"), tuple(range(len(v)))


def _group_leaves(v: Any) -> list[float]:
    return [v] if isinstance(v, float) else list(v.values()) if isinstance(v, dict) else list(v)


NONE = LiftedConstants({})


def lift(fn: Callable, probe: Any, check: Any = None) -> LiftedConstants:
    """The constants of `fn` that can be program inputs: its module floats if `fn` traces on
    `probe` with them as traced values and, on the concrete batch `check` (if given), gives the
    same outputs as with them baked in; else none."""
    values = module_floats(fn)
    if not values:
        return NONE
    lifted = LiftedConstants(values)
    try:
        jax.eval_shape(lambda v, s: rebind(fn, lifted.values(v))(s), lifted.vector, probe)
        if check is not None:
            baked = fn(check)
            rebound = rebind(fn, lifted.values(jnp.asarray(lifted.vector)))(check)  # eager: no extra compile
            if jax.tree.structure(baked) != jax.tree.structure(rebound):
                return NONE
            for a, b in zip(jax.tree.leaves(baked), jax.tree.leaves(rebound)):
                if not np.allclose(
                    np.asarray(a, np.float32), np.asarray(b, np.float32), rtol=1e-4, atol=1e-5, equal_nan=True
                ):
                    return NONE
    except Exception:  # noqa: BLE001 - any failure means the code needs them concrete: keep them baked
        return NONE
    return lifted


def constant_table(constants: list[LiftedConstants]) -> np.ndarray:
    """[K, P] float32: candidate k's constants in row k, zero-padded to the longest (P >= 1)."""
    width = max([1] + [len(c) for c in constants])
    table = np.zeros((len(constants), width), np.float32)
    for k, c in enumerate(constants):
        table[k, : len(c)] = c.vector
    return table
