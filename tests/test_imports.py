"""The import graph of the project: no cycles, no upward imports between layers.

Every ``import`` statement is read from the source (module level and inside functions alike, so a
function-level import cannot hide a cycle). Layers, lowest first:

    models (numerics: FD, ARZ, kernels, control laws, operators)
    calibration (data -> fundamental diagram)
    sumo_net (SUMO network, demand and configuration files)
    cosim (closed loop, scenarios, metrics, SUMO plant, studies, command line)
    bench (benchmark entry point and maintained measurement tools)

A module may import its own layer or a lower one. Inside cosim, only command-line modules
(``cosim.cli*``) import command-line modules, and the SUMO plant package (``cosim.sumo``) imports
of cosim outside itself only the core every plant shares: ``cosim.loop`` (the Plant protocol, the
one closed loop, Result, the plant wrappers) and ``cosim.metrics`` (the measures of a Result); these
two import nothing of cosim but each other (``cosim.metrics`` -> ``cosim.loop``).

Function-level imports (an ``import`` anywhere inside a function, method or lambda) of a project
module or a third-party module are allowed only with a reason, on the statement's first line, in a
comment that starts with ``# lazy:``; a ``# noqa: ...`` marker may follow or precede it:

    import torch  # lazy: torch (1.5 s import) only when an operator controller is built  # noqa: PLC0415

Everything else is imported at module level. Reasons that count: a heavy dependency (torch, pandas,
scipy.stats/optimize, matplotlib, dask, pyarrow, libsumo, tqdm) in a module that a light entry point
(``cosim --help``, ``import cosim.simulate``) loads, or a module that must not load at import time
(the CLI's sub-command modules). Standard-library imports are exempt from the comment (they should
simply be at module level). Every file of the five layers is checked.
"""

from __future__ import annotations

import ast
import io
import re
import sys
import tokenize
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LAYERS = ("models", "calibration", "sumo_net", "cosim", "bench")
CORE = ("cosim.loop", "cosim.metrics", "cosim.faults", "cosim.costs")  # what every plant shares, cosim.sumo included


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
    assert "cosim.cli.calibrate" in graph["cosim.cli"]  # imported inside build_parser only


# ---- function-level imports: only with a '# lazy: <reason>' comment ---------------------------------

LAZY = re.compile(r"#\s*lazy:\s*(?P<reason>[^#]*?)\s*(?:#|$)")


def _is_stdlib(name: str) -> bool:
    return name.split(".")[0] in sys.stdlib_module_names


def unjustified_imports(source: str, filename: str = "<source>") -> list[tuple[int, str]]:
    """(line, first line) of each function-level import of a project or third-party module whose first
    line carries no '# lazy: <reason>' comment (reason at least 10 characters)."""
    comments: dict[int, str] = {}
    for tok in tokenize.generate_tokens(io.StringIO(source).readline):
        if tok.type == tokenize.COMMENT:
            comments[tok.start[0]] = tok.string
    lines = source.splitlines()
    out = []

    def visit(node: ast.AST, in_function: bool) -> None:
        for child in ast.iter_child_nodes(node):
            if in_function and isinstance(child, (ast.Import, ast.ImportFrom)):
                if isinstance(child, ast.ImportFrom):
                    names = [child.module or ""] if not child.level else []
                else:
                    names = [a.name for a in child.names]
                if not names or not all(_is_stdlib(n) for n in names):  # relative = project
                    m = LAZY.search(comments.get(child.lineno, ""))
                    if not (m and len(m.group("reason")) >= 10):
                        out.append((child.lineno, lines[child.lineno - 1].strip()))
            visit(child, in_function or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)))

    visit(ast.parse(source, filename), False)
    return out


def test_the_lazy_rule_finds_an_uncommented_import():
    src = (
        "import numpy as np\n"
        "def f():\n"
        "    import torch\n"  # third party, no reason
        "    import os\n"  # standard library: exempt
        "    from .fd import Greenshields  # noqa: PLC0415\n"  # project, noqa is no reason
        "    import pandas as pd  # lazy: pandas (0.5 s import) only for reports  # noqa: PLC0415\n"
        "    import scipy  # noqa: PLC0415  # lazy: scipy only for the fit, heavy\n"
        "    from models import (fd,  # lazy: x\n"  # reason too short
        "                        arz)\n"
        "    def g():\n"
        "        from cosim import plots\n"  # nested function
        "class C:\n"
        "    import json\n"
        "    def m(self):\n"
        "        import matplotlib  # lazy:\n"  # empty reason
    )
    assert [ln for ln, _ in unjustified_imports(src)] == [3, 5, 8, 11, 15]


def _python_files() -> dict[str, Path]:
    return {p.relative_to(ROOT).as_posix(): p for layer in LAYERS for p in sorted((ROOT / layer).rglob("*.py"))}


def test_function_level_imports_have_a_reason():
    bad = []
    for rel, p in _python_files().items():
        bad += [f"{rel}:{ln}: {text}" for ln, text in unjustified_imports(p.read_text(), rel)]
    assert bad == [], ("function-level imports without a '# lazy: <reason>' comment (move them to module "
                       "level, or say why they must stay local):\n" + "\n".join(bad))
