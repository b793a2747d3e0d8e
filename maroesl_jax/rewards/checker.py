"""What untrusted reward code may do: a static check of its AST, and the namespace it runs in.

`check_code` checks the AST against a whitelist; it executes nothing. No imports (the one no-op
exception is `import jax.numpy as jnp`, which binds the sandboxed jnp), no names or attributes
starting with `__`, no attributes starting with `_`, no exec/eval/open/getattr/globals and the like
(they are not in the namespace, and naming them is rejected), no while/with/try/class/global/yield,
`for` loops only over range(<constant>) or literal sequences with at most 64 iterations (4096 in
total when nested), no recursion, `**` only with small constant exponents, no giant sequence
repetitions or format widths, and at module level only constants, functions and that import.
Attributes are allowed only as RewardState fields, on the jnp subset, and on a short list of array
attributes (`x.shape`, `x.astype(...)`, `x.sum(...)`, `x.at[...]`, dict `.items()`; see
ARRAY_ATTRIBUTES). VLM code uses those constantly, and no str/int/function/module object reachable
from reward code has them. Checked code is executed in `reward_namespace()`: empty builtins apart
from SAFE_BUILTINS, a read-only jnp subset and the helpers.

Every rejection is a `RewardCompileError` made of `Problem`s (also raised by the dynamic checks
and the sandbox worker). Its first execution happens in the sandbox worker process (worker.py).
"""

from __future__ import annotations

import ast
import dataclasses
import difflib
import hashlib
import math
import re
import types
from typing import Any, Mapping, Sequence

import jax.numpy as jnp

from maroesl_jax.env.reward_state import FIELD_NAMES
from maroesl_jax.rewards.helpers import HELPERS

# --- limits -------------------------------------------------------------------------------------
MAX_SOURCE_CHARS = 100_000
MAX_LOOP_ITERATIONS = 64  # one loop
MAX_NESTED_ITERATIONS = 4096  # product over nested loops
MAX_CONST_EXPONENT = 64
MAX_SEQUENCE_REPEAT = 1024
REPORTED_PROBLEMS = 8

# --- what reward code can see ----------------------------------------------------------------------
JNP_NAMES = (
    "abs",
    "absolute",
    "all",
    "any",
    "arange",
    "arccos",
    "arcsin",
    "arctan",
    "arctan2",
    "argmax",
    "argmin",
    "array",
    "asarray",
    "bool_",
    "broadcast_to",
    "cbrt",
    "ceil",
    "clip",
    "concatenate",
    "cos",
    "cosh",
    "cross",
    "cumsum",
    "deg2rad",
    "diff",
    "dot",
    "e",
    "einsum",
    "exp",
    "exp2",
    "expand_dims",
    "expm1",
    "float32",
    "floor",
    "full",
    "full_like",
    "heaviside",
    "hypot",
    "inf",
    "int32",
    "isfinite",
    "isnan",
    "linspace",
    "log",
    "log1p",
    "logical_and",
    "logical_not",
    "logical_or",
    "logical_xor",
    "matmul",
    "max",
    "maximum",
    "mean",
    "median",
    "min",
    "minimum",
    "mod",
    "moveaxis",
    "nan_to_num",
    "newaxis",
    "ones",
    "ones_like",
    "pi",
    "power",
    "prod",
    "rad2deg",
    "remainder",
    "repeat",
    "reshape",
    "roll",
    "round",
    "sign",
    "sin",
    "sinh",
    "sqrt",
    "square",
    "squeeze",
    "stack",
    "std",
    "sum",
    "swapaxes",
    "take",
    "take_along_axis",
    "tan",
    "tanh",
    "tile",
    "transpose",
    "var",
    "where",
    "zeros",
    "zeros_like",
)
JNP_LINALG_NAMES = ("norm",)
# Attribute names allowed on any value that is not `jnp`: array data and methods, dict views,
# and `.at[...].set/add/...` updates. None of these exist on str/int/function objects.
ARRAY_ATTRIBUTES = frozenset(
    {
        "T",
        "add",
        "all",
        "any",
        "argmax",
        "argmin",
        "astype",
        "at",
        "clip",
        "cumsum",
        "dtype",
        "get",
        "items",
        "keys",
        "max",
        "mean",
        "min",
        "multiply",
        "ndim",
        "prod",
        "reshape",
        "set",
        "shape",
        "size",
        "squeeze",
        "std",
        "sum",
        "values",
        "var",
    }
)
SAFE_BUILTINS = {
    f.__name__: f
    for f in (abs, bool, dict, enumerate, float, int, len, list, max, min, range, round, sum, tuple, zip)
}
_FIELDS = frozenset(FIELD_NAMES)

# Friendly explanations for names a model typically reaches for.
_NAME_HINTS = {
    "np": "use jnp (a jax.numpy subset) instead of numpy",
    "numpy": "use jnp (a jax.numpy subset) instead of numpy",
    "torch": "this is JAX, not PyTorch: use jnp functions (jnp.exp, jnp.sum(x, axis=-1), ...)",
    "math": "use jnp instead of math (jnp.pi, jnp.exp, jnp.sqrt, ...)",
    "jax": "only jnp is available; e.g. write a sigmoid as 1 / (1 + jnp.exp(-x))",
    "self": "there is no `self`: read the state from the argument `s` (e.g. s.base_lin_vel)",
    "env": "there is no `env`: read the state from the argument `s` (e.g. s.base_lin_vel)",
    "print": "printing is not available in reward code",
}
_FORBIDDEN_CALLS = frozenset(
    {
        "__import__",
        "breakpoint",
        "compile",
        "delattr",
        "dir",
        "eval",
        "exec",
        "getattr",
        "globals",
        "hasattr",
        "help",
        "input",
        "iter",
        "locals",
        "memoryview",
        "next",
        "object",
        "open",
        "setattr",
        "super",
        "type",
        "vars",
        "bytearray",
        "bytes",
        "classmethod",
        "staticmethod",
        "property",
        "exit",
        "quit",
    }
)


class _ReadOnlyNamespace:
    """An attribute namespace with a fixed set of members (the jnp subset reward code sees)."""

    __slots__ = ("_label", "_members")

    def __init__(self, label: str, members: Mapping[str, Any]):
        object.__setattr__(self, "_label", label)
        object.__setattr__(self, "_members", types.MappingProxyType(dict(members)))

    def __getattr__(self, name):
        try:
            return self._members[name]
        except KeyError:
            raise AttributeError(f"{self._label}.{name} is not available in reward code") from None

    def __setattr__(self, name, value):
        raise AttributeError(f"{self._label} is read-only")

    def __dir__(self):
        return list(self._members)

    def __repr__(self):
        return f"<{self._label}: {len(self._members)} allowed names>"


def _jnp_members() -> dict[str, Any]:
    members = {name: getattr(jnp, name) for name in JNP_NAMES if hasattr(jnp, name)}
    members["linalg"] = _ReadOnlyNamespace(
        "jnp.linalg", {n: getattr(jnp.linalg, n) for n in JNP_LINALG_NAMES}
    )
    return members


SANDBOX_JNP = _ReadOnlyNamespace("jnp", _jnp_members())
JNP_PATHS = frozenset(n for n in SANDBOX_JNP.__dir__()) | frozenset(f"linalg.{n}" for n in JNP_LINALG_NAMES)
PROTECTED_NAMES = frozenset({"jnp", *HELPERS, *SAFE_BUILTINS})


def reward_namespace() -> dict[str, Any]:
    """A fresh global namespace for executing reward code: only the allowed names."""
    return {"__builtins__": dict(SAFE_BUILTINS), "jnp": SANDBOX_JNP, **HELPERS}


# --- errors -----------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Problem:
    """One reason a reward source was rejected."""

    reason: str
    line: int | None = None
    code: str = ""
    hint: str = ""

    def render(self) -> str:
        where = f"line {self.line}" if self.line else "reward code"
        code = f" `{self.code}`" if self.code else ""
        hint = f" Fix: {self.hint}" if self.hint else ""
        return f"- {where}{code}: {self.reason}.{hint}"


def _allowed_summary() -> str:
    helpers = ", ".join(HELPERS)
    builtins = ", ".join(SAFE_BUILTINS)
    return (
        "Reward code may use only: the argument `s` (a RewardState batch; its fields are listed by "
        f"`maroesl reward-doc`), jnp (a subset of jax.numpy), the helpers {helpers}, and the builtins "
        f"{builtins}. It must define compute_reward(s) returning (total [N] float, "
        "{name: [N] float})."
    )


class RewardCompileError(ValueError):
    """A reward source was rejected. `str(err)` is a message meant to be shown to the VLM."""

    def __init__(self, problems: Sequence[Problem] | Problem | str, *, cacheable: bool = True):
        if isinstance(problems, str):
            problems = [Problem(problems)]
        elif isinstance(problems, Problem):
            problems = [problems]
        self.problems: tuple[Problem, ...] = tuple(problems)
        self.cacheable = cacheable
        super().__init__(self.render())

    @property
    def line(self) -> int | None:
        return self.problems[0].line if self.problems else None

    def render(self) -> str:
        shown = self.problems[:REPORTED_PROBLEMS]
        head = (
            "Reward code rejected"
            + (f" ({len(self.problems)} problems)" if len(self.problems) > 1 else "")
            + ":"
        )
        lines = [head, *(p.render() for p in shown)]
        if len(self.problems) > len(shown):
            lines.append(f"- ... and {len(self.problems) - len(shown)} more")
        lines.append(_allowed_summary())
        return "\n".join(lines)

    def to_dict(self) -> dict:
        return {"problems": [dataclasses.asdict(p) for p in self.problems], "cacheable": self.cacheable}

    @classmethod
    def from_dict(cls, d: dict) -> "RewardCompileError":
        return cls([Problem(**p) for p in d["problems"]], cacheable=d.get("cacheable", True))


# --- static check -------------------------------------------------------------------------------------

_STATEMENTS = (
    ast.FunctionDef,
    ast.Return,
    ast.Assign,
    ast.AugAssign,
    ast.AnnAssign,
    ast.For,
    ast.If,
    ast.Expr,
    ast.Pass,
    ast.Break,
    ast.Continue,
)
_EXPRESSIONS = (
    ast.BoolOp,
    ast.NamedExpr,
    ast.BinOp,
    ast.UnaryOp,
    ast.Lambda,
    ast.IfExp,
    ast.Dict,
    ast.ListComp,
    ast.DictComp,
    ast.GeneratorExp,
    ast.Compare,
    ast.Call,
    ast.FormattedValue,
    ast.JoinedStr,
    ast.Constant,
    ast.Attribute,
    ast.Subscript,
    ast.Starred,
    ast.Name,
    ast.List,
    ast.Tuple,
    ast.Slice,
)
_OTHER = (
    ast.Module,
    ast.arguments,
    ast.arg,
    ast.keyword,
    ast.comprehension,
    ast.Load,
    ast.Store,
    ast.operator,
    ast.unaryop,
    ast.cmpop,
    ast.boolop,
)
_DISALLOWED_NODE_REASONS = {
    ast.While: (
        "while loops are not allowed",
        "loop with `for i in range(4):` (a constant bound of at most 64), or use jnp array operations",
    ),
    ast.With: ("`with` blocks are not allowed", "remove the `with` block"),
    ast.Try: ("try/except is not allowed", "remove it; guard numerics with jnp.where / jnp.maximum instead"),
    ast.ClassDef: ("classes are not allowed", "write plain functions"),
    ast.Global: ("`global` is not allowed", "pass values as arguments"),
    ast.Nonlocal: ("`nonlocal` is not allowed", "return values instead"),
    ast.Delete: ("`del` is not allowed", "just stop using the name"),
    ast.Raise: ("`raise` is not allowed", "return finite values instead"),
    ast.Assert: ("`assert` is not allowed", "remove it"),
    ast.Yield: ("generators (`yield`) are not allowed", "return arrays"),
    ast.YieldFrom: ("generators (`yield from`) are not allowed", "return arrays"),
    ast.Await: ("async code is not allowed", "write plain functions"),
    ast.AsyncFunctionDef: ("async functions are not allowed", "write plain functions"),
    ast.AsyncFor: ("async loops are not allowed", "use `for i in range(4):`"),
    ast.AsyncWith: ("async blocks are not allowed", "remove it"),
    ast.Set: ("set literals are not allowed", "use a tuple"),
    ast.SetComp: ("set comprehensions are not allowed", "use a list comprehension"),
    ast.Match: ("`match` statements are not allowed", "use if/elif or jnp.where"),
}
_LOOP_HINT = (
    "loop over `range(<constant>)`, a literal tuple/list, a module-level constant tuple, "
    "zip/enumerate of those, or `d.items()` of a dict; at most 64 iterations"
)


class _NotConstant(Exception):
    pass


@dataclasses.dataclass
class CheckedSource:
    """A reward source that passed the static check: the code and its (rewritten) AST."""

    code: str
    tree: ast.Module
    digest: str


def _is_dunder(name: str | None) -> bool:
    return bool(name) and name.startswith("__")


class _Checker(ast.NodeVisitor):
    """Walks a reward AST and collects every violation of the whitelist (executes nothing)."""

    def __init__(self, code: str, tree: ast.Module):
        self.lines = code.splitlines()
        self.tree = tree
        self.problems: list[Problem] = []
        self.bound = self._bound_names(tree)
        self.module_constants = self._module_constants(tree)
        self.param_names = {
            a.arg
            for node in ast.walk(tree)
            if isinstance(node, (ast.FunctionDef, ast.Lambda))
            for a in (*node.args.posonlyargs, *node.args.args, *node.args.kwonlyargs)
        }
        self.loop_counts: list[int] = []
        self.ok_range_calls: set[int] = set()
        self.reported: set[tuple] = set()

    # -- helpers --
    def code_at(self, node) -> str:
        seg = ast.get_source_segment("\n".join(self.lines), node) if hasattr(node, "lineno") else None
        if seg is None and getattr(node, "lineno", None):
            seg = self.lines[node.lineno - 1].strip()
        seg = (seg or "").strip().splitlines()[0] if seg else ""
        return seg if len(seg) <= 80 else seg[:77] + "..."

    def fail(self, node, reason: str, hint: str = "", code: str | None = None):
        line = getattr(node, "lineno", None)
        key = (line, reason)
        if key in self.reported:
            return
        self.reported.add(key)
        self.problems.append(
            Problem(reason=reason, line=line, code=self.code_at(node) if code is None else code, hint=hint)
        )

    @staticmethod
    def _bound_names(tree) -> set[str]:
        names = set()
        for node in ast.walk(tree):
            if isinstance(node, ast.Name) and isinstance(node.ctx, ast.Store):
                names.add(node.id)
            elif isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                names.add(node.name)
            elif isinstance(node, ast.arg):
                names.add(node.arg)
        return names

    def _module_constants(self, tree) -> dict[str, Any]:
        """Names assigned exactly once in the whole source, at module level, to a constant."""
        store_counts: dict[str, int] = {}
        for node in ast.walk(tree):
            if isinstance(node, ast.Name) and isinstance(node.ctx, ast.Store):
                store_counts[node.id] = store_counts.get(node.id, 0) + 1
        consts: dict[str, Any] = {}
        for stmt in tree.body:
            if (
                isinstance(stmt, ast.Assign)
                and len(stmt.targets) == 1
                and isinstance(stmt.targets[0], ast.Name)
            ):
                name = stmt.targets[0].id
                if store_counts.get(name) == 1:
                    try:
                        consts[name] = self.const_value(stmt.value, consts)
                    except _NotConstant:
                        pass
        return consts

    def const_value(self, node, consts=None):
        """Evaluate a constant expression without executing code; raise _NotConstant otherwise."""
        consts = self.module_constants if consts is None else consts
        if (
            isinstance(node, ast.Constant)
            and isinstance(node.value, (int, float, bool, str))
            or (isinstance(node, ast.Constant) and node.value is None)
        ):
            return node.value
        if isinstance(node, ast.Name) and node.id in consts:
            return consts[node.id]
        if isinstance(node, (ast.Tuple, ast.List)):
            return tuple(self.const_value(e, consts) for e in node.elts)
        if isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.USub, ast.UAdd)):
            v = self.const_value(node.operand, consts)
            if isinstance(v, (int, float)):
                return -v if isinstance(node.op, ast.USub) else v
        if isinstance(node, ast.BinOp) and isinstance(
            node.op, (ast.Add, ast.Sub, ast.Mult, ast.Div, ast.FloorDiv, ast.Mod, ast.Pow)
        ):
            a, b = self.const_value(node.left, consts), self.const_value(node.right, consts)
            if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in (a, b)):
                raise _NotConstant
            if isinstance(node.op, ast.Pow) and abs(b) > MAX_CONST_EXPONENT:
                raise _NotConstant
            if abs(a) > 1e100 or abs(b) > 1e100:
                raise _NotConstant
            try:
                op = {
                    ast.Add: lambda x, y: x + y,
                    ast.Sub: lambda x, y: x - y,
                    ast.Mult: lambda x, y: x * y,
                    ast.Div: lambda x, y: x / y,
                    ast.FloorDiv: lambda x, y: x // y,
                    ast.Mod: lambda x, y: x % y,
                    ast.Pow: lambda x, y: x**y,
                }[type(node.op)]
                return op(a, b)
            except (ArithmeticError, ValueError):
                raise _NotConstant from None
        raise _NotConstant

    # -- generic dispatch --
    def generic_visit(self, node):
        if isinstance(node, (_STATEMENTS + _EXPRESSIONS + _OTHER)):
            return super().generic_visit(node)
        reason, hint = _DISALLOWED_NODE_REASONS.get(
            type(node), (f"`{type(node).__name__}` syntax is not allowed in reward code", "")
        )
        self.fail(node, reason, hint)

    def check(self) -> list[Problem]:
        self.check_module_level()
        self.check_entry_point()
        self.visit(self.tree)
        self.check_recursion()
        return sorted(self.problems, key=lambda p: p.line or 0)

    # -- module structure --
    def check_module_level(self):
        for stmt in self.tree.body:
            if isinstance(stmt, ast.FunctionDef):
                continue
            if isinstance(stmt, (ast.Import, ast.ImportFrom)):
                continue  # reported by visit_Import*
            if (
                isinstance(stmt, ast.Expr)
                and isinstance(stmt.value, ast.Constant)
                and isinstance(stmt.value.value, str)
            ):
                continue  # docstring / comment string
            if isinstance(stmt, ast.Pass):
                continue
            if (
                isinstance(stmt, (ast.Assign, ast.AnnAssign))
                and stmt.value is not None
                and self.is_module_constant_expr(stmt.value)
            ):
                continue
            if isinstance(stmt, tuple(_DISALLOWED_NODE_REASONS)):
                continue  # reported by generic_visit with a specific reason
            self.fail(
                stmt,
                "at module level only constants, function definitions and `import jax.numpy as jnp` "
                "are allowed",
                "move computations into compute_reward(s); module constants may be numbers, strings, "
                "tuples/lists/dicts of them, or jnp.array(<literal>)",
            )

    def is_module_constant_expr(self, node) -> bool:
        if isinstance(node, ast.Constant):
            return True
        if isinstance(node, ast.Name):
            return True  # another module-level name; checked by visit_Name
        if isinstance(node, (ast.Tuple, ast.List)):
            return all(self.is_module_constant_expr(e) for e in node.elts)
        if isinstance(node, ast.Dict):
            return all(k is not None and self.is_module_constant_expr(k) for k in node.keys) and all(
                self.is_module_constant_expr(v) for v in node.values
            )
        if isinstance(node, ast.UnaryOp):
            return self.is_module_constant_expr(node.operand)
        if isinstance(node, ast.BinOp):
            return self.is_module_constant_expr(node.left) and self.is_module_constant_expr(node.right)
        if (
            isinstance(node, ast.Call)
            and isinstance(node.func, ast.Attribute)
            and isinstance(node.func.value, ast.Name)
            and node.func.value.id == "jnp"
            and node.func.attr in ("array", "asarray", "float32", "int32")
        ):
            return all(self.is_module_constant_expr(a) for a in node.args) and all(
                self.is_module_constant_expr(k.value) for k in node.keywords
            )
        if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id == "jnp":
            return True  # jnp.pi, jnp.float32 ...
        if isinstance(node, ast.Lambda):
            return True  # a function definition; its body is checked like any other code
        return False

    def check_entry_point(self):
        defs = [s for s in self.tree.body if isinstance(s, ast.FunctionDef) and s.name == "compute_reward"]
        if not defs:
            nested = [
                n
                for n in ast.walk(self.tree)
                if isinstance(n, ast.FunctionDef) and n.name == "compute_reward"
            ]
            hint = (
                "define it at the top level (not inside another function or class)"
                if nested
                else "define `def compute_reward(s):` that returns (total, components)"
            )
            self.problems.append(
                Problem("no top-level function `compute_reward(s)` is defined", None, "", hint)
            )
            return
        if len(defs) > 1:
            self.fail(defs[1], "compute_reward is defined more than once", "keep a single definition")
        fn = defs[0]
        a = fn.args
        if len(a.posonlyargs) + len(a.args) != 1 or a.vararg or a.kwarg or a.kwonlyargs:
            self.fail(
                fn,
                "compute_reward must take exactly one argument, the RewardState batch `s`",
                "write `def compute_reward(s):` and read everything from s",
            )

    # -- statements --
    def visit_Import(self, node):
        ok = len(node.names) == 1 and node.names[0].name == "jax.numpy" and node.names[0].asname == "jnp"
        if not ok:
            self.fail(
                node,
                "imports are not allowed",
                "remove it: jnp and the helpers are already defined "
                "(only `import jax.numpy as jnp` is accepted, as a no-op)",
            )

    def visit_ImportFrom(self, node):
        ok = (
            node.module == "jax"
            and len(node.names) == 1
            and node.names[0].name == "numpy"
            and node.names[0].asname == "jnp"
            and not node.level
        )
        if not ok:
            self.fail(node, "imports are not allowed", "remove it: jnp and the helpers are already defined")

    def visit_FunctionDef(self, node):
        if _is_dunder(node.name):
            self.fail(node, f"function name `{node.name}` starts with `__`", "use a plain name")
        if node.name in PROTECTED_NAMES:
            self.fail(node, f"`{node.name}` is a built-in name and cannot be redefined", "pick another name")
        if node.decorator_list:
            self.fail(
                node.decorator_list[0],
                "decorators are not allowed",
                "remove it: the system jits the reward itself",
            )
        self.visit(node.args)
        for stmt in node.body:
            self.visit(stmt)

    def visit_arg(self, node):
        if _is_dunder(node.arg):
            self.fail(node, f"argument name `{node.arg}` starts with `__`", "use a plain name")
        if node.arg in PROTECTED_NAMES:
            self.fail(node, f"argument `{node.arg}` shadows a built-in name", "rename it")

    def visit_For(self, node):
        count = self.loop_iterations(node.iter)
        self.visit(node.target)
        self.push_loop(node, count)
        for stmt in (*node.body, *node.orelse):
            self.visit(stmt)
        self.loop_counts.pop()

    def push_loop(self, node, count):
        total = math.prod(self.loop_counts) * max(count, 1)
        if total > MAX_NESTED_ITERATIONS:
            self.fail(
                node,
                f"nested loops run {total} iterations in total (limit {MAX_NESTED_ITERATIONS})",
                "vectorise with jnp over the feet/joint axes instead of looping",
            )
        self.loop_counts.append(max(count, 1))

    def visit_comprehension_node(self, node, elements):
        pushed = 0
        for gen in node.generators:
            if gen.is_async:
                self.fail(node, "async comprehensions are not allowed")
            count = self.loop_iterations(gen.iter)
            self.visit(gen.target)
            self.push_loop(node, count)
            pushed += 1
            for cond in gen.ifs:
                self.visit(cond)
        for e in elements:
            self.visit(e)
        for _ in range(pushed):
            self.loop_counts.pop()

    def visit_ListComp(self, node):
        self.visit_comprehension_node(node, [node.elt])

    def visit_GeneratorExp(self, node):
        self.visit_comprehension_node(node, [node.elt])

    def visit_DictComp(self, node):
        self.visit_comprehension_node(node, [node.key, node.value])

    def loop_iterations(self, it) -> int:
        """Number of iterations of an allowed loop iterable; records a problem otherwise."""
        if (
            isinstance(it, ast.Call)
            and isinstance(it.func, ast.Name)
            and it.func.id == "range"
            and not it.keywords
        ):
            try:
                args = [self.const_value(a) for a in it.args]
                if (
                    not all(isinstance(a, int) and not isinstance(a, bool) for a in args)
                    or not 1 <= len(args) <= 3
                ):
                    raise _NotConstant
                n = len(range(*args))
            except (_NotConstant, ValueError):
                self.fail(it, "range() bounds must be integer constants", "e.g. `for i in range(4):`")
                return 1
            self.ok_range_calls.add(id(it))
            if n > MAX_LOOP_ITERATIONS:
                self.fail(
                    it,
                    f"this loop runs {n} iterations (limit {MAX_LOOP_ITERATIONS})",
                    "vectorise with jnp instead",
                )
            return n
        if isinstance(it, (ast.Tuple, ast.List)):
            self.visit(it)
            if len(it.elts) > MAX_LOOP_ITERATIONS:
                self.fail(it, f"loop over {len(it.elts)} items (limit {MAX_LOOP_ITERATIONS})")
            return len(it.elts)
        if isinstance(it, ast.Name) and isinstance(self.module_constants.get(it.id), tuple):
            n = len(self.module_constants[it.id])
            if n > MAX_LOOP_ITERATIONS:
                self.fail(it, f"loop over {n} items (limit {MAX_LOOP_ITERATIONS})")
            return n
        if (
            isinstance(it, ast.Call)
            and isinstance(it.func, ast.Name)
            and it.func.id in ("zip", "enumerate")
            and it.args
            and not it.keywords
        ):
            counts = [self.loop_iterations(a) for a in it.args]
            return min(counts) if it.func.id == "zip" else counts[0]
        if (
            isinstance(it, ast.Call)
            and isinstance(it.func, ast.Attribute)
            and it.func.attr in ("items", "keys", "values")
            and not it.args
            and not it.keywords
        ):
            self.visit(it.func.value)
            return MAX_LOOP_ITERATIONS  # a dict is bounded by the (bounded) code that built it
        self.fail(it, "loops may only run over constant, small iterables", _LOOP_HINT)
        self.visit(it)
        return 1

    # -- expressions --
    def visit_Name(self, node):
        name = node.id
        if _is_dunder(name):
            self.fail(node, f"names starting with `__` are not allowed (`{name}`)", "use plain names")
            return
        if isinstance(node.ctx, ast.Store):
            if name in PROTECTED_NAMES:
                self.fail(
                    node,
                    f"`{name}` is a built-in name and cannot be reassigned",
                    "pick another variable name",
                )
            return
        if name in PROTECTED_NAMES or name in self.bound:
            return
        if name in _FORBIDDEN_CALLS:
            self.fail(
                node,
                f"`{name}` is not available in reward code",
                "use jnp array operations and the fields of s",
            )
            return
        hint = _NAME_HINTS.get(name)
        if hint is None:
            close = difflib.get_close_matches(name, [*PROTECTED_NAMES, *self.bound], n=1)
            hint = (
                f"did you mean `{close[0]}`?"
                if close
                else "define it first, or use jnp / the helpers / the fields of s"
            )
        self.fail(node, f"unknown name `{name}`", hint)

    def visit_Attribute(self, node):
        attr = node.attr
        if attr.startswith("_"):
            self.fail(
                node,
                f"attributes starting with `_` are not allowed (`.{attr}`)",
                "only RewardState fields (s.<field>), jnp functions and array methods like .shape/.astype "
                "are allowed",
            )
            return
        if isinstance(node.ctx, ast.Store):
            self.fail(
                node,
                "assigning to attributes is not allowed",
                "RewardState and jnp are read-only; use local variables",
            )
            return
        path = self.jnp_path(node)
        if path is not None:
            if path not in JNP_PATHS:
                close = difflib.get_close_matches(path, sorted(JNP_PATHS), n=1)
                hint = f"did you mean `jnp.{close[0]}`?" if close else "use another jnp function"
                self.fail(
                    node,
                    f"`jnp.{path}` is not in the allowed jnp subset",
                    hint + f"; allowed: {', '.join(sorted(JNP_PATHS))}",
                )
            return
        if attr in _FIELDS or attr in ARRAY_ATTRIBUTES:
            self.visit(node.value)
            return
        base_is_state = isinstance(node.value, ast.Name) and node.value.id in self.param_names
        close = difflib.get_close_matches(attr, FIELD_NAMES, n=3, cutoff=0.5 if base_is_state else 0.8)
        if base_is_state or close:
            suggestion = (" Did you mean " + " or ".join(f"`{c}`" for c in close) + "?") if close else ""
            self.fail(
                node,
                f"RewardState has no field `{attr}`.{suggestion} Its fields are: {', '.join(FIELD_NAMES)}",
                "read only these fields (see `maroesl reward-doc` for shapes and units)",
            )
        else:
            self.fail(
                node,
                f"attribute `.{attr}` is not allowed",
                "attributes are allowed only as s.<field>, jnp.<function> and the array attributes "
                + ", ".join(sorted(ARRAY_ATTRIBUTES)),
            )
        self.visit(node.value)

    def jnp_path(self, node) -> str | None:
        """'exp' for jnp.exp, 'linalg.norm' for jnp.linalg.norm; None when not rooted at jnp."""
        parts = []
        while isinstance(node, ast.Attribute):
            parts.append(node.attr)
            node = node.value
        if isinstance(node, ast.Name) and node.id == "jnp":
            return ".".join(reversed(parts))
        return None

    def visit_Call(self, node):
        func = node.func
        if isinstance(func, ast.Name) and func.id == "range" and id(node) not in self.ok_range_calls:
            self.fail(node, "range() may only be used as a loop bound", "write `for i in range(4):`")
        for kw in node.keywords:
            if _is_dunder(kw.arg):
                self.fail(node, f"keyword `{kw.arg}` starts with `__`")
        self.generic_visit(node)

    def check_operator(self, node, op, right):
        """The checks that `a OP b` and `a OP= b` share."""
        if isinstance(op, (ast.LShift, ast.RShift)):
            self.fail(node, "bit shifts are not allowed", "use arithmetic with jnp")
        if isinstance(op, ast.Pow):
            self.check_exponent(node, right)

    def visit_BinOp(self, node):
        self.check_operator(node, node.op, node.right)
        if isinstance(node.op, ast.Mult):
            self.check_repetition(node, node.left, node.right)
        if (
            isinstance(node.op, ast.Mod)
            and isinstance(node.left, ast.Constant)
            and isinstance(node.left.value, str)
            and self.big_format_number(node.left.value)
        ):
            self.fail(
                node,
                "%-format strings may not use `*` or widths above 100",
                'use a plain string or f"{x:.3f}"',
            )
        self.generic_visit(node)

    def visit_AugAssign(self, node):
        self.check_operator(node, node.op, node.value)
        self.generic_visit(node)

    def check_exponent(self, node, exponent):
        try:
            e = self.const_value(exponent)
            if not isinstance(e, (int, float)) or isinstance(e, bool) or abs(e) > MAX_CONST_EXPONENT:
                raise _NotConstant
        except _NotConstant:
            self.fail(
                node,
                f"`**` needs a numeric constant exponent of at most {MAX_CONST_EXPONENT} in size",
                "write x ** 2 / jnp.square(x), or jnp.power(x, y) for array exponents",
            )

    def check_repetition(self, node, left, right):
        for seq, other in ((left, right), (right, left)):
            if isinstance(seq, (ast.List, ast.Tuple, ast.ListComp)) or (
                isinstance(seq, ast.Constant) and isinstance(seq.value, str)
            ):
                try:
                    n = self.const_value(other)
                    if not isinstance(n, int) or n > MAX_SEQUENCE_REPEAT:
                        raise _NotConstant
                except _NotConstant:
                    self.fail(
                        node,
                        f"sequence repetition needs a constant count of at most {MAX_SEQUENCE_REPEAT}",
                        "build arrays with jnp.zeros / jnp.ones / jnp.full instead",
                    )

    def visit_Constant(self, node):
        if isinstance(node.value, (bytes, complex)):
            self.fail(node, f"{type(node.value).__name__} constants are not allowed")

    def visit_FormattedValue(self, node):
        # A computed or huge format width ("{x:>{10**9}}") would allocate a giant string.
        if node.format_spec is not None:
            for part in node.format_spec.values:
                if not isinstance(part, ast.Constant) or self.big_format_number(str(part.value)):
                    self.fail(
                        node,
                        "f-string format specs must be short constants",
                        'e.g. f"{x:.3f}" or f"foot_{i}"',
                    )
        self.visit(node.value)

    @staticmethod
    def big_format_number(spec: str) -> bool:
        return "*" in spec or any(int(d) > 100 for d in re.findall(r"\d+", spec))

    def visit_Lambda(self, node):
        self.visit(node.args)
        self.visit(node.body)

    # -- recursion --
    def check_recursion(self):
        funcs: dict[str, ast.AST] = {}
        for node in ast.walk(self.tree):
            if isinstance(node, ast.FunctionDef):
                funcs[node.name] = node
            elif isinstance(node, ast.Assign) and isinstance(node.value, ast.Lambda):
                for t in node.targets:
                    if isinstance(t, ast.Name):
                        funcs[t.id] = node.value
        calls = {
            name: {
                c.func.id
                for c in ast.walk(body)
                if isinstance(c, ast.Call) and isinstance(c.func, ast.Name) and c.func.id in funcs
            }
            for name, body in funcs.items()
        }
        state: dict[str, int] = {}

        def dfs(name, path):
            state[name] = 1
            for callee in sorted(calls[name]):
                if state.get(callee) == 1:
                    cycle = path[path.index(callee) :] + [callee] if callee in path else [name, callee]
                    self.fail(
                        funcs[callee],
                        "recursion is not allowed (" + " -> ".join(cycle) + ")",
                        "write the computation without calling a function from itself",
                    )
                elif callee not in state:
                    dfs(callee, path + [callee])
            state[name] = 2

        for name in funcs:
            if name not in state:
                dfs(name, [name])


class _Rewriter(ast.NodeTransformer):
    """Drop what must not run: annotations (they would evaluate arbitrary names at def time) and the
    no-op `import jax.numpy as jnp`."""

    def visit_Import(self, node):
        return ast.copy_location(ast.Pass(), node)

    def visit_ImportFrom(self, node):
        return ast.copy_location(ast.Pass(), node)

    def visit_arg(self, node):
        node.annotation = None
        return node

    def visit_FunctionDef(self, node):
        node.returns = None
        self.generic_visit(node)
        return node

    def visit_AnnAssign(self, node):
        if node.value is None:
            return ast.Pass()
        return ast.copy_location(ast.Assign(targets=[node.target], value=node.value), node)


def check_code(code: str) -> CheckedSource:
    """Parse and statically check reward code (already extracted). Raises RewardCompileError;
    executes nothing."""
    if len(code) > MAX_SOURCE_CHARS:
        raise RewardCompileError(
            Problem(
                f"reward code is {len(code)} characters long (limit {MAX_SOURCE_CHARS})",
                hint="write a shorter reward",
            )
        )
    try:
        tree = ast.parse(code, filename="<reward>", mode="exec")
    except SyntaxError as e:
        raise RewardCompileError(
            Problem(f"syntax error: {e.msg}", e.lineno, (e.text or "").strip()[:80], "fix the Python syntax")
        ) from None
    except (ValueError, RecursionError, MemoryError) as e:
        raise RewardCompileError(
            Problem(f"the code cannot be parsed ({type(e).__name__})", hint="simplify it")
        ) from None
    try:
        problems = _Checker(code, tree).check()
    except RecursionError:
        raise RewardCompileError(
            Problem("the code is nested too deeply to check", hint="write flatter expressions")
        ) from None
    if problems:
        raise RewardCompileError(problems)
    tree = ast.fix_missing_locations(_Rewriter().visit(tree))
    return CheckedSource(code=code, tree=tree, digest=source_digest(code))


def source_digest(code: str) -> str:
    return hashlib.sha256(code.encode("utf-8")).hexdigest()
