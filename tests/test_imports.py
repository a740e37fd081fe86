"""The import graph of the project: no cycles, no upward imports between layers.

Every ``import`` statement is read from the source (module level and inside functions alike, so a
function-level import cannot hide a cycle). Layers, lowest first:

    models (numerics: FD, ARZ, kernels, control laws, operators)
    calibration (data -> fundamental diagram)
    sumo_net (SUMO network, demand and configuration files)
    cosim (closed loop, scenarios, metrics, SUMO plant, studies, command line)
    bench (benchmark entry point and search scripts)

A module may import its own layer or a lower one. Inside cosim, only command-line modules
(``cosim.cli*``) import command-line modules, and the SUMO plant package (``cosim.sumo``) imports
of cosim outside itself only the core every plant shares: ``cosim.loop`` (the Plant protocol, the
one closed loop, Result, the plant wrappers) and ``cosim.metrics`` (the measures of a Result); these
two import nothing of cosim but each other (``cosim.metrics`` -> ``cosim.loop``).
"""

from __future__ import annotations

import ast
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LAYERS = ("models", "calibration", "sumo_net", "cosim", "bench")
CORE = ("cosim.loop", "cosim.metrics")  # what every plant shares, cosim.sumo included


def project_modules() -> dict[str, Path]:
    mods = {}
    for layer in LAYERS:
        for p in (ROOT / layer).rglob("*.py"):
            parts = p.relative_to(ROOT).with_suffix("").parts
            name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
            mods[name] = p
    return mods


def import_graph(mods: dict[str, Path]) -> dict[str, set[str]]:
    """module -> the project modules it imports (a name is mapped to the longest module prefix)."""

    def owner(name: str) -> str | None:
        while name and name not in mods:
            name = name.rpartition(".")[0]
        return name or None

    graph: dict[str, set[str]] = defaultdict(set)
    for mod, path in mods.items():
        package = mod.split(".") if path.name == "__init__.py" else mod.split(".")[:-1]
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = package[: len(package) - node.level + 1]
                    stem = ".".join(base + ([node.module] if node.module else []))
                else:
                    stem = node.module or ""
                targets = [stem] + [f"{stem}.{a.name}" for a in node.names]
            else:
                continue
            for t in targets:
                o = owner(t)
                if o and o != mod:
                    graph[mod].add(o)
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out = []
    counter = 0
    for root in list(graph):
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = counter
        counter += 1
        stack.append(root)
        on_stack.add(root)
        while work:
            v, it = work[-1]
            for w in it:
                if w not in index:
                    index[w] = low[w] = counter
                    counter += 1
                    stack.append(w)
                    on_stack.add(w)
                    work.append((w, iter(sorted(graph[w]))))
                    break
                if w in on_stack:
                    low[v] = min(low[v], index[w])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[v])
                if low[v] == index[v]:
                    comp = []
                    while True:
                        w = stack.pop()
                        on_stack.discard(w)
                        comp.append(w)
                        if w == v:
                            break
                    if len(comp) > 1:
                        out.append(sorted(comp))
    return out


def test_the_analysis_finds_a_cycle_and_an_upward_import():
    g = {"models.a": {"models.b"}, "models.b": {"models.a", "cosim.x"}, "cosim.x": set()}
    assert cycles(g) == [["models.a", "models.b"]]
    assert upward(g) == [("models.b", "cosim.x")]


def upward(graph: dict[str, set[str]]) -> list[tuple[str, str]]:
    rank = {layer: i for i, layer in enumerate(LAYERS)}
    return sorted((m, t) for m, ts in graph.items() for t in ts if rank[t.split(".")[0]] > rank[m.split(".")[0]])


def test_no_import_cycles():
    graph = import_graph(project_modules())
    assert cycles(graph) == []


def test_no_upward_imports_between_layers():
    graph = import_graph(project_modules())
    assert upward(graph) == []


def test_command_line_and_sumo_package_boundaries():
    graph = import_graph(project_modules())
    bad = []
    for m, ts in graph.items():
        for t in ts:
            if ".cli" in t and ".cli" not in m and not m.endswith("__main__"):
                bad.append((m, t))  # library code importing the command line
            if (m.startswith("cosim.sumo.") and t.startswith("cosim.") and not t.startswith("cosim.sumo")
                    and t not in CORE):
                bad.append((m, t))  # the SUMO plant package reaching up into the studies/CLI layer
            if m in CORE and t.startswith("cosim.") and t not in CORE:
                bad.append((m, t))  # the shared core depending on a plant, a study or the CLI
    assert bad == []


def test_the_graph_sees_function_level_imports():
    graph = import_graph(project_modules())
    assert "cosim.bench" in graph["cosim.cli"]  # imported inside cmd_bench only
