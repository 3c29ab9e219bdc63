"""The layers point one way (``sumo_bev`` <- ``training`` <- ``evaluation`` <- ``benchmarks``) and the project's
modules import each other without a cycle (imports inside functions counted, relative imports resolved)."""
from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
UPPER = ("training", "evaluation", "benchmarks")
PACKAGES = ("sumo_bev", "training", "evaluation", "benchmarks")
"""The project's packages, lowest layer first: each may import only from itself and those before it."""
def _imports(path: Path) -> list[tuple[int, str]]:
    """(line, module) of every import statement in a file, also those inside functions."""
    out = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out.append((node.lineno, node.module))
    return out


def test_sumo_bev_sources_import_nothing_from_the_layers_above():
    files = sorted((ROOT / "sumo_bev").rglob("*.py"))
    assert len(files) > 10
    bad = [f"{f.relative_to(ROOT)}:{line}: import {mod}" for f in files for line, mod in _imports(f)
           if mod.split(".")[0] in UPPER]
    assert not bad, "sumo_bev must not import training/evaluation:\n" + "\n".join(bad)


def test_the_import_scan_sees_imports_inside_functions(tmp_path):
    f = tmp_path / "m.py"
    f.write_text("import os\n\ndef g():\n    from training.vae import bench\n    import evaluation.policies as p\n")
    assert [m for _, m in _imports(f)] == ["os", "training.vae", "evaluation.policies"]


def test_every_sumo_bev_module_imports_with_training_absent():
    mods = sorted(_module_name(p, ROOT) for p in (ROOT / "sumo_bev").rglob("*.py") if p.stem != "__main__")
    code = ("import importlib, sys\n"
            f"for m in {mods!r}:\n    importlib.import_module(m)\n"
            f"bad = sorted(m for m in sys.modules if m.split('.')[0] in {UPPER!r})\n"
            "assert not bad, bad\nprint(len(sys.modules))\n")
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]


def _module_name(path: Path, root: Path) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def import_graph(root: Path = ROOT, packages=PACKAGES) -> dict[str, dict[str, int]]:
    """{module: {imported project module: line}} over every .py file of ``packages`` under ``root``: imports inside
    functions counted, relative imports resolved, ``from pkg import name`` read as the module ``pkg.name`` when
    that is a module, else as ``pkg``."""
    files = {_module_name(f, root): f for pkg in packages for f in sorted((root / pkg).rglob("*.py"))}
    graph: dict[str, dict[str, int]] = {}
    for mod, f in files.items():
        edges = graph.setdefault(mod, {})
        package = mod if f.name == "__init__.py" else mod.rpartition(".")[0]
        for node in ast.walk(ast.parse(f.read_text(), str(f))):
            targets = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    up = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                    base = ".".join(up + ([node.module] if node.module else []))
                targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in files else base for a in node.names]
            for t in targets:
                while t and t not in files:  # import a.b.c of a package: the deepest module that exists
                    t = t.rpartition(".")[0]
                if t and t != mod:
                    edges.setdefault(t, node.lineno)
    return graph


def cycles(graph: dict[str, dict[str, int]]) -> list[list[str]]:
    """Every strongly connected set of more than one module (Tarjan), each as one loop through it (first and last
    the same module) followed by the set's other modules, if any."""
    index, low, stack, on, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph.get(v, {}):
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
                loop = _loop(graph, set(comp))
                out.append(loop + sorted(set(comp) - set(loop)))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def _loop(graph, comp: set) -> list[str]:
    """A shortest loop from the component's first module back to itself, inside the component (breadth first)."""
    start = min(comp)
    prev, frontier = {start: None}, [start]
    while frontier:
        nxt = []
        for v in frontier:
            for w in sorted(graph[v]):
                if w == start:
                    path = [v]
                    while prev[path[-1]] is not None:
                        path.append(prev[path[-1]])
                    return path[::-1] + [start]
                if w in comp and w not in prev:
                    prev[w] = v
                    nxt.append(w)
        frontier = nxt
    return sorted(comp)


def _describe(graph, cycle: list[str]) -> str:
    end = cycle.index(cycle[0], 1)
    loop, rest = cycle[:end + 1], cycle[end + 1:]
    text = " -> ".join(f"{a} (line {graph[a][b]})" for a, b in zip(loop, loop[1:])) + f" -> {loop[-1]}"
    return text + (f"  [the same cycle also holds {', '.join(rest)}]" if rest else "")


def test_no_import_cycle_among_the_project_modules():
    graph = import_graph()
    assert len(graph) > 40 and "training.loop" in graph
    found = cycles(graph)
    assert not found, "import cycles:\n" + "\n".join(_describe(graph, c) for c in found)


def test_no_module_imports_from_a_layer_above_its_own():
    graph = import_graph()
    layer = {p: i for i, p in enumerate(PACKAGES)}
    bad = [f"{m}:{line}: imports {t}" for m, edges in sorted(graph.items()) for t, line in sorted(edges.items())
           if layer[t.split(".")[0]] > layer[m.split(".")[0]]]
    assert not bad, "imports that point up (sumo_bev <- training <- evaluation <- benchmarks):\n" + "\n".join(bad)


def test_the_graph_resolves_relative_imports_and_finds_a_cycle(tmp_path):
    pkg = tmp_path / "p"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "sub" / "__init__.py").write_text("")
    (pkg / "a.py").write_text("from .sub import b\nimport os\n")
    (pkg / "sub" / "b.py").write_text("def f():\n    from ..c import g\n")
    (pkg / "c.py").write_text("from p import a\nfrom p.sub.b import f\n")
    graph = import_graph(tmp_path, ("p",))
    assert graph["p.a"] == {"p.sub.b": 1} and graph["p.sub.b"] == {"p.c": 2} and set(graph["p.c"]) == {"p.a", "p.sub.b"}
    found = cycles(graph)
    assert [set(c) for c in found] == [{"p.a", "p.sub.b", "p.c"}]
    loop = found[0]
    assert loop[0] == loop[-1] and all(b in graph[a] for a, b in zip(loop, loop[1:]))
    assert "p.a (line 1) -> p.sub.b (line 2) -> p.c (line 1) -> p.a" == _describe(graph, loop)
