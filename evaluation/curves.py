"""Learning curves (paper Figs. of average reward vs steps): every training run's episodes.csv, grouped by method.

    python -m evaluation.curves --runs runs/rl/intersection5 --out runs/eval/curves.png
    python -m evaluation.curves --runs runs/rl --out runs/eval/curves.png --metric success

Finds ``<scenario>/<method>/seed<k>/episodes.csv`` (written by training.train) anywhere under
``--runs`` (a scenario directory, a directory of scenarios, or one method's directory).
Each run's episodes are binned by the agent step at which they ended on a grid common to
the scenario (``--bins`` equal bins from 0 to the longest run); a run's empty bins inside
its range are interpolated. Curves show the mean over seeds with a band of +-1 std
(population std) and the number of seeds per bin in the CSV.

Output: one PNG per scenario (``--out`` itself when there is one scenario, else
``<stem>_<scenario>.png``) and ``<stem>.csv`` with the binned curves (scenario, method,
step, step_lo, step_hi, mean, std, n_seeds).
"""
from __future__ import annotations

import argparse
import csv
import sys
import warnings
from pathlib import Path

import numpy as np

METRICS = {
    # name: (episodes.csv column, scale, axis label)
    "reward": ("reward", 1.0, "episode reward"),
    "success": ("success", 100.0, "success rate (%)"),
    "crash": ("crash", 100.0, "crash rate (%)"),
    "length": ("length", 1.0, "episode length (steps)"),
    "red_lights": ("red_lights", 1.0, "red-light crossings per episode"),
}
CSV_COLUMNS = ["scenario", "method", "metric", "step", "step_lo", "step_hi", "mean", "std", "n_seeds"]


def find_runs(root) -> dict:
    """{scenario: {method: {seed_dir_name: Path(episodes.csv)}}} under `root` (training.train layout)."""
    root = Path(root)
    if not root.exists():
        raise FileNotFoundError(f"--runs: {root} does not exist")
    files = [root] if root.is_file() else sorted(root.rglob("episodes.csv"))
    out: dict = {}
    for f in files:
        f = f.resolve()
        with f.open(newline="") as fh:
            header = next(csv.reader(fh), [])
        if "step" not in header or "reward" not in header:
            continue  # e.g. an evaluation's episodes.csv
        seed, method, scenario = f.parent.name, f.parent.parent.name, f.parent.parent.parent.name
        out.setdefault(scenario, {}).setdefault(method, {})[seed] = f
    if not out:
        raise FileNotFoundError(f"no training episodes.csv (with step and reward columns) under {root}: expected "
                                f"<scenario>/<method>/seed<k>/episodes.csv as written by training.train")
    return out


def read_run(path, column: str) -> tuple[np.ndarray, np.ndarray]:
    steps, vals = [], []
    with Path(path).open(newline="") as f:
        for r in csv.DictReader(f):
            if r.get("interrupted") == "1":  # an episode cut by a resume (training.loop): no outcome
                continue
            try:
                steps.append(float(r["step"]))
                vals.append(float(r[column]))
            except (KeyError, TypeError, ValueError):
                continue
    return np.asarray(steps), np.asarray(vals)


def bin_run(steps: np.ndarray, vals: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """Mean of `vals` per bin (episodes ending in (lo, hi]; the first bin includes 0); empty bins inside the
    run's range interpolated, outside it NaN."""
    nb = len(edges) - 1
    out = np.full(nb, np.nan)
    if len(steps) == 0:
        return out
    idx = np.clip(np.searchsorted(edges, steps, side="left") - 1, 0, nb - 1)
    sums = np.bincount(idx, vals, nb)
    cnt = np.bincount(idx, None, nb)
    ok = cnt > 0
    out[ok] = sums[ok] / cnt[ok]
    centres = 0.5 * (edges[:-1] + edges[1:])
    first, last = np.nonzero(ok)[0][[0, -1]]
    inside = np.zeros(nb, bool)
    inside[first:last + 1] = True
    fill = inside & ~ok
    if fill.any():
        out[fill] = np.interp(centres[fill], centres[ok], out[ok])
    return out


def binned_curves(runs: dict, metric: str = "reward", bins: int = 50, per_seed: dict | None = None) -> list[dict]:
    """Rows of the binned curves for every scenario and method; ``per_seed`` (if given) receives
    {(scenario, method): (bin centres, array seeds x bins)} for the per-seed lines."""
    if metric not in METRICS:
        raise ValueError(f"--metric must be one of {', '.join(METRICS)}, got {metric!r}")
    if bins < 1:
        raise ValueError(f"--bins must be >= 1, got {bins}")
    column, scale, _ = METRICS[metric]
    rows = []
    for scenario, methods in runs.items():
        data = {m: {s: read_run(p, column) for s, p in seeds.items()} for m, seeds in methods.items()}
        top = max([float(st.max()) for ms in data.values() for st, _ in ms.values() if len(st)] or [0.0])
        if top <= 0:
            continue
        edges = np.linspace(0.0, top, bins + 1)
        centres = 0.5 * (edges[:-1] + edges[1:])
        for method in sorted(data):
            per = np.stack([bin_run(st, v * scale, edges) for st, v in data[method].values()])
            if per_seed is not None:
                per_seed[(scenario, method)] = (centres, per)
            n = np.isfinite(per).sum(0)
            with warnings.catch_warnings():  # all-NaN bins (no seed there) are dropped below
                warnings.simplefilter("ignore", RuntimeWarning)
                mean = np.nanmean(per, 0)
                std = np.nanstd(per, 0)
            for b in range(bins):
                if n[b] == 0:
                    continue
                rows.append({"scenario": scenario, "method": method, "metric": metric, "step": round(float(centres[b]), 3),
                             "step_lo": round(float(edges[b]), 3), "step_hi": round(float(edges[b + 1]), 3),
                             "mean": round(float(mean[b]), 5), "std": round(float(std[b]), 5), "n_seeds": int(n[b])})
    return rows


def _method_order(names):
    from training.methods import METHODS

    known = list(METHODS)
    return sorted(names, key=lambda m: (known.index(m) if m in known else len(known), m))


def plot(rows: list[dict], scenario: str, path, metric: str = "reward", seeds: dict | None = None,
         per_seed: dict | None = None):
    """Mean over seeds (bold) with a +-1 std band; with ``per_seed`` (see :func:`binned_curves`) also each seed's
    curve as a thin faint line."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.2), dpi=120)
    methods = _method_order({r["method"] for r in rows if r["scenario"] == scenario})
    for i, m in enumerate(methods):
        rs = [r for r in rows if r["scenario"] == scenario and r["method"] == m]
        x = np.array([r["step"] for r in rs])
        mu = np.array([r["mean"] for r in rs])
        sd = np.array([r["std"] for r in rs])
        k = (seeds or {}).get(m)
        line, = ax.plot(x, mu, label=f"{m} ({k} seed{'s' if k != 1 else ''})" if k else m, color=f"C{i}",
                        lw=2.2 if per_seed else 1.6)
        ax.fill_between(x, mu - sd, mu + sd, color=line.get_color(), alpha=0.12 if per_seed else 0.2, lw=0)
        if per_seed and (scenario, m) in per_seed:
            cx, per = per_seed[(scenario, m)]
            for curve in per:
                ax.plot(cx, curve, color=line.get_color(), lw=0.7, alpha=0.35)
    ax.set_xlabel("environment steps")
    ax.set_ylabel(METRICS[metric][2])
    ax.set_title(f"{scenario}: {METRICS[metric][2]} (mean ± std over seeds)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="best")
    fig.tight_layout()
    from sumo_bev.atomic import replacing

    p = Path(path)
    with replacing(p) as tmp:
        fig.savefig(tmp, format=p.suffix.lstrip(".") or "png")
    plt.close(fig)
    return str(p)


def make_curves(runs_dir, out, metric: str = "reward", bins: int = 50, methods=None, seed_lines: bool = False,
                finished_only: bool = False) -> dict:
    """Find runs, bin, write the PNG(s) and the CSV; returns {'pngs', 'csv', 'runs'}.

    methods: only these (method folder names); seed_lines: draw every seed's curve faintly under the mean;
    finished_only: only runs that wrote their final ``policy.pt`` (a run still training is left out)."""
    from sumo_bev.csvio import write_csv_atomic

    runs = find_runs(runs_dir)
    if finished_only:
        runs = {sc: {m: {k: f for k, f in seeds.items() if (f.parent / "policy.pt").is_file()} for m, seeds in ms.items()}
                for sc, ms in runs.items()}
        runs = {sc: {m: seeds for m, seeds in ms.items() if seeds} for sc, ms in runs.items()}
        runs = {sc: ms for sc, ms in runs.items() if ms}
        if not runs:
            raise FileNotFoundError(f"no finished training runs (with policy.pt) under {runs_dir}")
    if methods is not None:
        runs = {sc: {m: s for m, s in ms.items() if m in set(methods)} for sc, ms in runs.items()}
        runs = {sc: ms for sc, ms in runs.items() if ms}
        if not runs:
            raise FileNotFoundError(f"no training runs of {', '.join(methods)} under {runs_dir}")
    per_seed: dict | None = {} if seed_lines else None
    rows = binned_curves(runs, metric, bins, per_seed)
    out = Path(out)
    if not out.suffix:
        out = out.with_suffix(".png")
    scenarios = sorted({r["scenario"] for r in rows})
    pngs = []
    for sc in scenarios:
        path = out if len(scenarios) == 1 else out.with_name(f"{out.stem}_{sc}{out.suffix}")
        pngs.append(plot(rows, sc, path, metric, {m: len(s) for m, s in runs[sc].items()}, per_seed))
    csv_path = out.with_suffix(".csv")
    write_csv_atomic(csv_path, CSV_COLUMNS, rows)
    counts = {sc: {m: len(s) for m, s in ms.items()} for sc, ms in runs.items()}
    return {"pngs": pngs, "csv": str(csv_path), "runs": counts}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m evaluation.curves", description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", required=True, help="directory of training runs (runs/rl/<scenario> or runs/rl)")
    ap.add_argument("--out", required=True, help="PNG path, e.g. runs/eval/curves.png (CSV beside it)")
    ap.add_argument("--metric", default="reward", choices=sorted(METRICS))
    ap.add_argument("--bins", type=int, default=50, help="bins of the common step grid (default 50)")
    ap.add_argument("--methods", default=None, help="comma-separated method folders to plot (default: all)")
    ap.add_argument("--seed-lines", action="store_true", help="also draw each seed's curve (thin, faint)")
    a = ap.parse_args(argv)
    try:
        res = make_curves(a.runs, a.out, a.metric, a.bins, a.methods.split(",") if a.methods else None, a.seed_lines)
    except (FileNotFoundError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    import json

    print(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
