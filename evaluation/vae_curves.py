"""Per-head validation curves of VAE training runs, grouped by setting (e.g. loss preset), seeds faint, mean bold.

    python -m evaluation.vae_curves --group paper=runs/vae_paper/s0,runs/vae_paper/s1 \\
        --group balanced=runs/vae/s0,runs/vae/s1 --out docs/results/vae

Reads each run's ``val.csv`` (written by ``training.vae``: one row per epoch). Writes
``<out>/vae_heads.png`` (plan / pred IoU and NLL per epoch), ``<out>/vae_heads.csv`` (every
run's rows with its group and run folder) and ``<out>/vae_heads.md``: per group the IoU at
each reported epoch (mean ± population std over its runs) and the first epoch at which each
run reached the IoU targets.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from sumo_bev.atomic import replacing, write_text
from sumo_bev.csvio import read_csv, write_csv_atomic

PANELS = [("plan_iou", "plan IoU"), ("pred_iou", "pred IoU"), ("plan", "plan NLL (nats / image)"),
          ("pred", "pred NLL (nats / image)")]


def read_val(run) -> list[dict]:
    path = Path(run) / "val.csv"
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no val.csv (not a training.vae run folder?)")
    rows = [{k: float(v) for k, v in r.items()} for r in read_csv(path)]
    if not rows:
        raise ValueError(f"{path}: no validation rows yet")
    return rows


def first_epoch(rows: list[dict], key: str, target: float):
    """1-based epoch at which `key` first reached `target`, else None."""
    for r in rows:
        if r.get(key, float("nan")) >= target:
            return int(r["epoch"]) + 1
    return None


def summary_table(groups: dict, epochs: list[int], targets: dict) -> str:
    lines = ["| setting | runs | " + " | ".join(f"{k} @ epoch {e}" for e in epochs for k in ("plan IoU", "pred IoU"))
             + " | " + " | ".join(f"first epoch {k} ≥ {t}" for k, t in targets.items()) + " |"]
    lines.append("|" + "---|" * (2 + 2 * len(epochs) + len(targets)))
    for name, runs in groups.items():
        cells = [name, str(len(runs))]
        for e in epochs:
            for k in ("plan_iou", "pred_iou"):
                v = [r[e - 1][k] for r in runs.values() if len(r) >= e]
                cells.append(f"{np.mean(v):.3f} ± {np.std(v):.3f}" if v else "–")
        for k, t in targets.items():
            cells.append(", ".join(str(first_epoch(r, k, t) or "never") for r in runs.values()))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def plot(groups: dict, path: Path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, len(PANELS), figsize=(4.2 * len(PANELS), 3.6))
    for (key, label), ax in zip(PANELS, axes):
        for i, (name, runs) in enumerate(groups.items()):
            color = f"C{i}"
            curves = [[r[key] for r in rows] for rows in runs.values()]
            for c in curves:
                ax.plot(np.arange(1, len(c) + 1), c, color=color, alpha=0.3, lw=1)
            n = min(len(c) for c in curves)
            ax.plot(np.arange(1, n + 1), np.mean([c[:n] for c in curves], 0), color=color, lw=2.2,
                    label=f"{name} (mean of {len(curves)})")
        ax.set(xlabel="epoch", ylabel=label)
        if key.endswith("_iou"):
            ax.set_ylim(0, 1)
        else:
            ax.set_yscale("log")
        ax.grid(alpha=0.3)
    axes[1].legend(fontsize=8, loc="lower right")   # (the plan IoU panel has curves at 0)
    fig.tight_layout()
    with replacing(path) as tmp:
        fig.savefig(tmp, dpi=100)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--group", action="append", required=True, metavar="NAME=RUN[,RUN...]",
                    help="a setting and its training.vae run folders (one per seed)")
    ap.add_argument("--out", required=True, help="output folder")
    ap.add_argument("--epochs", default="2,4,8", help="epochs reported in the table (default 2,4,8)")
    ap.add_argument("--targets", default="plan_iou=0.8,pred_iou=0.7", help="IoU targets for 'first epoch'")
    a = ap.parse_args(argv)
    try:
        groups = {}
        for g in a.group:
            name, sep, runs = g.partition("=")
            if not sep or not name or not runs:
                raise ValueError(f"--group {g!r}: expected NAME=RUN[,RUN...]")
            groups[name] = {r: read_val(r) for r in runs.split(",")}
        epochs = [int(e) for e in a.epochs.split(",")]
        targets = {k: float(v) for k, v in (t.split("=") for t in a.targets.split(","))}
    except (ValueError, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    out = Path(a.out)
    plot(groups, out / "vae_heads.png")
    cols = ["group", "run"] + list(next(iter(next(iter(groups.values())).values()))[0])
    write_csv_atomic(out / "vae_heads.csv", cols, [{"group": name, "run": run, **r} for name, runs in groups.items()
                                                   for run, rows in runs.items() for r in rows])
    write_text(out / "vae_heads.md", summary_table(groups, epochs, targets))
    print(f"{out / 'vae_heads.png'}, {out / 'vae_heads.md'}, {out / 'vae_heads.csv'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
