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
    for name, obj in module.items():
        if isinstance(obj, types.FunctionType) and obj.__globals__ is module:
            scope[name] = types.FunctionType(obj.__code__, scope, obj.__name__, obj.__defaults__, obj.__closure__)
    rebuilt = scope.get(fn.__name__)
    if not (isinstance(rebuilt, types.FunctionType) and rebuilt.__code__ is fn.__code__):
        rebuilt = types.FunctionType(fn.__code__, scope, fn.__name__, fn.__defaults__, fn.__closure__)
    return rebuilt


class LiftedConstants:
    """The floats of one reward, flattened: `vector` [P] float32 and how to put them back."""

    def __init__(self, values: dict[str, Any]):
        leaves, self.treedef = jax.tree.flatten(values)
        self.vector = np.asarray(leaves, np.float32).reshape(-1)
        self.names = tuple(values)

    def __len__(self) -> int:
        return int(self.vector.size)

    def values(self, vector) -> dict[str, Any]:
        """The dict of values with the (traced) entries of `vector` [>= P] in place."""
        return jax.tree.unflatten(self.treedef, [vector[i] for i in range(len(self))])


NONE = LiftedConstants({})


def lift(fn: Callable, probe: Any) -> LiftedConstants:
    """The constants of `fn` that can be program inputs: its module floats if `fn` traces on
    `probe` with them as traced values, else none."""
    values = module_floats(fn)
    if not values:
        return NONE
    lifted = LiftedConstants(values)
    try:
        jax.eval_shape(lambda v, s: rebind(fn, lifted.values(v))(s), lifted.vector, probe)
    except Exception:  # noqa: BLE001 - any failure means the code needs them concrete: keep them baked
        return NONE
    return lifted


def constant_table(constants: list[LiftedConstants]) -> np.ndarray:
    """[K, P] float32: candidate k's constants in row k, zero-padded to the longest (P >= 1)."""
    width = max([1] + [len(c) for c in constants])
    table = np.zeros((len(constants), width), np.float32)
    for k, c in enumerate(constants):
        table[k, :len(c)] = c.vector
    return table
