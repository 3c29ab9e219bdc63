"""What training runs did, bin by bin: outcomes of the training episodes and the agent's logged entropy.

    python -m evaluation.training_bins --runs docs/results/sac-collapse/runs/roundabout --out bins.csv [--bin 2500]

Finds ``<variant>/seed<k>/episodes.csv`` under ``--runs`` (training.train's layout, one folder per variant) and
writes one CSV row per run and bin of ``--bin`` decisions: the episodes that ended in it, their success, crash,
off-road and timeout shares (%), the traffic counts they ran at, the exploration level at the bin's last episode
(the ``epsilon`` column: DQN's epsilon, SAC's temperature alpha) and, where the run's TensorBoard log has it
(``tb/``, tag ``train/entropy``: the SAC agents), the mean policy entropy of its gradient steps in the bin (nats).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from sumo_bev.csvio import read_csv, write_csv_atomic

COLUMNS = ["variant", "seed", "decisions_from", "decisions_to", "episodes", "success_pct", "crash_pct", "off_road_pct",
           "timeout_pct", "vehicles", "exploration_end", "entropy_mean"]


def entropy_log(run: Path) -> dict[int, float]:
    """{gradient step's decision: policy entropy} from the run's TensorBoard log ({} without one or the tag)."""
    if not (run / "tb").is_dir():
        return {}
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    ea = EventAccumulator(str(run / "tb"))
    ea.Reload()
    if "train/entropy" not in ea.Tags().get("scalars", []):
        return {}
    return {int(e.step): float(e.value) for e in ea.Scalars("train/entropy")}


def _pct(rows: list[dict], key: str) -> float:
    return round(100.0 * sum(int(r[key]) for r in rows) / len(rows), 1)


def run_bins(run: Path, width: int) -> list[dict]:
    """The rows of one run (``run`` holds episodes.csv), one per bin of ``width`` decisions with episodes in it."""
    rows = [r for r in read_csv(run / "episodes.csv") if str(r.get("interrupted", "0")) in ("", "0")]
    entropy = entropy_log(run)
    bins: dict[int, list[dict]] = {}
    for r in rows:
        bins.setdefault((int(r["step"]) - 1) // width, []).append(r)
    out = []
    for k in sorted(bins):
        eps = bins[k]
        lo, hi = k * width, (k + 1) * width
        ent = [v for s, v in entropy.items() if lo < s <= hi]
        out.append({"variant": run.parent.name, "seed": run.name, "decisions_from": lo, "decisions_to": hi,
                    "episodes": len(eps), "success_pct": _pct(eps, "success"), "crash_pct": _pct(eps, "crash"),
                    "off_road_pct": _pct(eps, "off_road"), "timeout_pct": _pct(eps, "timeout"),
                    "vehicles": "/".join(sorted({str(r["vehicles"]) for r in eps}, key=int)),
                    "exploration_end": eps[-1]["epsilon"],
                    "entropy_mean": round(sum(ent) / len(ent), 3) if ent else ""})
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m evaluation.training_bins", description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", required=True, help="folder of <variant>/seed<k>/ training runs")
    ap.add_argument("--out", required=True, help="CSV to write")
    ap.add_argument("--bin", type=int, default=2500, help="decisions per bin (default 2500)")
    a = ap.parse_args(argv)
    runs = sorted(p.parent for p in Path(a.runs).glob("*/seed*/episodes.csv"))
    if not runs:
        print(f"error: no <variant>/seed<k>/episodes.csv under {a.runs}", file=sys.stderr)
        return 2
    if a.bin < 1:
        print("error: --bin must be >= 1", file=sys.stderr)
        return 2
    rows = [row for run in runs for row in run_bins(run, a.bin)]
    write_csv_atomic(Path(a.out), COLUMNS, rows)
    print(f"{len(rows)} rows of {len(runs)} runs -> {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
