"""Compile reward source text (from a VLM or the built-in templates) into a JAX `RewardFn`.

The format: a source text that defines `compute_reward(s)`. `s` is a batch of `RewardState`
(maroesl_jax/env/reward_state.py; every field has a leading batch axis N). It returns
`(total, components)`: `total` a float [N] array, `components` a dict of named float [N] terms.
The code may use `jnp` (a read-only subset of jax.numpy), the helpers of
maroesl_jax/rewards/helpers.py, a few harmless builtins and the fields of `s`. Nothing else.
`reward_prompt_doc()` is that contract written out for a VLM.

The code is untrusted input, so `compile_reward` passes it through these gates, in order:

1. Extraction: the fenced code block of a model reply (the one defining compute_reward), else the
   whole text.
2. The static AST whitelist of sandbox.py (`check_code`). Executes nothing.
3. The first execution, in the sandbox worker process (resource limits, timeout; sandbox.py),
   of `validate_in_this_process`: exec in the restricted namespace; trace with `jax.make_jaxpr`
   (`jax.eval_shape` plus the program) at two batch sizes, so a hard-coded batch size is caught;
   check the outputs (total float [N], every component float [N]); scan the jaxpr so that no
   intermediate exceeds 64 * 1024 elements per env, before anything is allocated; then run it on
   a random finite batch and on a standing-robot batch (zero velocities, forces, actions and
   command) and require every output to be finite.
4. Only code that passed all of that is exec'd in this process, traced once more to read its
   component names, and wrapped in a `RewardFn`.

Every rejection raises `RewardCompileError`, whose message is meant to be fed back to the VLM:
line, offending code, reason, and what is allowed instead. Results (accepted functions and
deterministic rejections) are cached by the SHA-256 of the extracted code.
"""

from __future__ import annotations

import dataclasses
import math
import re
import signal
import threading
import traceback
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from maroesl_jax.env.reward_state import RewardState, random_reward_state, reward_state_doc
from maroesl_jax.rewards.constants import NONE as NO_CONSTANTS, LiftedConstants, rebind
from maroesl_jax.rewards.constants import lift as lift_constants
from maroesl_jax.rewards.helpers import helpers_doc
from maroesl_jax.rewards.sandbox import (ARRAY_ATTRIBUTES, JNP_PATHS, MAX_LOOP_ITERATIONS, SAFE_BUILTINS,
                                         CheckedSource, Problem, RewardCompileError, check_code,
                                         reward_namespace, source_digest)

# --- limits of the dynamic checks ---------------------------------------------------------------------
ELEMENTS_PER_ENV_LIMIT = 64 * 1024  # largest intermediate: this many elements per env
MAX_JAXPR_EQUATIONS = 20_000
CHECK_BATCH_SIZES = (5, 16)  # two sizes so code that hard-codes the batch size is caught
DEFAULT_IN_PROCESS_TIMEOUT_S = 60.0

# --- extraction -------------------------------------------------------------------------------------

_FENCE = re.compile(r"```[ \t]*([A-Za-z0-9_+-]*)[^\n]*\n(.*?)```", re.DOTALL)


def extract_code(text: str) -> str:
    """The reward code inside a model's reply: the fenced block that defines compute_reward (else
    the first fenced block), or the whole text when there is no fence."""
    if not isinstance(text, str):
        raise RewardCompileError(f"reward source must be text, got {type(text).__name__}")
    blocks = [m.group(2) for m in _FENCE.finditer(text)]
    if blocks:
        with_fn = [b for b in blocks if re.search(r"def\s+compute_reward\s*\(", b)]
        code = with_fn[0] if with_fn else blocks[0]
    else:
        code = text
    return code.strip("\n").rstrip() + "\n"


# --- execution and dynamic checks -----------------------------------------------------------------------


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
    if isinstance(exc, (jax.errors.ConcretizationTypeError, jax.errors.TracerBoolConversionError,
                        jax.errors.TracerIntegerConversionError, jax.errors.TracerArrayConversionError)):
        hint = ("the reward is traced by jax.jit, so Python `if`/`and`/`or`/float()/int() cannot depend on "
                "array values: use jnp.where(cond, a, b), jnp.logical_and, jnp.maximum")
        msg = ""
    elif isinstance(exc, NameError):
        hint = "define the name before using it"
    elif isinstance(exc, TypeError) and "broadcast" in msg:
        hint = ("check the shapes: per-env terms are [N], per-foot [N, 4], per-joint [N, 12]; reduce with "
                "axis=-1; never hard-code the batch size (use jnp.zeros_like(s.base_height))")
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
        raise RewardCompileError(Problem("compute_reward is not a function", hint="define `def compute_reward(s):`"))
    return fn


def _abstract_batch(n: int) -> RewardState:
    return jax.eval_shape(lambda k: random_reward_state(k, n), jax.random.PRNGKey(0))


def standing_reward_state(n: int) -> RewardState:
    """A batch of a robot standing still: zero velocities, actions, torques, forces, heights and
    timers, level and upright, all feet in contact, zero command. It catches 0/0 in reward code."""
    s = random_reward_state(jax.random.PRNGKey(1), n)
    zeros = lambda x: jnp.zeros_like(x)  # noqa: E731
    return s.replace(
        base_pos=s.base_pos.at[:, 2].set(0.3).at[:, :2].set(0.0),
        base_quat=jnp.tile(jnp.array([1.0, 0.0, 0.0, 0.0]), (n, 1)),
        base_lin_vel=zeros(s.base_lin_vel), base_ang_vel=zeros(s.base_ang_vel),
        projected_gravity=jnp.tile(jnp.array([0.0, 0.0, -1.0]), (n, 1)),
        base_height=jnp.full((n,), 0.3),
        joint_pos=s.default_joint_pos, joint_vel=zeros(s.joint_vel), torque=zeros(s.torque),
        action=zeros(s.action), last_action=zeros(s.last_action),
        foot_contact=jnp.ones_like(s.foot_contact), last_contact=jnp.ones_like(s.last_contact),
        foot_force=zeros(s.foot_force), foot_vel=zeros(s.foot_vel), foot_height=zeros(s.foot_height),
        air_time=zeros(s.air_time), contact_time=zeros(s.contact_time), command=zeros(s.command),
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
                    raise RewardCompileError(Problem(
                        f"an intermediate array of shape {tuple(shape)} ({size:,} elements) is too large: the limit is "
                        f"{ELEMENTS_PER_ENV_LIMIT:,} elements per env ({limit:,} for this batch of {n})",
                        line, code, "do not build big arrays; per-env terms are [N], per-foot [N, 4]"))
    if count > MAX_JAXPR_EQUATIONS:
        raise RewardCompileError(Problem(f"the reward traces to {count:,} operations (limit {MAX_JAXPR_EQUATIONS:,})",
                                         hint="vectorise loops with jnp and keep the reward short"))


def _describe(x) -> str:
    if isinstance(x, jax.ShapeDtypeStruct):
        return f"an array of shape {tuple(x.shape)} and dtype {x.dtype}"
    return f"a {type(x).__name__}"


def check_outputs(out, n: int) -> tuple[str, ...]:
    """Check (total, components) shapes and dtypes for batch n; return the component names."""
    shape_hint = "terms must be [N] (one value per env): reduce feet/joint axes with axis=-1, never the batch axis"
    if not isinstance(out, (tuple, list)) or len(out) != 2:
        raise RewardCompileError(Problem(f"compute_reward must return a pair (total, components), got {_describe(out)}",
                                         hint="end with `return total, {'name': term, ...}`"))
    total, comps = out
    if not isinstance(total, jax.ShapeDtypeStruct) or tuple(total.shape) != (n,):
        raise RewardCompileError(Problem(f"total must be a float array of shape [N] = ({n},), got {_describe(total)}",
                                         hint=shape_hint))
    if not jnp.issubdtype(total.dtype, jnp.floating):
        raise RewardCompileError(Problem(f"total must be a float array, got dtype {total.dtype}",
                                         hint="cast with .astype(jnp.float32)"))
    if not isinstance(comps, dict):
        raise RewardCompileError(Problem(f"components must be a dict of named [N] terms, got {_describe(comps)}",
                                         hint="return total, {'tracking': tracking, ...}"))
    for name, value in comps.items():
        if not isinstance(name, str) or not name or len(name) > 64:
            raise RewardCompileError(Problem(f"component names must be non-empty strings of at most 64 characters, got {name!r}"))
        if not isinstance(value, jax.ShapeDtypeStruct) or tuple(value.shape) != (n,):
            raise RewardCompileError(Problem(f"component '{name}' must be a float array of shape [N] = ({n},), got {_describe(value)}",
                                             hint=shape_hint))
        if not jnp.issubdtype(value.dtype, jnp.floating):
            raise RewardCompileError(Problem(f"component '{name}' must be a float array, got dtype {value.dtype}",
                                             hint="cast with .astype(jnp.float32)"))
    return tuple(comps)


def trace_reward(fn: Callable, checked: CheckedSource, n: int):
    """Trace compute_reward abstractly on a batch of n; check size and outputs. Returns component names."""
    try:
        closed, out = jax.make_jaxpr(fn, return_shape=True)(_abstract_batch(n))
    except RewardCompileError:
        raise
    except Exception as e:  # noqa: BLE001
        raise RewardCompileError(_runtime_problem(e, checked, f"while tracing compute_reward on a batch of {n} envs")) from None
    check_program_size(closed, n, checked)
    return check_outputs(out, n)


def run_concrete_checks(fn: Callable, checked: CheckedSource, n: int = CHECK_BATCH_SIZES[-1]) -> None:
    """Run on a random batch and on a standing-robot batch; every output must be finite."""
    batches = (("a random batch", random_reward_state(jax.random.PRNGKey(0), n)),
               ("a standing-robot batch (zero velocities, actions, forces and command; all feet down)",
                standing_reward_state(n)))
    for label, batch in batches:
        try:
            total, comps = fn(batch)
            values = {"total": np.asarray(total), **{f"component '{k}'": np.asarray(v) for k, v in comps.items()}}
        except Exception as e:  # noqa: BLE001
            raise RewardCompileError(_runtime_problem(e, checked, f"while running on {label}")) from None
        for what, v in values.items():
            bad = ~np.isfinite(v)
            if bad.any():
                kind = "NaN" if np.isnan(v).any() else "Inf"
                raise RewardCompileError(Problem(
                    f"{what} is not finite ({kind} in {int(bad.sum())} of {v.size} envs) on {label}",
                    hint="guard divisions, logs and sqrt: e.g. x / jnp.maximum(y, 1e-6), jnp.log(x + 1e-6), "
                         "jnp.sqrt(jnp.maximum(x, 0.0)); never return inf"))


def validate_in_this_process(checked: CheckedSource) -> tuple[str, ...]:
    """All dynamic checks of a statically checked source, run in the current process (the sandbox
    worker calls this). Returns the component names."""
    fn = load_compute_reward(checked)
    names = None
    for n in CHECK_BATCH_SIZES:
        names = trace_reward(fn, checked, n)
    run_concrete_checks(fn, checked)
    return names


# --- RewardFn -------------------------------------------------------------------------------------------


def batch_shape(s: RewardState) -> tuple[int, ...]:
    """Leading (batch) shape of a RewardState: the shape of its per-env scalar field base_height."""
    return tuple(s.base_height.shape)


def flatten_batch(s: RewardState) -> tuple[RewardState, tuple[int, ...]]:
    """Reshape any leading shape ((), [N], [T, N], ...) to one batch axis; return it and the shape."""
    lead = batch_shape(s)
    n = math.prod(lead)
    flat = jax.tree.map(lambda x: x.reshape((n, *x.shape[len(lead):])), s)
    return flat, lead


@dataclasses.dataclass(frozen=True, eq=False)
class RewardFn:
    """A compiled reward. `fn(s) -> (total, {name: term})` with every output float32 of s's batch shape.

    Hashable and compared by the SHA-256 of its source, so it can be a static argument of jax.jit or
    be closed over. Accepts any leading batch shape: () for one env (e.g. inside vmap), [N], [T, N].
    Components come in the fixed order `component_names`.
    """

    source: str
    digest: str
    component_names: tuple[str, ...]
    fn: Callable = dataclasses.field(repr=False)
    constants: LiftedConstants = dataclasses.field(default=NO_CONSTANTS, repr=False)
    """The module-level floats that `call_with` takes as an argument (rewards.constants)."""

    @property
    def name(self) -> str:
        return f"reward_{self.digest[:10]}"

    def __hash__(self):
        return hash(self.digest)

    def __eq__(self, other):
        return isinstance(other, RewardFn) and other.digest == self.digest

    def __call__(self, s: RewardState):
        return self._shaped(self.fn, s)

    def call_with(self, constants, s: RewardState):
        """As __call__, with the module floats read from `constants` [>= len(self.constants)]
        (e.g. a traced row of rewards.constants.constant_table) instead of baked in."""
        if not len(self.constants):
            return self(s)
        return self._shaped(rebind(self.fn, self.constants.values(constants)), s)

    def _shaped(self, fn: Callable, s: RewardState):
        flat, lead = flatten_batch(s)
        total, comps = fn(flat)
        total = jnp.asarray(total, jnp.float32).reshape(lead)
        comps = {k: jnp.asarray(comps[k], jnp.float32).reshape(lead) for k in self.component_names}
        return total, comps


# --- cache and entry point ------------------------------------------------------------------------------

_CACHE: dict[str, RewardFn | RewardCompileError] = {}
_CACHE_LOCK = threading.Lock()


def clear_cache() -> None:
    with _CACHE_LOCK:
        _CACHE.clear()


def compile_reward(source: str, *, isolate: bool = True, timeout_s: float | None = None) -> RewardFn:
    """Compile reward source text (or a model's reply containing it) into a RewardFn.

    isolate: run the first execution in the sandbox worker process (default). False runs the
    dynamic checks in this process, with no resource limits: only for trusted code.
    timeout_s: wall-clock limit of the sandboxed check (default sandbox.DEFAULT_TIMEOUT_S).
    Raises RewardCompileError (message meant for the VLM). Same source -> the cached result.
    """
    code = extract_code(source)
    digest = source_digest(code)
    with _CACHE_LOCK:
        hit = _CACHE.get(digest)
    if isinstance(hit, RewardFn):
        return hit
    if isinstance(hit, RewardCompileError):
        raise RewardCompileError(hit.problems)
    try:
        result = _compile_uncached(code, isolate=isolate, timeout_s=timeout_s)
    except RewardCompileError as e:
        if e.cacheable:
            with _CACHE_LOCK:
                _CACHE[digest] = e
        raise
    with _CACHE_LOCK:
        _CACHE[digest] = result
    return result


def _compile_uncached(code: str, *, isolate: bool, timeout_s: float | None) -> RewardFn:
    checked = check_code(code)
    if isolate:
        from maroesl_jax.rewards import sandbox

        sandbox.check_in_sandbox(checked.code, timeout_s=timeout_s)
    else:
        with _alarm(timeout_s or DEFAULT_IN_PROCESS_TIMEOUT_S):
            validate_in_this_process(checked)
    fn = load_compute_reward(checked)
    names = trace_reward(fn, checked, CHECK_BATCH_SIZES[0])
    lifted = lift_constants(fn, _abstract_batch(CHECK_BATCH_SIZES[0]))
    return RewardFn(source=checked.code, digest=checked.digest, component_names=names, fn=fn, constants=lifted)


class _alarm:
    """A wall-clock limit for in-process checks (isolate=False), via SIGALRM. It only works in the
    main thread and only interrupts Python code, which is why isolation is the default."""

    def __init__(self, seconds: float):
        self.seconds = seconds
        self.active = threading.current_thread() is threading.main_thread() and hasattr(signal, "setitimer")

    def _expired(self, signum, frame):
        raise RewardCompileError(Problem(f"checking the reward took longer than {self.seconds:.0f} s",
                                         hint="keep the reward a short, loop-free jnp computation"), cacheable=False)

    def __enter__(self):
        if self.active:
            self.previous = signal.signal(signal.SIGALRM, self._expired)
            signal.setitimer(signal.ITIMER_REAL, self.seconds)
        return self

    def __exit__(self, *exc):
        if self.active:
            signal.setitimer(signal.ITIMER_REAL, 0)
            signal.signal(signal.SIGALRM, self.previous)
        return False


# --- documentation shown to a reward writer ------------------------------------------------------------


def reward_format_doc() -> str:
    """The rules of the reward format, for the VLM prompt and `maroesl reward-doc`."""
    jnp_list = ", ".join(sorted(JNP_PATHS))
    return "\n".join([
        "Reward format:",
        "- Write Python source that defines `def compute_reward(s):` and returns `(total, components)`:",
        "  total is a float array [N] (one value per env) and components a dict {name: float array [N]}.",
        "- `s` is a RewardState batch (fields below; every field has a leading batch axis N).",
        "- The function is traced by jax.jit: no Python `if` on array values; use jnp.where.",
        f"- Available: jnp (only: {jnp_list}), the helpers below, and the builtins {', '.join(SAFE_BUILTINS)}.",
        "- Not allowed: imports (`import jax.numpy as jnp` is accepted as a no-op), names or attributes starting",
        "  with `_`/`__`, exec/eval/open/getattr, while/with/try/class, recursion, and attributes other than",
        f"  s.<field>, jnp.<name> and the array attributes {', '.join(sorted(ARRAY_ATTRIBUTES))}.",
        f"- Loops: `for` over range(<constant>) or a literal tuple, at most {MAX_LOOP_ITERATIONS} iterations.",
        "- Every output must be finite, also for a robot standing still (zero velocities and forces).",
        "",
        helpers_doc(),
    ])


def reward_prompt_doc() -> str:
    """Everything a reward writer is shown: the format, the helpers and the RewardState fields."""
    return reward_format_doc() + "\n\n" + reward_state_doc()
