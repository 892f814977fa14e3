"""The package's import graph (read with ast): no cycle between packages, matplotlib only in report/, no private names across modules."""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parent.parent / "maglev_opt"
#: Layers along the data flow. A package may import only from the layers listed before it: the jobs compute
#: and never draw, the report draws the jobs' typed results, the CLI wires the two together, and the library
#: (api.py, ``import maglev_opt as mo``) beside it does the same for Python callers.
LAYERS = (("base", "problem"), ("model",), ("analysis",), ("design",), ("codegen",), ("certify",), ("vehicle",), ("sweep",),
          ("jobs",), ("report",), ("api", "cli"))

BASE = {"errors", "units", "results", "linalg", "display", "parallel", "progress", "interrupts", "lazy"}


def unit_of(module: str) -> str:
    """The package-level unit of ``maglev_opt.a.b``: its subpackage; problem.py with schema/; the base modules."""
    parts = module.split(".")
    head = parts[1] if len(parts) > 1 else "__init__"
    if head in BASE or head == "__init__":
        return "base"
    if head in ("problem", "schema"):
        return "problem"
    if head == "__main__":
        return "cli"
    return head


def imports() -> list[tuple[str, str, str, int, list[str]]]:
    """(importing module, imported module, file, line, names) for every import of maglev_opt inside it."""
    out = []
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = path.relative_to(PACKAGE.parent).with_suffix("")
        module = ".".join(rel.parts).removesuffix(".__init__")
        package = module if path.name == "__init__.py" else module.rsplit(".", 1)[0]
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom):
                if node.level:
                    base = package.split(".")[: len(package.split(".")) - node.level + 1]
                    target = ".".join(base + ([node.module] if node.module else []))
                else:
                    target = node.module or ""
                names = [a.name for a in node.names]
                if node.module is None:  # from . import units: the names are modules
                    for name in names:
                        out.append((module, f"{target}.{name}", str(path), node.lineno, []))
                    continue
                out.append((module, target, str(path), node.lineno, names))
            elif isinstance(node, ast.Import):
                out += [(module, a.name, str(path), node.lineno, []) for a in node.names]
    return out


def graph() -> dict[str, set[str]]:
    edges: dict[str, set[str]] = {}
    for source, target, _, _, _ in imports():
        if target.startswith("maglev_opt"):
            a, b = unit_of(source), unit_of(target)
            if a != b:
                edges.setdefault(a, set()).add(b)
    return edges


def cycles(edges: dict[str, set[str]]) -> list[set[str]]:
    """Strongly connected components with more than one node (Tarjan)."""
    index, low, stack, on, out, counter = {}, {}, [], set(), [], [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in edges.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = set()
            while True:
                w = stack.pop()
                on.discard(w)
                component.add(w)
                if w == v:
                    break
            if len(component) > 1:
                out.append(component)

    for v in sorted(set(edges) | {w for ws in edges.values() for w in ws}):
        if v not in index:
            visit(v)
    return out


def test_no_package_level_cycle():
    assert cycles(graph()) == []


def test_cycle_detection_finds_a_planted_cycle():
    edges = {"analysis": {"model"}, "model": {"base"}, "certify": {"analysis"}}
    assert cycles(edges) == []
    edges["analysis"].add("certify")
    assert cycles(edges) == [{"analysis", "certify"}]


def test_layers_point_one_way():
    rank = {name: i for i, layer in enumerate(LAYERS) for name in layer}
    edges = graph()
    assert set(edges) | {w for ws in edges.values() for w in ws} <= set(rank), "a package is missing from LAYERS"
    upward = sorted((a, b) for a, bs in edges.items() for b in bs if rank[b] > rank[a])
    assert upward == [], f"imports against the data flow: {upward}"


def test_matplotlib_only_in_report():
    outside = [f"{file}:{line}" for source, target, file, line, names in imports()
               if (target.split(".")[0] == "matplotlib" or "plt" in names) and unit_of(source) != "report"]
    assert outside == [], f"matplotlib (or its pyplot) imported outside maglev_opt/report/: {outside}"


def test_no_private_name_crosses_a_module():
    crossing = [f"{file}:{line} {target} {name}" for source, target, file, line, names in imports()
                for name in names if name.startswith("_") and not name.startswith("__") and target != source]
    assert crossing == [], f"private names imported from another module: {crossing}"


def test_the_vehicle_package_holds_models_only():
    """Issue #11: the vehicle's models (geometry, coupled loop, modes, modal channels, nonlinear magnets) import only the
    problem, the model, the analysis and the base; the study that certifies and judges a design is the vehicle job."""
    allowed = {"base", "problem", "model", "analysis", "vehicle"}
    found = [(source, target, line) for source, target, _, line, _ in imports()
             if unit_of(source) == "vehicle" and target.startswith("maglev_opt") and unit_of(target) not in allowed]
    assert found == []
