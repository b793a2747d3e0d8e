"""The checks that run statically checked reward code (checker.py), in the process that calls them.

`validate_in_this_process`: exec in the restricted namespace; trace with `jax.make_jaxpr`
(`jax.eval_shape` plus the program) at two batch sizes, so a hard-coded batch size is caught;
check the outputs (total float [N], every component float [N]); scan the jaxpr so that no
intermediate exceeds 64 * 1024 elements per env, before anything is allocated; then run it on a
random finite batch and on a standing-robot batch (zero velocities, forces, actions and command)
and require every output to be finite. The sandbox worker calls it on a new source first; the
compiler calls it directly only for trusted code (isolate=False).
"""

from __future__ import annotations

import math
import traceback
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from maroesl_jax.env.reward_state import RewardState, random_reward_state
from maroesl_jax.rewards.checker import CheckedSource, Problem, RewardCompileError, reward_namespace

ELEMENTS_PER_ENV_LIMIT = 64 * 1024  # largest intermediate: this many elements per env
MAX_JAXPR_EQUATIONS = 20_000
CHECK_BATCH_SIZES = (5, 16)  # two sizes so code that hard-codes the batch size is caught


def _reward_line(exc: BaseException) -> int | None:
    """The innermost line of reward code in a traceback."""
    line = None
    for frame in traceback.extract_tb(exc.__traceback__):
        if frame.filename == "<reward>":
            line = frame.lineno
    return line


def _runtime_problem(exc: BaseException, checked: CheckedSource, when: str) -> Problem:
    line = _reward_line(exc)
    code = checked.code.splitlines()[line - 1].strip()[:80] if line else ""
    msg = str(exc).strip().splitlines()[0][:300].rstrip(".") if str(exc).strip() else ""
    hint = ""
    if isinstance(
        exc,
        (
            jax.errors.ConcretizationTypeError,
            jax.errors.TracerBoolConversionError,
            jax.errors.TracerIntegerConversionError,
            jax.errors.TracerArrayConversionError,
        ),
    ):
        hint = (
            "the reward is traced by jax.jit, so Python `if`/`and`/`or`/float()/int() cannot depend on "
            "array values: use jnp.where(cond, a, b), jnp.logical_and, jnp.maximum"
        )
        msg = ""
    elif isinstance(exc, NameError):
        hint = "define the name before using it"
    elif isinstance(exc, TypeError) and "broadcast" in msg:
        hint = (
            "check the shapes: per-env terms are [N], per-foot [N, 4], per-joint [N, 12]; reduce with "
            "axis=-1; never hard-code the batch size (use jnp.zeros_like(s.base_height))"
        )
    elif isinstance(exc, (MemoryError, RecursionError)):
        hint = "the code uses too much memory or recursion"
    return Problem(f"{type(exc).__name__} {when}" + (f": {msg}" if msg else ""), line, code, hint)


def load_compute_reward(checked: CheckedSource) -> Callable:
    """Execute checked reward code in a fresh restricted namespace and return compute_reward."""
    namespace = reward_namespace()
    try:
        exec(compile(checked.tree, "<reward>", "exec"), namespace)  # noqa: S102 - checked source, restricted namespace
    except Exception as e:  # noqa: BLE001 - any failure of untrusted code becomes a rejection
        raise RewardCompileError(_runtime_problem(e, checked, "while defining the module")) from None
    fn = namespace.get("compute_reward")
    if not callable(fn):
        raise RewardCompileError(
            Problem("compute_reward is not a function", hint="define `def compute_reward(s):`")
        )
    return fn


def abstract_batch(n: int) -> RewardState:
    return jax.eval_shape(lambda k: random_reward_state(k, n), jax.random.PRNGKey(0))


def standing_reward_state(n: int) -> RewardState:
    """A batch of a robot standing still: zero velocities, actions, torques, forces, heights and
    timers, level and upright, all feet in contact, zero command. It catches 0/0 in reward code."""
    s = random_reward_state(jax.random.PRNGKey(1), n)
    zeros = lambda x: jnp.zeros_like(x)  # noqa: E731
    return s.replace(
        base_pos=s.base_pos.at[:, 2].set(0.3).at[:, :2].set(0.0),
        base_quat=jnp.tile(jnp.array([1.0, 0.0, 0.0, 0.0]), (n, 1)),
        base_lin_vel=zeros(s.base_lin_vel),
        base_ang_vel=zeros(s.base_ang_vel),
        projected_gravity=jnp.tile(jnp.array([0.0, 0.0, -1.0]), (n, 1)),
        base_height=jnp.full((n,), 0.3),
        joint_pos=s.default_joint_pos,
        joint_vel=zeros(s.joint_vel),
        torque=zeros(s.torque),
        action=zeros(s.action),
        last_action=zeros(s.last_action),
        foot_contact=jnp.ones_like(s.foot_contact),
        last_contact=jnp.ones_like(s.last_contact),
        foot_force=zeros(s.foot_force),
        foot_vel=zeros(s.foot_vel),
        foot_height=zeros(s.foot_height),
        air_time=zeros(s.air_time),
        contact_time=zeros(s.contact_time),
        command=zeros(s.command),
        gait_phase=zeros(s.gait_phase),
    )


def _iter_jaxprs(jaxpr):
    yield jaxpr
    for sub in jax.extend.core.subjaxprs(jaxpr):
        yield from _iter_jaxprs(sub)


def _eqn_reward_line(eqn) -> int | None:
    try:
        lines = [f.line_num for f in eqn.source_info.traceback.frames if f.file_name == "<reward>"]
    except Exception:  # noqa: BLE001 - source info is best effort
        return None
    return lines[0] if lines else None


def check_program_size(closed_jaxpr, n: int, checked: CheckedSource) -> None:
    """Reject programs with an intermediate larger than ELEMENTS_PER_ENV_LIMIT * n elements, or with
    too many operations, before anything is allocated."""
    limit = ELEMENTS_PER_ENV_LIMIT * n
    count = 0
    for jaxpr in _iter_jaxprs(closed_jaxpr.jaxpr):
        for eqn in jaxpr.eqns:
            count += 1
            for v in eqn.outvars:
                shape = getattr(v.aval, "shape", ())
                size = math.prod(shape)
                if size > limit:
                    line = _eqn_reward_line(eqn)
                    code = checked.code.splitlines()[line - 1].strip()[:80] if line else ""
                    raise RewardCompileError(
                        Problem(
                            f"an intermediate array of shape {tuple(shape)} ({size:,} elements) is too large: "
                            f"the limit is "
                            f"{ELEMENTS_PER_ENV_LIMIT:,} elements per env ({limit:,} for this batch of {n})",
                            line,
                            code,
                            "do not build big arrays; per-env terms are [N], per-foot [N, 4]",
                        )
                    )
    if count > MAX_JAXPR_EQUATIONS:
        raise RewardCompileError(
            Problem(
                f"the reward traces to {count:,} operations (limit {MAX_JAXPR_EQUATIONS:,})",
                hint="vectorise loops with jnp and keep the reward short",
            )
        )


def _describe(x) -> str:
    if isinstance(x, jax.ShapeDtypeStruct):
        return f"an array of shape {tuple(x.shape)} and dtype {x.dtype}"
    return f"a {type(x).__name__}"


def check_outputs(out, n: int) -> tuple[str, ...]:
    """Check (total, components) shapes and dtypes for batch n; return the component names."""
    shape_hint = (
        "terms must be [N] (one value per env): reduce feet/joint axes with axis=-1, never the batch axis"
    )
    if not isinstance(out, (tuple, list)) or len(out) != 2:
        raise RewardCompileError(
            Problem(
                f"compute_reward must return a pair (total, components), got {_describe(out)}",
                hint="end with `return total, {'name': term, ...}`",
            )
        )
    total, comps = out
    if not isinstance(total, jax.ShapeDtypeStruct) or tuple(total.shape) != (n,):
        raise RewardCompileError(
            Problem(
                f"total must be a float array of shape [N] = ({n},), got {_describe(total)}", hint=shape_hint
            )
        )
    if not jnp.issubdtype(total.dtype, jnp.floating):
        raise RewardCompileError(
            Problem(
                f"total must be a float array, got dtype {total.dtype}", hint="cast with .astype(jnp.float32)"
            )
        )
    if not isinstance(comps, dict):
        raise RewardCompileError(
            Problem(
                f"components must be a dict of named [N] terms, got {_describe(comps)}",
                hint="return total, {'tracking': tracking, ...}",
            )
        )
    for name, value in comps.items():
        if not isinstance(name, str) or not name or len(name) > 64:
            raise RewardCompileError(
                Problem(f"component names must be non-empty strings of at most 64 characters, got {name!r}")
            )
        if not isinstance(value, jax.ShapeDtypeStruct) or tuple(value.shape) != (n,):
            raise RewardCompileError(
                Problem(
                    f"component '{name}' must be a float array of shape [N] = ({n},), got {_describe(value)}",
                    hint=shape_hint,
                )
            )
        if not jnp.issubdtype(value.dtype, jnp.floating):
            raise RewardCompileError(
                Problem(
                    f"component '{name}' must be a float array, got dtype {value.dtype}",
                    hint="cast with .astype(jnp.float32)",
                )
            )
    return tuple(comps)


def trace_reward(fn: Callable, checked: CheckedSource, n: int):
    """Trace compute_reward abstractly on a batch of n; check size and outputs. Returns component names."""
    try:
        closed, out = jax.make_jaxpr(fn, return_shape=True)(abstract_batch(n))
    except RewardCompileError:
        raise
    except Exception as e:  # noqa: BLE001
        raise RewardCompileError(
            _runtime_problem(e, checked, f"while tracing compute_reward on a batch of {n} envs")
        ) from None
    check_program_size(closed, n, checked)
    return check_outputs(out, n)


def run_concrete_checks(fn: Callable, checked: CheckedSource, n: int = CHECK_BATCH_SIZES[-1]) -> None:
    """Run on a random batch and on a standing-robot batch; every output must be finite."""
    batches = (
        ("a random batch", random_reward_state(jax.random.PRNGKey(0), n)),
        (
            "a standing-robot batch (zero velocities, actions, forces and command; all feet down)",
            standing_reward_state(n),
        ),
    )
    for label, batch in batches:
        try:
            total, comps = fn(batch)
            values = {
                "total": np.asarray(total),
                **{f"component '{k}'": np.asarray(v) for k, v in comps.items()},
            }
        except Exception as e:  # noqa: BLE001
            raise RewardCompileError(_runtime_problem(e, checked, f"while running on {label}")) from None
        for what, v in values.items():
            bad = ~np.isfinite(v)
            if bad.any():
                kind = "NaN" if np.isnan(v).any() else "Inf"
                raise RewardCompileError(
                    Problem(
                        f"{what} is not finite ({kind} in {int(bad.sum())} of {v.size} envs) on {label}",
                        hint="guard divisions, logs and sqrt: e.g. x / jnp.maximum(y, 1e-6), jnp.log(x + 1e-6), "
                        "jnp.sqrt(jnp.maximum(x, 0.0)); never return inf",
                    )
                )


def validate_in_this_process(checked: CheckedSource) -> tuple[str, ...]:
    """All dynamic checks of a statically checked source, run in the current process (the sandbox
    worker calls this). Returns the component names."""
    fn = load_compute_reward(checked)
    names = None
    for n in CHECK_BATCH_SIZES:
        names = trace_reward(fn, checked, n)
    run_concrete_checks(fn, checked)
    return names
