"""Shape rules for the package source, read with `ast`: no function longer than MAX_FUNCTION_LINES
(nested functions and methods included), and no import of mujoco.mjx's private modules."""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE_DIR = Path(__file__).resolve().parents[1] / "maroesl_jax"
MAX_FUNCTION_LINES = 80
# file: private mjx names it may import, each with a comment there saying why.
PRIVATE_MJX_ALLOWED = {"env/go2.py": {"mujoco.mjx._src.support.contact_force_dim"}}


def _sources():
    for path in sorted(PACKAGE_DIR.rglob("*.py")):
        yield path.relative_to(PACKAGE_DIR), ast.parse(path.read_text(encoding="utf-8"), filename=str(path))


def function_lengths() -> list[tuple[int, str]]:
    """(lines, "file:line name") of every function and method."""
    out = []
    for rel, tree in _sources():
        for node in ast.walk(tree):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                out.append((node.end_lineno - node.lineno + 1, f"{rel}:{node.lineno} {node.name}"))
    return out


def private_mjx_imports() -> dict[str, set[str]]:
    """{file: the mujoco.mjx._src modules or names it imports}."""
    out: dict[str, set[str]] = {}
    for rel, tree in _sources():
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                names = {a.name for a in node.names}
            elif isinstance(node, ast.ImportFrom) and node.module:
                names = {f"{node.module}.{a.name}" for a in node.names}
            else:
                continue
            private = {n for n in names if n.startswith("mujoco.mjx._src")}
            if private:
                out.setdefault(rel.as_posix(), set()).update(private)
    return out


def test_the_walk_sees_functions_and_methods():
    found = {name.split()[-1] for _, name in function_lengths()}
    assert {"make_train", "iteration", "run", "_exchange", "go2_xml"} <= found


def test_no_function_is_longer_than_the_limit():
    long = sorted((n, where) for n, where in function_lengths() if n > MAX_FUNCTION_LINES)
    assert not long, (
        f"functions over {MAX_FUNCTION_LINES} lines (split them into named pieces):\n"
        + "\n".join(f"  {where}: {n} lines" for n, where in long)
    )


def test_no_private_mjx_imports_beyond_the_allowed_ones():
    extra = {f: names - PRIVATE_MJX_ALLOWED.get(f, set()) for f, names in private_mjx_imports().items()}
    extra = {f: sorted(names) for f, names in extra.items() if names}
    assert not extra, f"imports of mujoco.mjx._src (use mujoco.mjx's public API): {extra}"
