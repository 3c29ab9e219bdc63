"""The layers point one way: ``sumo_bev`` (the simulator package) imports nothing from ``training`` or ``evaluation``."""
from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
UPPER = ("training", "evaluation")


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
    mods = sorted(f"sumo_bev.{p.stem}" for p in (ROOT / "sumo_bev").glob("*.py") if p.stem != "__main__")
    code = ("import importlib, sys\n"
            f"for m in {mods!r}:\n    importlib.import_module(m)\n"
            f"bad = sorted(m for m in sys.modules if m.split('.')[0] in {UPPER!r})\n"
            "assert not bad, bad\nprint(len(sys.modules))\n")
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
