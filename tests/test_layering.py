"""The package's layering contract, read from the source: no import circle, and each layer imports only below it.

Every import counts, at module level or inside a function (a lazy import is still a dependency). Layers, from the
bottom: the task (``sim``, with ``devices``); what is built on one episode or batch of them (``configs``, ``envs``,
``agents``, ``feedback``); the loop (``rlhf``); recording (``tracking``); what reads records or settings back
(``study``, ``checks``); the composition of a job (``experiment``); and what the benchmarks measure, jobs as
``experiment`` composes them included (``benchmarks``).
"""

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "bridge"
LAYERS = [{"sim", "devices", "cluster", "rules"}, {"envs", "agents", "feedback"}, {"rlhf"}, {"tracking"},
          {"study", "checks", "configs"}, {"experiment"}, {"benchmarks"}]


def module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imports() -> dict[str, set[str]]:
    """Module → the modules of this package it imports (``from bridge.x import y`` is ``bridge.x.y`` when that
    is a module, else ``bridge.x``)."""
    modules = {module_name(p) for p in PACKAGE.rglob("*.py")}
    graph = {}
    for path in PACKAGE.rglob("*.py"):
        found = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                found |= {a.name for a in node.names if a.name.startswith("bridge")}
            elif isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("bridge"):
                found |= {f"{node.module}.{a.name}" if f"{node.module}.{a.name}" in modules else node.module
                          for a in node.names}
        graph[module_name(path)] = {m for m in found if m in modules} - {module_name(path)}
    return graph


def top(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else parts[0]


def layer(package: str) -> int:
    return next(i for i, names in enumerate(LAYERS) if package in names)


def test_every_package_has_a_layer():
    packages = {top(m) for m in imports()} - {"bridge"}
    unplaced = sorted(p for p in packages if not any(p in names for names in LAYERS))
    assert not unplaced, f"add {unplaced} to LAYERS in this file"


def upward_imports(graph: dict[str, set[str]]) -> list[str]:
    return sorted(f"{m} -> {d}" for m, deps in graph.items() for d in deps
                  if top(m) != "bridge" and top(d) != "bridge" and layer(top(d)) > layer(top(m)))


def find_circle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import circle of ``graph`` (its modules in order, the first again at the end), or ``None``."""
    state, path = {}, []

    def visit(module: str) -> list[str] | None:
        state[module] = "open"
        path.append(module)
        for dep in sorted(graph.get(module, ())):
            if module.startswith(dep + "."):
                continue  # a module and its own package's face
            if state.get(dep) == "open":
                return path[path.index(dep):] + [dep]
            if dep not in state and (circle := visit(dep)):
                return circle
        path.pop()
        state[module] = "done"
        return None

    for module in sorted(graph):
        if module not in state and (circle := visit(module)):
            return circle
    return None


def test_no_module_imports_a_layer_above_its_own():
    upward = upward_imports(imports())
    assert not upward, "imports that run up the layers:\n" + "\n".join(upward)


def test_there_is_no_import_circle():
    circle = find_circle(imports())
    assert circle is None, "import circle: " + " -> ".join(circle)


def test_the_checks_see_a_circle_and_an_upward_import():
    graph = {"bridge.sim.a": {"bridge.sim.b"}, "bridge.sim.b": {"bridge.sim.c"}, "bridge.sim.c": {"bridge.sim.a"},
             "bridge.sim.d": {"bridge.rlhf.x"}, "bridge.rlhf.x": set()}
    assert find_circle(graph) == ["bridge.sim.a", "bridge.sim.b", "bridge.sim.c", "bridge.sim.a"]
    assert upward_imports(graph) == ["bridge.sim.d -> bridge.rlhf.x"]
    assert find_circle({"bridge.sim.a": {"bridge.sim.b"}, "bridge.sim.b": set()}) is None
