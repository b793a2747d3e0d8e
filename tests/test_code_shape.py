"""Shape rules for the package source, read with `ast`: no function longer than MAX_FUNCTION_LINES
(nested functions and methods included), and no import of mujoco.mjx's private modules; and the
tests use the package's public names only (no `_private` maroesl_jax name imported or read)."""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE_DIR = Path(__file__).resolve().parents[1] / "maroesl_jax"
TESTS_DIR = Path(__file__).resolve().parent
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


def _private(name: str) -> bool:
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


def _is_package(module: str | None) -> bool:
    return module is not None and (module == "maroesl_jax" or module.startswith("maroesl_jax."))


def private_package_uses(tree: ast.Module) -> list[tuple[int, str]]:
    """(line, name) of every `_private` maroesl_jax name a module imports (`from maroesl_jax.x import _y`)
    or reads as an attribute of a name its imports of maroesl_jax bind (`X._y`, `maroesl_jax.x._y`)."""
    bound: set[str] = set()
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                if _is_package(a.name):
                    bound.add(a.asname or a.name.split(".")[0])
                    out += [(node.lineno, a.name) for part in a.name.split(".") if _private(part)]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and _is_package(node.module):
            out += [(node.lineno, node.module) for part in node.module.split(".") if _private(part)]
            for a in node.names:
                bound.add(a.asname or a.name)
                if _private(a.name):
                    out.append((node.lineno, f"{node.module}.{a.name}"))
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and _private(node.attr):
            root = node.value
            while isinstance(root, ast.Attribute):
                root = root.value
            if isinstance(root, ast.Name) and root.id in bound:
                out.append((node.lineno, f"{ast.unparse(node.value)}.{node.attr}"))
    return sorted(set(out))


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


def test_the_private_name_walk_sees_imports_and_attributes():
    src = (
        "import maroesl_jax.env.go2\nimport maroesl_jax.env.go2 as G\nfrom maroesl_jax.env import go2 as g, _h\n"
        "from os import path\ng._a(); G._b; maroesl_jax.env.go2._c(); path._d; g.__name__; g.public()\n"
    )
    found = {name for _, name in private_package_uses(ast.parse(src))}
    assert found == {"maroesl_jax.env._h", "g._a", "G._b", "maroesl_jax.env.go2._c"}


def test_tests_use_only_public_package_names():
    uses = {
        path.name: [f"{line}: {name}" for line, name in found]
        for path in sorted(TESTS_DIR.glob("*.py"))
        if (found := private_package_uses(ast.parse(path.read_text(encoding="utf-8"), filename=str(path))))
    }
    assert not uses, (
        "tests reach private maroesl_jax names (test through the public function, or make the name public):\n"
        + "\n".join(f"  {f}: {', '.join(u)}" for f, u in uses.items())
    )
