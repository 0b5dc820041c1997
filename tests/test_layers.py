"""The layers of docs/architecture.md, held by the code's imports: no module imports
another that imports it back (directly or through others, lazy imports in functions
included), and each layer stays clear of the layers it must know nothing of.

The imports are read from the source (ast), not executed, so a lazy import that no test
happens to run is checked too.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "squirmsim"

# layer -> the layers it must never import (docs/architecture.md's "knows nothing of")
FORBIDDEN = {
    "fcm": {"physics", "scene", "scene_types", "placement", "io", "analysis", "model", "simulation", "run", "sweep"},
    "physics": {"scene", "placement", "io", "analysis", "model", "simulation", "run", "sweep"},
    # the steppers rotate orientations with physics' geometry; velocities come from outside
    "integrate": {"fcm", "scene", "io", "analysis", "model", "simulation", "run", "sweep"},
    "io": {"fcm", "physics", "integrate", "analysis", "model", "simulation", "run", "sweep"},
    "analysis": {"fcm", "physics", "integrate", "model", "simulation", "run", "sweep"},
    "scene_types": {"fcm", "physics", "integrate", "io", "analysis", "model", "simulation", "run", "sweep"},
    # a scene validates time.integrator against the names of the registered steppers
    "scene": {"fcm", "physics", "io", "analysis", "model", "simulation", "run", "sweep"},
    "simulation": {"run", "sweep", "analysis", "cli", "api"},
    "run": {"sweep", "analysis", "cli", "api"},
    "sweep": {"fcm", "physics", "model", "simulation", "analysis", "cli"},
}


# docs/architecture.md's table, from the bottom up: a module imports only those before it
ORDER = [
    "units",
    "scene_types",
    "rng",
    "clierrors",
    "fcm",
    "physics",
    "integrate",
    "placement",
    "scene",
    "model",
    "preflight",
    "simulation",
    "io",
    "run",
    "api",
    "report",
    "sweep",
    "analysis",
    "cli",
]


def modules() -> dict[str, Path]:
    out = {}
    for p in PACKAGE.rglob("*.py"):
        if "__pycache__" in p.parts:
            continue
        parts = ("squirmsim", *p.relative_to(PACKAGE).with_suffix("").parts)
        out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = p
    return out


def import_graph() -> dict[str, set[str]]:
    mods = modules()
    graph: dict[str, set[str]] = {m: set() for m in mods}
    for name, path in mods.items():
        package = name.split(".") if path.name == "__init__.py" else name.split(".")[:-1]
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.ImportFrom):
                base = package[: len(package) - node.level + 1] if node.level else []
                target = ".".join(base + ([node.module] if node.module else [])) if node.level else node.module
                candidates = [target] + [f"{target}.{a.name}" for a in node.names]
            elif isinstance(node, ast.Import):
                candidates = [a.name for a in node.names]
            else:
                continue
            for c in candidates:
                # a module's own package (its __init__) is not an edge: Python imports it first anyway
                if c in mods and c != name and not name.startswith(c + "."):
                    graph[name].add(c)
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan)."""
    index, low, stack, on, out, counter = {}, {}, [], set(), [], [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def layer(module: str) -> str:
    return module.split(".")[1] if module.count(".") else ""


def test_no_import_cycles():
    assert cycles(import_graph()) == []


def test_the_cycle_finder_finds_a_planted_cycle():
    """The check above can fail: a lazy import from simulation back into run is a cycle."""
    graph = import_graph()
    graph["squirmsim.simulation"].add("squirmsim.run")
    assert ["squirmsim.run", "squirmsim.simulation"] in cycles(graph)


def test_layers_import_only_downwards():
    bad = []
    for module, targets in import_graph().items():
        for t in targets:
            if layer(t) in FORBIDDEN.get(layer(module), ()):
                bad.append(f"{module} imports {t}")
    assert not bad, bad


def test_every_import_goes_down_the_documented_order():
    bad = []
    for module, targets in import_graph().items():
        a = layer(module)
        for t in targets:
            b = layer(t)
            if a and b and a != b and ORDER.index(b) > ORDER.index(a):
                bad.append(f"{module} imports {t}")
    assert not bad, bad


def test_architecture_table_lists_every_layer_in_that_order():
    text = (PACKAGE.parent / "docs" / "architecture.md").read_text()
    table = re.findall(r"^\| `squirmsim\.(\w+)` \|", text, re.M)
    assert table == ORDER
    assert set(ORDER) == {layer(m) for m in modules() if layer(m)}
