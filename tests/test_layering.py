"""The package's import graph: no cycles between modules, and no package imports a higher layer.

The graph is read from the source with `ast`: every `import maroesl_jax...` and `from maroesl_jax...
import ...`, at module level and inside functions (a deferred import is still a dependency).
Imports by a computed name (cli.py's COMMAND_MODULES, rewards/__init__.py's lazy exports) are not
seen; both load modules of the top layer or of their own package.
"""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = "maroesl_jax"
PACKAGE_DIR = Path(__file__).resolve().parents[1] / PACKAGE

# Small helpers at the bottom: any module may import them, and they import no other part of the
# package except each other.
HELPERS = {"fileio", "treeutil", "progress", "compile_cache", "compile_clock", "gait", "sharding", "ranks"}

# The layers, bottom up: which other packages (or top-level modules) each may import, besides
# HELPERS and itself. A module's package is the first name after `maroesl_jax.`.
MAY_IMPORT = {
    PACKAGE: set(),  # maroesl_jax/__init__.py: the version
    "roles": set(),  # what the designer and the judge exchange with the rest
    "video": set(),  # footage in; no robot model
    "env": set(),  # the Go2 model, its MJX env, its kinematic reference gait
    "rewards": {"env"},
    "ppo": {"env", "rewards"},
    "iql": {"rewards", "ppo"},
    "design": {"env", "rewards", "roles"},
    "evaluation": {"roles", "env", "rewards", "ppo", "video"},
    "pipeline": {PACKAGE, "roles", "video", "env", "rewards", "ppo", "iql", "design", "evaluation"},
    "cli": {PACKAGE},  # and every package's `commands` module, by name
    "__main__": {"cli"},
}


def module_files(package_dir: Path = PACKAGE_DIR) -> dict[str, Path]:
    """{dotted module name: file}; a package is named by its __init__.py."""
    out = {}
    for path in sorted(package_dir.rglob("*.py")):
        parts = list(path.relative_to(package_dir.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        out[".".join(parts)] = path
    return out


def _known(name: str, modules) -> str | None:
    """The longest prefix of `name` that is one of our modules (an imported name belongs to it)."""
    parts = name.split(".")
    while parts and ".".join(parts) not in modules:
        parts.pop()
    return ".".join(parts) or None


def _imported_modules(node: ast.AST, module: str, is_package: bool, modules) -> set[str]:
    """Our modules that an import statement in `module` loads (empty for other statements)."""
    if isinstance(node, ast.Import):
        return {_known(alias.name, modules) for alias in node.names} - {None}
    if not isinstance(node, ast.ImportFrom):
        return set()
    base = node.module or ""
    if node.level:  # relative: from the module's own package, one level up per extra dot
        here = module.split(".") if is_package else module.split(".")[:-1]
        base = ".".join(here[: len(here) - (node.level - 1)] + ([node.module] if node.module else []))
    # `from a import b` loads module a.b when there is one, else it takes the name b from module a.
    found = {
        f"{base}.{alias.name}" if f"{base}.{alias.name}" in modules else _known(base, modules)
        for alias in node.names
    }
    return found - {None}


def import_graph(package_dir: Path = PACKAGE_DIR) -> dict[str, dict[str, int]]:
    """{module: {imported module: line of the first such import}}, our modules only."""
    modules = module_files(package_dir)
    graph = {}
    for module, path in modules.items():
        is_package = path.name == "__init__.py"
        edges = graph.setdefault(module, {})
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), filename=str(path))):
            for target in sorted(_imported_modules(node, module, is_package, modules) - {module}):
                edges[target] = min(edges.get(target, node.lineno), node.lineno)
    return graph


def find_cycle(graph: dict[str, dict[str, int]]) -> list[str] | None:
    """One cycle [a, b, ..., a] of the graph, or None."""
    state: dict[str, str] = {}  # "open" while on the DFS path, "done" after
    path: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = "open"
        path.append(node)
        for nxt in sorted(graph.get(node, {})):
            if state.get(nxt) == "open":
                return path[path.index(nxt) :] + [nxt]
            if nxt not in state:
                found = visit(nxt)
                if found:
                    return found
        path.pop()
        state[node] = "done"
        return None

    for start in sorted(graph):
        if start not in state:
            found = visit(start)
            if found:
                return found
    return None


def layer_of(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else parts[0]


def _described(cycle: list[str], graph) -> str:
    return " -> ".join(f"{a} (line {graph[a][b]})" for a, b in zip(cycle, cycle[1:])) + f" -> {cycle[-1]}"


def test_the_graph_sees_module_level_and_function_level_imports():
    graph = import_graph()
    assert "maroesl_jax.rewards.checker" in graph["maroesl_jax.rewards.compiler"]  # module level
    assert "maroesl_jax.rewards.dynamic_checks" in graph["maroesl_jax.rewards.worker"]  # inside _serve
    assert (
        "maroesl_jax.evaluation.demo_clips" in graph["maroesl_jax.evaluation.keypoints"]
    )  # inside a function
    assert "maroesl_jax.env.constants" in graph["maroesl_jax.env.go2_model"]  # `from pkg import module`


def test_the_cycle_finder_reports_a_cycle():
    graph = {"a": {"b": 3}, "b": {"c": 5}, "c": {"a": 7}, "d": {"a": 1}}
    assert find_cycle(graph) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b": 1}, "b": {}}) is None


def test_no_import_cycles_between_modules():
    graph = import_graph()
    cycle = find_cycle(graph)
    assert cycle is None, f"import cycle: {_described(cycle, graph)}"


def test_every_package_has_a_place_in_the_layers():
    layers = {layer_of(m) for m in import_graph()}
    assert layers - HELPERS - set(MAY_IMPORT) == set(), "add new packages to MAY_IMPORT (or HELPERS)"


def test_the_stated_layers_have_no_cycle():
    stated = {name: dict.fromkeys(allowed, 0) for name, allowed in MAY_IMPORT.items()}
    assert find_cycle(stated) is None


def test_no_module_imports_a_higher_layer():
    wrong = []
    for module, edges in sorted(import_graph().items()):
        here = layer_of(module)
        allowed = HELPERS if here in HELPERS else HELPERS | MAY_IMPORT.get(here, set())
        for target, line in sorted(edges.items()):
            there = layer_of(target)
            if there != here and there not in allowed:
                wrong.append(f"{module} (line {line}) imports {target}: {here} may not import {there}")
    assert not wrong, "imports against the layering:\n" + "\n".join(wrong)
