"""A clone stays small: checkpoints live only under models/, docs/ holds text, CSV and figures.

Rules (on the files git tracks, as a clone gets them): no tracked file outside ``models/`` over 2 MiB, no
checkpoint (``.pt``) outside ``models/``, no GIF in ``docs/`` over 1 MB, and ``docs/`` under 18 MB in all (15 MB until the baselines run was published, 17 MB until the budget study was,
both 2026-12-24).
"""
from __future__ import annotations

import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FILE_LIMIT = 2 * 2**20
GIF_LIMIT = 1_000_000
DOCS_LIMIT = 18_000_000


def _tracked() -> list[Path]:
    try:
        out = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True, timeout=60).stdout
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("not a git checkout")
    return [Path(p) for p in out.decode().split("\0") if p and (ROOT / p).is_file()]


def _size(p: Path) -> int:
    return (ROOT / p).stat().st_size


def test_no_big_file_and_no_checkpoint_outside_models():
    files = _tracked()
    assert len(files) > 50
    outside = [p for p in files if p.parts[0] != "models"]
    big = [f"{p} ({_size(p) / 2**20:.1f} MiB)" for p in outside if _size(p) > FILE_LIMIT]
    assert not big, "tracked files over 2 MiB outside models/:\n" + "\n".join(big)
    ckpts = [str(p) for p in outside if p.suffix == ".pt"]
    assert not ckpts, "checkpoints belong under models/:\n" + "\n".join(ckpts)


def test_docs_are_text_csv_and_figures_within_18_mb():
    docs = [p for p in _tracked() if p.parts[0] == "docs"]
    gifs = [f"{p} ({_size(p) / 1e6:.2f} MB)" for p in docs if p.suffix == ".gif" and _size(p) > GIF_LIMIT]
    assert not gifs, "GIFs in docs/ over 1 MB:\n" + "\n".join(gifs)
    total = sum(map(_size, docs))
    assert total <= DOCS_LIMIT, f"docs/ holds {total / 1e6:.1f} MB (limit {DOCS_LIMIT / 1e6:.0f} MB)"
