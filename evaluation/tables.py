"""Aggregation and tables of an evaluation: per-run metrics, the summary over runs, the Markdown tables.

:func:`result_row` turns one run's episode rows into its metrics (a ``results.csv`` row),
:func:`summarise` gives mean and population std over the runs per method x vehicles
(``summary.csv``) and :func:`render_tables` the Markdown tables shaped like the paper's
(``tables.md``: rows = methods in :func:`table_order`, columns = vehicle counts, one table per
metric); :func:`write_summary` writes the last two. Everything here is computed from the rows
alone, so a folder's files can be rebuilt from its ``episodes.csv`` and ``config.json``.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from sumo_bev.config import EnvConfig

from .protocol import REFERENCES, eval_seed

# metric, title, better ('min' | 'max' | None), decimals
METRICS = [
    ("crash_pct", "Crash %", "min", 1),
    ("success_pct", "Success %", "max", 1),
    ("red_light_pct", "Red-light passing %", "min", 1),
    ("off_road_pct", "Off-road %", "min", 1),
    ("timeout_pct", "Timeout %", None, 1),
    ("mean_reward", "Mean episode reward", "max", 1),
    ("mean_length_s", "Mean episode length (s)", None, 1),
]
METRIC_NAMES = [m[0] for m in METRICS]
SUMMARY_COLUMNS = ["scenario", "method", "vehicles", "runs", "episodes_per_run"] + \
    [f"{m}_{s}" for m in METRIC_NAMES for s in ("mean", "std")]


def _f(x) -> float:
    return float(x)


def table_order(labels: list[str]) -> list[str]:
    """Table rows: the known methods in their registry order (the paper's agent, its ablations, the baselines), then
    the reference rows, then any other label in the order given; the same order however the rows were added."""
    from training.methods import METHODS

    known = list(METHODS) + list(REFERENCES)
    first = {m: i for i, m in enumerate(dict.fromkeys(labels))}
    return sorted(first, key=lambda m: (known.index(m) if m in known else len(known), first[m]))


def run_metrics(rows: list[dict]) -> dict:
    """Metrics of one run from its episode rows."""
    n = len(rows)
    m = lambda k: float(np.mean([_f(r[k]) for r in rows])) if n else float("nan")  # noqa: E731
    return {"episodes": n, "crash_pct": 100 * m("crash"), "success_pct": 100 * m("success"),
            "red_light_pct": 100 * m("red_light"), "off_road_pct": 100 * m("off_road"), "timeout_pct": 100 * m("timeout"),
            "mean_reward": m("reward"), "mean_length_s": m("length_s"), "red_lights_per_episode": m("red_lights")}


def result_row(scenario: str, method: str, vehicles, run, episodes: list[dict], seed_base: int) -> dict:
    """The ``results.csv`` row of one run: its metrics from its episode rows, rounded."""
    return round_floats({"scenario": scenario, "method": method, "vehicles": vehicles, "run": run,
                         **run_metrics(episodes), "first_seed": eval_seed(run, 0, seed_base)})


def sort_rows(rows: list[dict], order: list[str]) -> None:
    """Sort episode, result or summary rows in place: by method as in ``order`` (others last), vehicles, run,
    episode."""
    rows.sort(key=lambda r: (order.index(r["method"]) if r["method"] in order else len(order), int(r["vehicles"]),
                             int(r.get("run", 0)), int(r.get("episode", 0))))


def round_floats(row: dict, nd=4) -> dict:
    """``row`` with its floats rounded to ``nd`` decimals (what the CSVs hold)."""
    return {k: (round(v, nd) if isinstance(v, float) else v) for k, v in row.items()}


def summarise(results: list[dict], scenario: str) -> list[dict]:
    """Mean and population std (ddof=0) over the runs, per method x vehicles."""
    groups: dict = {}
    for r in results:
        groups.setdefault((r["method"], int(r["vehicles"])), []).append(r)
    out = []
    for (method, veh), rs in groups.items():
        row = {"scenario": scenario, "method": method, "vehicles": veh, "runs": len(rs),
               "episodes_per_run": int(rs[0]["episodes"])}
        for m in METRIC_NAMES:
            vals = np.array([_f(r[m]) for r in rs])
            row[f"{m}_mean"] = float(vals.mean())
            row[f"{m}_std"] = float(vals.std(ddof=0))
        out.append(round_floats(row))
    return out


def _fmt(mean, std, nd):
    return f"{mean:.{nd}f} ± {std:.{nd}f}"


def _cells(summary, methods, vehicles, metric, better, nd, bold=True):
    idx = {(s["method"], int(s["vehicles"])): s for s in summary}
    best = {}
    if better and bold and len(methods) > 1:
        for v in vehicles:
            vals = [_f(idx[(m, v)][f"{metric}_mean"]) for m in methods if (m, v) in idx]
            if vals and len({round(x, nd) for x in vals}) > 1:  # no bold when every method ties
                best[v] = min(vals) if better == "min" else max(vals)
    cells = {}
    for m in methods:
        for v in vehicles:
            s = idx.get((m, v))
            if s is None:
                cells[(m, v)] = "–"
                continue
            mean, std = _f(s[f"{metric}_mean"]), _f(s[f"{metric}_std"])
            t = _fmt(mean, std, nd)
            if v in best and round(mean, nd) == round(best[v], nd):
                t = f"**{t}**"
            cells[(m, v)] = t
    return cells


def _protocol_text(cfg: dict, runs: int) -> str:
    seeds = (" (run i = the agent of training seed i for methods with several seeds; a reference row drives "
             "every run)") if cfg.get("seeds_as_runs") else ""
    return (f"{runs} run{'s' if runs != 1 else ''} of {cfg['episodes']} episode{'s' if cfg['episodes'] != 1 else ''} each{seeds}, mean ± std over the runs "
            f"(population std, ddof=0); scenario {cfg['scenario']}, {cfg['aggressive'] * 100:g} % aggressive drivers, "
            f"control '{cfg['control']}', decision interval {_decision_s(cfg)} s, {_acting(cfg)}, fixed evaluation seeds "
            f"{(cfg.get('seeds') or {}).get('formula', '2**30 + run * 100000 + episode')} (the same for every method)")


def _acting(cfg: dict) -> str:
    """How the rows' trained policies act, for the captions."""
    learned = [p for p in cfg.get("policies", []) if p.get("kind") == "learned"]
    behaviour = sorted({p["label"] for p in learned if p.get("act", "greedy") != "greedy"})
    if not behaviour:
        return "greedy policies"
    greedy = " and the other trained rows greedily" if any(p["label"] not in behaviour for p in learned) else ""
    return (f"{', '.join(behaviour)} acting as at the end of training (DQN: epsilon-greedy with the run's eps_end; "
            f"SAC: sampling the actor){greedy}")


def _decision_s(cfg: dict):
    return (cfg.get("env") or {}).get("decision_s", EnvConfig().decision_s)


def metric_caption(metric: str) -> str:
    return {
        "crash_pct": "share of episodes that end in a collision",
        "success_pct": "share of episodes in which the ego reaches its goal (an episode that passed a red light "
                       "and then reached the goal counts as a success, as in the paper)",
        "red_light_pct": "share of episodes with at least one red-light crossing by the ego (the episode goes on "
                         "after a crossing; the paper's Table III reports it for 100 cars only)",
        "off_road_pct": "share of episodes that end with the ego off the drivable area",
        "timeout_pct": "share of episodes that reach the time limit without a collision, goal or off-road ending "
                       "(crash, success, off-road and timeout add up to 100 %)",
        "mean_reward": "mean return (sum of rewards) per episode",
        "mean_length_s": "mean episode length in simulated seconds",
    }[metric]


def render_tables(summary: list[dict], cfg: dict, methods: list[str], style: str = "separate", title: str = "") -> str:
    """Markdown tables: rows = methods, columns = vehicle counts; 'separate' = one table per metric (Tables I-III),
    'generalise' = one table with a block of rows per metric (Table IV), then the separate ones."""
    vehicles = sorted({int(s["vehicles"]) for s in summary})
    runs = max([int(s["runs"]) for s in summary] or [0])
    methods = [m for m in methods if any(s["method"] == m for s in summary)] + \
        sorted({s["method"] for s in summary} - set(methods))
    out = [f"# {title or 'Evaluation'}", "", _protocol_text(cfg, runs) + ".", ""]
    if not summary:
        return "\n".join(out + ["(no results yet)", ""])
    head = "| Method | " + " | ".join(f"{v} cars" for v in vehicles) + " |"
    rule = "|---|" + "---|" * len(vehicles)
    if style == "generalise":
        trained = ", ".join(sorted({str(p.get("trained_on")) for p in cfg.get("policies", []) if p.get("trained_on")}))
        out += [f"## Table IV: generalisation (trained on {trained or '?'}, evaluated on {cfg['scenario']} "
                f"without further training)", "",
                "Crash %, success % and red-light passing % (share of episodes with at least one red-light crossing); "
                + _protocol_text(cfg, runs) + ".", "",
                "| Metric | Method | " + " | ".join(f"{v} cars" for v in vehicles) + " |",
                "|---|---|" + "---|" * len(vehicles)]
        for metric, name, better, nd in METRICS[:3]:
            cells = _cells(summary, methods, vehicles, metric, better, nd)
            for i, m in enumerate(methods):
                out.append(f"| {name if i == 0 else ''} | {m} | " + " | ".join(cells[(m, v)] for v in vehicles) + " |")
        out.append("")
    numbers = {"crash_pct": "I", "success_pct": "II", "red_light_pct": "III"} if style == "separate" else {}
    for metric, name, better, nd in METRICS:
        label = f"Table {numbers[metric]}: {name}" if metric in numbers else name
        out += [f"## {label} ({cfg['scenario']})", "",
                f"{name}: {metric_caption(metric)}; {_protocol_text(cfg, runs)}"
                + ("; best per column in bold." if better and len(methods) > 1 else "."), "", head, rule]
        cells = _cells(summary, methods, vehicles, metric, better, nd)
        for m in methods:
            out.append(f"| {m} | " + " | ".join(cells[(m, v)] for v in vehicles) + " |")
        out.append("")
    return "\n".join(out)


def write_summary(out, results: list[dict], cfg: dict, order: list[str], style: str = "separate",
                  title: str = "") -> list[dict]:
    """Write ``summary.csv`` and ``tables.md`` of the evaluation folder ``out`` from its ``results`` rows and its
    settings ``cfg`` (config.json's content); returns the summary rows."""
    from sumo_bev.atomic import write_text
    from sumo_bev.csvio import write_csv_atomic

    summ = summarise(results, cfg["scenario"])
    sort_rows(summ, order)
    write_csv_atomic(Path(out) / "summary.csv", SUMMARY_COLUMNS, summ)
    write_text(Path(out) / "tables.md", render_tables(summ, cfg, order, style, title), fsync=True)
    return summ
