"""A pipeline run's published copy: its text, CSV, YAML, JSON and figures, without the model files.

    python -m evaluation.pipeline.publish --root runs/reproduce/baselines --out docs/results/reproduce/baselines

The copy holds what a reader looks at and what the report needs to call the run finished (``summary.json``,
``results.csv``, ``selection.json``, ...; :func:`evaluation.pipeline.plan.is_done` without binaries), so the
pipeline's report reads the same from it. Left out: checkpoints and policies (``*.pt`` and their ``.sha256``
sidecars: they belong under ``models/``), TensorBoard logs (``tb/``), the dataset (``data/``), the scheduler's
``locks/`` and ``logs/``, snapshots, replay buffers, and any GIF over ``max_gif_bytes`` (the repository's limit is
1 MB). ``checkpoints.md`` in the copy lists every model file left out, with its size and SHA-256, so a
regenerated file can be told from the original. Every file is written atomically; publishing again updates the copy.

A run restored from its published copy (to run more of it: e.g. one more budget of a budget study) has no model
files of the units it copied in. Publishing it again keeps the rows of the earlier ``checkpoints.md`` (the run's own
copy of it, else the one in ``--out``) for every model file the run does not hold, and the earlier list of files
left out for every such file it does not hold, so the listing still covers every unit of the run.
"""
from __future__ import annotations

import argparse
import fnmatch
import hashlib
import sys
from pathlib import Path

from sumo_bev.atomic import write_bytes, write_text

KEPT_SUFFIXES = (".csv", ".json", ".yaml", ".md", ".png", ".gif")
"""The files a published copy holds (by suffix)."""
SKIPPED_DIRS = ("tb", "data", "locks", "logs", "snapshots")
"""Folders never copied (TensorBoard logs, the dataset, the scheduler's state, policy snapshots)."""
MODEL_SUFFIXES = (".pt",)


def _skipped(rel: Path) -> bool:
    return any(part in SKIPPED_DIRS for part in rel.parts[:-1])


def publish(root, out, max_gif_bytes: int = 1_000_000, exclude=()) -> dict:
    """Copy the publishable files of the run in ``root`` to ``out`` (module docstring), but those whose path relative
    to ``root`` matches one of the ``exclude`` globs (e.g. ``eval/recordings_*/gifs/rule_*``); returns
    {'copied': n, 'models': [(relative path, bytes, sha256)], 'left_out': [relative paths of too-large or excluded
    GIFs and figures, and those of an earlier listing that the run does not hold (module docstring)]}. Rebuild the
    copy's report afterwards (python -m evaluation.report --root OUT) so that it links only what is there."""
    root, out = Path(root), Path(out)
    if not (root / "profile.yaml").is_file():
        raise FileNotFoundError(f"{root}: not a pipeline run (no profile.yaml)")
    if out.resolve() == root.resolve() or root.resolve() in out.resolve().parents:
        raise ValueError(f"--out {out} lies inside the run {root}: publish it somewhere else")
    copied, models, left_out = 0, [], []
    for path in sorted(p for p in root.rglob("*") if p.is_file()):
        rel = path.relative_to(root)
        if path.suffix in MODEL_SUFFIXES and "snapshots" not in rel.parts:
            data = path.read_bytes()
            models.append((rel.as_posix(), len(data), hashlib.sha256(data).hexdigest()))
            continue
        if path.suffix not in KEPT_SUFFIXES or _skipped(rel) or path.name.endswith(".lock"):
            continue
        if (path.suffix == ".gif" and path.stat().st_size > max_gif_bytes) or any(
                fnmatch.fnmatch(rel.as_posix(), g) for g in exclude):
            left_out.append(rel.as_posix())
            continue
        write_bytes(out / rel, path.read_bytes())
        copied += 1
    lines = ["# Model files of this run (not in this copy)", "",
             f"The run wrote these files under `{root}`; the copy leaves them out (checkpoints live under `models/`).",
             "torch's CPU kernels are not bit-reproducible across machines and thread counts, so a regenerated file need",
             "not match these digests byte for byte.", "", "| file | bytes | SHA-256 (first 16 hex digits) |",
             "|---|---|---|"]
    rows = {rel: f"| `{rel}` | {size} | `{digest[:16]}…` |" for rel, size, digest in models}
    earlier_rows, earlier_left_out = _earlier_listing(root, out)
    # units copied in from a published copy: their files are not in root (a file in root was listed afresh above)
    rows.update({rel: line for rel, line in earlier_rows.items() if not (root / rel).exists()})
    lines += [rows[rel] for rel in sorted(rows)]
    left_out += [rel for rel in earlier_left_out if not (root / rel).exists()]
    left_out.sort()
    if left_out:
        lines += ["", f"Also left out (GIFs over {max_gif_bytes} bytes, or excluded when published): "
                  + ", ".join(f"`{r}`" for r in left_out)]
    write_text(out / "checkpoints.md", "\n".join(lines) + "\n")
    return {"copied": copied + 1, "models": models, "left_out": left_out}


def _earlier_listing(root: Path, out: Path) -> tuple[dict[str, str], list[str]]:
    """The model-file rows ({relative path: table line}) and the left-out files of the ``checkpoints.md`` an earlier
    publish wrote: the run's own copy of it (a run restored from its published copy), else the one in ``out``."""
    for listing in (root / "checkpoints.md", out / "checkpoints.md"):
        if listing.is_file():
            break
    else:
        return {}, []
    rows, left_out = {}, []
    for line in listing.read_text().splitlines():
        if line.startswith("| `"):
            rows[line.split("`")[1]] = line
        elif line.startswith("Also left out"):
            left_out = line.split(":", 1)[1].split("`")[1::2]
    return rows, left_out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m evaluation.pipeline.publish", description=__doc__.split("\n\n")[0])
    ap.add_argument("--root", required=True, help="the pipeline run (its --root)")
    ap.add_argument("--out", required=True, help="the published copy (created or updated)")
    ap.add_argument("--max-gif-bytes", type=int, default=1_000_000, help="larger GIFs are left out (default 1 MB)")
    ap.add_argument("--exclude", action="append", default=[], metavar="GLOB",
                    help="leave out the files whose path under --root matches (repeatable), e.g. 'figures/*_reward*'")
    a = ap.parse_args(argv)
    try:
        res = publish(a.root, a.out, a.max_gif_bytes, a.exclude)
    except (OSError, ValueError) as e:  # OSError: FileNotFoundError, the atomic writer's OutputError
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"{res['copied']} files in {a.out}; {len(res['models'])} model files left out (listed in checkpoints.md)"
          + (f"; {len(res['left_out'])} GIFs or figures left out (too large or excluded)" if res["left_out"] else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
