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
2. The static AST whitelist of checker.py (`check_code`). Executes nothing.
3. The first execution, in the sandbox worker process (resource limits, timeout; worker.py),
   of `dynamic_checks.validate_in_this_process`: exec in the restricted namespace; trace with
   `jax.make_jaxpr` at two batch sizes; check the outputs' shapes and dtypes and the size of
   every intermediate; then run it on a random and on a standing-robot batch and require every
   output to be finite.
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
from typing import Callable

import jax
import jax.numpy as jnp

from maroesl_jax.env.reward_state import RewardState, random_reward_state, reward_state_doc
from maroesl_jax.rewards import worker
from maroesl_jax.rewards.constants import NONE as NO_CONSTANTS
from maroesl_jax.rewards.constants import LiftedConstants, rebind
from maroesl_jax.rewards.constants import lift as lift_constants
from maroesl_jax.treeutil import on_host_cpu
from maroesl_jax.rewards.helpers import helpers_doc
from maroesl_jax.rewards.checker import (
    ARRAY_ATTRIBUTES,
    JNP_PATHS,
    MAX_LOOP_ITERATIONS,
    SAFE_BUILTINS,
    Problem,
    RewardCompileError,
    check_code,
    source_digest,
)
from maroesl_jax.rewards.dynamic_checks import (
    CHECK_BATCH_SIZES,
    abstract_batch,
    load_compute_reward,
    trace_reward,
    validate_in_this_process,
)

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


# --- RewardFn -------------------------------------------------------------------------------------------


def batch_shape(s: RewardState) -> tuple[int, ...]:
    """Leading (batch) shape of a RewardState: the shape of its per-env scalar field base_height."""
    return tuple(s.base_height.shape)


def flatten_batch(s: RewardState) -> tuple[RewardState, tuple[int, ...]]:
    """Reshape any leading shape ((), [N], [T, N], ...) to one batch axis; return it and the shape."""
    lead = batch_shape(s)
    n = math.prod(lead)
    flat = jax.tree.map(lambda x: x.reshape((n, *x.shape[len(lead) :])), s)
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
    timeout_s: wall-clock limit of the sandboxed check (default worker.DEFAULT_TIMEOUT_S).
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
        worker.check_in_sandbox(checked.code, timeout_s=timeout_s)
    else:
        with _alarm(timeout_s or DEFAULT_IN_PROCESS_TIMEOUT_S), on_host_cpu():
            validate_in_this_process(checked)
    fn = load_compute_reward(checked)
    names = trace_reward(fn, checked, CHECK_BATCH_SIZES[0])
    n = CHECK_BATCH_SIZES[0]
    with on_host_cpu():  # the constants' check runs the reward op by op
        check = random_reward_state(jax.random.PRNGKey(0), n)
        lifted = lift_constants(fn, abstract_batch(n), check=check)
    return RewardFn(
        source=checked.code, digest=checked.digest, component_names=names, fn=fn, constants=lifted
    )


class _alarm:
    """A wall-clock limit for in-process checks (isolate=False), via SIGALRM. It only works in the
    main thread and only interrupts Python code, which is why isolation is the default."""

    def __init__(self, seconds: float):
        self.seconds = seconds
        self.active = threading.current_thread() is threading.main_thread() and hasattr(signal, "setitimer")

    def _expired(self, signum, frame):
        raise RewardCompileError(
            Problem(
                f"checking the reward took longer than {self.seconds:.0f} s",
                hint="keep the reward a short, loop-free jnp computation",
            ),
            cacheable=False,
        )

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
    return "\n".join(
        [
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
        ]
    )


def reward_prompt_doc() -> str:
    """Everything a reward writer is shown: the format, the helpers and the RewardState fields."""
    return reward_format_doc() + "\n\n" + reward_state_doc()
