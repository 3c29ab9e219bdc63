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

from .protocol import PROTOCOL_KEYS, REFERENCES, eval_seed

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
            f"control '{cfg['control']}'{_other_controls(cfg)}, decision interval {_decision_s(cfg)} s, {_acting(cfg)}, fixed evaluation seeds "
            f"{(cfg.get('seeds') or {}).get('formula', '2**30 + run * 100000 + episode')} (the same for every method)")


def _other_controls(cfg: dict) -> str:
    """The rows whose trained policies act under another control than the table's (continuous-action agents)."""
    by: dict[str, set] = {}
    for p in cfg.get("policies", []):
        if p.get("kind") == "learned" and p.get("control", cfg["control"]) != cfg["control"]:
            by.setdefault(p["control"], set()).add(p["label"])
    return "".join(f" ({', '.join(sorted(labels))}: control '{c}')" for c, labels in sorted(by.items()))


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
                  title: str = "", episodes: list[dict] | None = None) -> list[dict]:
    """Write ``summary.csv``, ``tables.md`` and ``paired.csv`` of the evaluation folder ``out`` from its ``results``
    rows, its episode rows (``episodes``; None = read ``out/episodes.csv``) and its settings ``cfg`` (config.json's
    content); returns the summary rows.

    tables.md: the metric tables (:func:`render_tables`), then the outcome causes (:func:`render_causes`) and
    the paired differences of :func:`default_pairs` (:func:`paired_differences`, also in paired.csv)."""
    from sumo_bev.atomic import write_text
    from sumo_bev.csvio import read_csv, write_csv_atomic

    summ = summarise(results, cfg["scenario"])
    sort_rows(summ, order)
    write_csv_atomic(Path(out) / "summary.csv", SUMMARY_COLUMNS, summ)
    if episodes is None:
        episodes = read_csv(Path(out) / "episodes.csv")
    methods = [m for m in order if any(s["method"] == m for s in summ)] + \
        sorted({s["method"] for s in summ} - set(order))
    paired = paired_differences(episodes, cfg["scenario"], default_pairs(cfg, methods))
    text = render_tables(summ, cfg, order, style, title)
    extra = render_causes(episodes, cfg, methods) + render_paired(paired, cfg["scenario"]) if summ else []
    write_text(Path(out) / "tables.md", text + ("\n" + "\n".join(extra) if extra else ""), fsync=True)
    write_csv_atomic(Path(out) / "paired.csv", PAIRED_COLUMNS, paired)
    return summ


# --------------------------------------------------------------------------------------
# why episodes end: the outcome causes (sumo_bev.outcomes), per method x vehicles
# --------------------------------------------------------------------------------------

CAUSE_GROUPS = [
    ("Crashes by kind", "crash_", "share of all episodes that end in each kind of crash"),
    ("Timeouts by kind", "timeout_", "share of all episodes that reach the time limit, by what the ego did at the end"),
]
NOT_RECORDED = "not recorded"


def _causes():
    from sumo_bev.outcomes import CAUSES

    return CAUSES


def cause_breakdown(episodes: list[dict]) -> list[dict]:
    """Per method x vehicles: episodes, how many have a recorded cause, the count of each cause, and the
    episodes with a stop-line pass on yellow / on red (``yellow`` only where recorded)."""
    groups: dict = {}
    for r in episodes:
        groups.setdefault((r["method"], int(r["vehicles"])), []).append(r)
    out = []
    for (method, veh), rows in groups.items():
        rec = [r for r in rows if r.get("cause")]
        row = {"method": method, "vehicles": veh, "episodes": len(rows), "recorded": len(rec)}
        for c in _causes():
            row[c] = sum(r["cause"] == c for r in rec)
        row["other"] = len(rec) - sum(row[c] for c in _causes())
        row["passes_yellow"] = sum(int(r["yellow_lights"] or 0) > 0 for r in rec if r.get("yellow_lights") not in (None, ""))
        row["passes_red"] = sum(int(r["red_lights"]) > 0 for r in rows)
        out.append(row)
    return out


def _count(n: int, of: int) -> str:
    return f"{n} ({100 * n / of:.1f} %)" if of else "–"


def render_causes(episodes: list[dict], cfg: dict, methods: list[str]) -> list[str]:
    """Markdown: crashes by kind, timeouts by kind, stop-line passes by phase (counts and % of episodes per
    method x vehicles); a block whose episodes.csv has no cause column says "not recorded"."""
    from sumo_bev.outcomes import CRASH_CAUSES, TIMEOUT_CAUSES

    rows = cause_breakdown(episodes)
    sort_rows(rows, methods)
    scen = cfg["scenario"]
    out = []
    if not rows:
        return out
    if not any(r["recorded"] for r in rows):
        return [f"## Outcome causes ({scen})", "",
                f"Crashes and timeouts by kind, red-light passes by phase: {NOT_RECORDED} (this folder's episodes.csv "
                "was written before the evaluation recorded a cause per episode; see sumo_bev.outcomes).", ""]
    partial = any(r["recorded"] < r["episodes"] for r in rows)
    note = (f" A cell \"{NOT_RECORDED}\" counts the episodes written before the cause was recorded." if partial else "")
    for title, prefix, caption in CAUSE_GROUPS:
        kinds = CRASH_CAUSES if prefix == "crash_" else TIMEOUT_CAUSES
        head = "| Method | cars | episodes | " + " | ".join(k[len(prefix):].replace("_", " ") for k in kinds) + \
            (f" | {NOT_RECORDED}" if partial else "") + " |"
        out += [f"## {title} ({scen})", "",
                f"{title}: {caption} (definitions: sumo_bev.outcomes, the evaluation docs' \"Why episodes end\"); "
                f"count (% of the cell's episodes), all runs together.{note}", "", head,
                "|---|---|---|" + "---|" * (len(kinds) + partial)]
        for r in rows:
            n = r["episodes"]
            cells = [_count(r[k], n) for k in kinds] + ([_count(n - r["recorded"], n)] if partial else [])
            out.append(f"| {r['method']} | {r['vehicles']} | {n} | " + " | ".join(cells) + " |")
        out.append("")
    out += [f"## Red-light passes by phase ({scen})", "",
            "Episodes with at least one stop-line crossing on yellow (no penalty) and on red (the red-light % of "
            "Table III), count (% of the cell's episodes), all runs together.", "",
            "| Method | cars | episodes | yellow | red |", "|---|---|---|---|---|"]
    for r in rows:
        n = r["episodes"]
        yellow = _count(r["passes_yellow"], n) if r["recorded"] == n else NOT_RECORDED
        out.append(f"| {r['method']} | {r['vehicles']} | {n} | {yellow} | {_count(r['passes_red'], n)} |")
    out.append("")
    return out


# --------------------------------------------------------------------------------------
# paired comparisons: the same evaluation seeds for every method
# --------------------------------------------------------------------------------------

BOOTSTRAP_SAMPLES = 4000
BOOTSTRAP_SEED = 0
HEADLINE_PAIR = ("ours", "dqn_rec")
PAIRED_COLUMNS = ["scenario", "a", "b", "vehicles", "runs", "seeds",
                  "success_diff", "success_lo", "success_hi", "success_lo_episodes", "success_hi_episodes",
                  "crash_diff", "crash_lo", "crash_hi", "crash_lo_episodes", "crash_hi_episodes"]


def parse_pair(text: str) -> tuple[str, str]:
    parts = [p.strip() for p in str(text).split(",")]
    if len(parts) != 2 or not all(parts) or parts[0] == parts[1]:
        raise ValueError(f"--pair: expected two different row labels A,B, got {text!r}")
    return parts[0], parts[1]


def default_pairs(cfg: dict, methods: list[str]) -> list[tuple[str, str]]:
    """The pairs a folder's tables compare: ``HEADLINE_PAIR`` (ours, dqn_rec) where both rows exist, the pairs
    given with ``--pair`` (config.json's ``pairs``), then every learned row against ``rule``."""
    pairs = [HEADLINE_PAIR] if all(m in methods for m in HEADLINE_PAIR) else []
    pairs += [parse_pair(p) for p in cfg.get("pairs", [])]
    kinds = {p["label"]: p.get("kind") for p in cfg.get("policies", [])}
    if "rule" in methods:
        pairs += [(m, "rule") for m in methods if m != "rule" and kinds.get(m) == "learned"]
    return list(dict.fromkeys(p for p in pairs if p[0] in methods and p[1] in methods))


def _bootstrap(d: np.ndarray, rng: np.random.Generator, samples: int) -> tuple[np.ndarray, np.ndarray]:
    """Bootstrap means of per-seed differences d (runs x episodes x metrics): (runs and episodes resampled,
    episodes resampled within each run), each (samples, metrics)."""
    r, n, _ = d.shape
    runs = rng.integers(r, size=(samples, r))
    eps = rng.integers(n, size=(samples, r, n))
    both = d[runs[:, :, None], eps].mean(axis=(1, 2))
    within = d[np.arange(r)[None, :, None], eps].mean(axis=(1, 2))
    return both, within


def paired_differences(episodes: list[dict], scenario: str, pairs: list[tuple[str, str]],
                       samples: int = BOOTSTRAP_SAMPLES, seed: int = BOOTSTRAP_SEED) -> list[dict]:
    """Per pair (A, B) and vehicle count: the mean over evaluation seeds of A's minus B's success and crash
    (percentage points), with two bootstrap 95 % intervals (2.5th and 97.5th percentiles).

    The episodes are matched by seed (every method drives the same seeds: evaluation.protocol.eval_seed).
    ``*_lo``/``*_hi`` resample the runs, then the episodes within each drawn run: a run is one trained agent
    per method under --seeds-as-runs (run i = training seed i), so this interval holds the spread between
    training seeds and speaks for the method. ``*_lo_episodes``/``*_hi_episodes`` resample only the episodes
    within each run: they speak for these agents on this traffic. Cells whose runs have different episode
    counts, or seeds one of the rows lacks, use the seeds both have (runs of equal size only).
    Each cell draws from its own generator seeded with ``seed`` (deterministic, independent of other cells).
    """
    by: dict = {}
    for r in episodes:
        by[(r["method"], int(r["vehicles"]), int(r["seed"]))] = r
    out = []
    for a, b in pairs:
        vehicles = sorted({v for (m, v, _) in by if m == a} & {v for (m, v, _) in by if m == b})
        for v in vehicles:
            runs: dict = {}
            for (m, vv, s), ra in by.items():
                if m != a or vv != v or (b, v, s) not in by:
                    continue
                rb = by[(b, v, s)]
                runs.setdefault(int(ra["run"]), []).append(
                    (s, int(ra["success"]) - int(rb["success"]), int(ra["crash"]) - int(rb["crash"])))
            if not runs:
                continue
            n = min(len(x) for x in runs.values())
            d = np.array([[x[1:] for x in sorted(runs[k])[:n]] for k in sorted(runs)], dtype=np.float64) * 100
            both, within = _bootstrap(d, np.random.default_rng(seed), samples)
            mean = d.mean(axis=(0, 1))
            row = {"scenario": scenario, "a": a, "b": b, "vehicles": v, "runs": d.shape[0], "seeds": d.shape[0] * n}
            for j, metric in enumerate(("success", "crash")):
                lo, hi = np.percentile(both[:, j], [2.5, 97.5])
                lo_e, hi_e = np.percentile(within[:, j], [2.5, 97.5])
                row.update({f"{metric}_diff": mean[j], f"{metric}_lo": lo, f"{metric}_hi": hi,
                            f"{metric}_lo_episodes": lo_e, f"{metric}_hi_episodes": hi_e})
            out.append(round_floats(row, 2))
    return out


def ci_text(row: dict, metric: str, suffix: str = "") -> str:
    """A paired row's 95 % interval of ``metric`` as the tables write it: ``[lo, hi]``, `` *`` when it excludes 0."""
    lo, hi = float(row[f"{metric}_lo{suffix}"]), float(row[f"{metric}_hi{suffix}"])
    mark = "" if lo <= 0 <= hi else " *"
    return f"[{lo:+.1f}, {hi:+.1f}]{mark}"


def render_paired(rows: list[dict], scenario: str, heading: str = "##") -> list[str]:
    """Markdown table of :func:`paired_differences` rows."""
    if not rows:
        return []
    out = [f"{heading} Paired differences ({scenario})", "",
           "A − B per evaluation seed (both rows drove the same seeds), mean over the seeds in percentage points, "
           f"with bootstrap 95 % intervals ({BOOTSTRAP_SAMPLES} resamples, fixed generator): \"runs + episodes\" "
           "resamples the runs (one trained agent each under --seeds-as-runs), then the episodes within them — the "
           "uncertainty about the method; \"episodes\" resamples the episodes within each run — about these agents. "
           "* marks an interval that excludes 0. Success: positive = A succeeds more often; crash: negative = A "
           "crashes less often.", "",
           "| A − B | cars | seeds | success Δ | 95 % CI (runs + episodes) | 95 % CI (episodes) | crash Δ | "
           "95 % CI (runs + episodes) | 95 % CI (episodes) |",
           "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        out.append(f"| {r['a']} − {r['b']} | {r['vehicles']} | {r['seeds']} | {float(r['success_diff']):+.1f} | "
                   f"{ci_text(r, 'success')} | {ci_text(r, 'success', '_episodes')} | {float(r['crash_diff']):+.1f} | "
                   f"{ci_text(r, 'crash')} | {ci_text(r, 'crash', '_episodes')} |")
    out.append("")
    return out


# --------------------------------------------------------------------------------------
# the command: rebuild a folder's tables, and the paired differences of several folders
# --------------------------------------------------------------------------------------


def rebuild_folder(folder, pairs=()) -> list[dict]:
    """Rewrite ``summary.csv``, ``tables.md`` and ``paired.csv`` of an evaluation folder from its ``results.csv``,
    ``episodes.csv`` and ``config.json`` (rows in results.csv's order, the title of the tables.md there); extra
    `pairs` ("A,B") are added to config.json's ``pairs``. Returns the folder's paired-difference rows."""
    import json

    from sumo_bev.atomic import write_text
    from sumo_bev.csvio import read_csv

    folder = Path(folder)
    cfg_path = folder / "config.json"
    if not cfg_path.is_file():
        raise FileNotFoundError(f"{folder}: no config.json (not an evaluation folder)")
    cfg = json.loads(cfg_path.read_text())
    if pairs:
        cfg["pairs"] = list(dict.fromkeys(list(cfg.get("pairs", [])) + [",".join(parse_pair(p)) for p in pairs]))
        write_text(cfg_path, json.dumps(cfg, indent=1, default=str) + "\n", fsync=True)
    results = read_csv(folder / "results.csv")
    old = (folder / "tables.md").read_text().splitlines()[:1] if (folder / "tables.md").is_file() else []
    title = old[0][2:] if old and old[0].startswith("# ") and old[0] != "# Evaluation" else ""
    style = "generalise" if "generalisation" in cfg else "separate"
    order = list(dict.fromkeys(r["method"] for r in results))
    episodes = read_csv(folder / "episodes.csv")
    write_summary(folder, results, cfg, order, style, title, episodes=episodes)
    return read_csv(folder / "paired.csv")


def folder_paired(folder) -> list[dict]:
    """The paired-difference rows of an evaluation folder (its default pairs), computed from its config.json and
    episodes.csv (writes nothing; [] for a folder without them)."""
    import json

    from sumo_bev.csvio import read_csv

    folder = Path(folder)
    if not (folder / "config.json").is_file():
        return []
    cfg = json.loads((folder / "config.json").read_text())
    episodes = read_csv(folder / "episodes.csv")
    methods = table_order(list(dict.fromkeys(r["method"] for r in episodes)))
    return paired_differences(episodes, cfg["scenario"], default_pairs(cfg, methods))


ACROSS_KEYS = tuple(k for k in PROTOCOL_KEYS if k != "control")
"""What two evaluation folders must share for their rows to be paired seed by seed (:func:`paired_across`): the
protocol (evaluation.protocol.PROTOCOL_KEYS) but the table's control, which only the reference rows follow."""


def paired_across(folders, pairs) -> list[dict]:
    """Paired differences of rows that lie in different evaluation folders (e.g. a published run's rows against a
    later run's): the folders of one scenario are joined by episode seed when they share the protocol
    (:data:`ACROSS_KEYS`; else ValueError naming the setting), a row found in several of them must have the same
    episodes there (a reference row evaluated twice), and each pair ("A,B") whose rows both exist gives its cells.
    Writes nothing."""
    import json

    from sumo_bev.csvio import read_csv

    pairs = [parse_pair(p) for p in pairs]
    first: dict[str, tuple[dict, Path]] = {}  # scenario -> the first folder's config and path
    merged: dict[str, dict] = {}  # scenario -> {(method, vehicles, seed): episode row}
    for f in map(Path, folders):
        if not (f / "config.json").is_file():
            raise FileNotFoundError(f"{f}: no config.json (not an evaluation folder)")
        cfg = json.loads((f / "config.json").read_text())
        cfg0, f0 = first.setdefault(cfg["scenario"], (cfg, f))
        diff = [k for k in ACROSS_KEYS if json.dumps(cfg0.get(k), sort_keys=True) != json.dumps(cfg.get(k), sort_keys=True)]
        if diff:
            raise ValueError(f"{f} and {f0} were evaluated with other settings ({', '.join(diff)}): their rows "
                             f"cannot be paired seed by seed")
        rows = merged.setdefault(cfg["scenario"], {})
        for r in read_csv(f / "episodes.csv"):
            key = (r["method"], r["vehicles"], r["seed"])
            if key in rows and any(rows[key][k] != r[k] for k in ("run", "success", "crash", "steps")):
                raise ValueError(f"row {r['method']!r} is in {f} and another folder with other episodes "
                                 f"({r['vehicles']} vehicles, seed {r['seed']}): give it another label")
            rows.setdefault(key, r)
    out = []
    for scenario, rows in merged.items():
        out += paired_differences(list(rows.values()), scenario, pairs)
    return out


def write_paired(prefix, folders, rows: list[dict]) -> list[str]:
    """PREFIX.md (one table per scenario) and PREFIX.csv of the paired rows of several folders; returns the lines."""
    from sumo_bev.atomic import write_text
    from sumo_bev.csvio import write_csv_atomic

    lines = ["# Paired differences", "",
             f"Folders: {', '.join(f'`{Path(f).as_posix()}`' for f in folders)}; each scenario's rows from its "
             "episodes.csv (python -m evaluation.tables).", ""]
    for scen in dict.fromkeys(r["scenario"] for r in rows):
        lines += render_paired([r for r in rows if r["scenario"] == scen], scen)
    write_text(Path(str(prefix) + ".md"), "\n".join(lines), fsync=True)
    write_csv_atomic(Path(str(prefix) + ".csv"), PAIRED_COLUMNS, rows)
    return lines


def main(argv=None) -> int:
    import argparse
    import sys

    ap = argparse.ArgumentParser(
        prog="python -m evaluation.tables",
        description="Rebuild the tables of evaluation folders (summary.csv, tables.md with the outcome causes and the "
                    "paired differences, paired.csv) from their episodes.csv, results.csv and config.json; with --out, "
                    "also write the paired differences of all of them to OUT.md and OUT.csv.")
    ap.add_argument("folders", nargs="+", help="evaluation folders (written by evaluation.evaluate or the pipeline)")
    ap.add_argument("--pair", action="append", default=[], metavar="A,B",
                    help="also compare rows A and B seed by seed (repeat for more; ours,dqn_rec and every learned row "
                         "against rule are always there); kept in each folder's config.json")
    ap.add_argument("--out", metavar="PREFIX", help="write the paired differences of every folder to PREFIX.md and PREFIX.csv")
    ap.add_argument("--across", action="store_true",
                    help="pair the --pair rows across the folders (of one scenario, evaluated with the same protocol and "
                         "seeds) instead of within each; the folders are read, not rewritten; needs --out")
    a = ap.parse_args(argv)
    if a.across and not (a.out and a.pair):
        ap.error("--across needs --out and at least one --pair")
    try:
        rows = []
        if a.across:
            rows = paired_across(a.folders, a.pair)
        for f in ([] if a.across else a.folders):
            rows += rebuild_folder(f, a.pair)
    except (FileNotFoundError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if a.out:
        print("\n".join(write_paired(a.out, a.folders, rows)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
