"""The report of a pipeline run: ``<root>/README.md``, rebuilt from whatever units have finished.

It puts the run's Tables I-IV next to the paper's numbers (:mod:`evaluation.paper_numbers`) row
by row, links the full tables, the learning curves, Fig. 9 and the recordings, and states the
profile, the commit, the seeds and the wall time of every stage (``units.csv``). A cell
whose evaluation has not run yet reads "not run yet"; nothing is filled in by hand. It reads the
run's plan (:mod:`evaluation.pipeline.plan`: which units there are, which have finished) and the
finished files (summaries, ``units.csv``, training logs, recordings); it runs nothing, and needs no
model file (a published copy of a run, without its dataset and ``.pt`` files, gives the same report).

    python -m evaluation.report --root docs/results/reproduce/cpu       # the profile the run wrote (profile.yaml)
"""
from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

from sumo_bev.csvio import read_csv

from .paper_numbers import paper_row, paper_tables
from .pipeline.plan import agent_finished, curve_dir, dataset_size_methods, finished_units, plan, read_units
from .pipeline.profiles import load_profile, profile_names
from .protocol import gif_name

METRIC_TITLES = {"crash_pct": "crash %", "success_pct": "success %", "red_light_pct": "red-light passing %"}
STAGE_NAMES = {"dataset": "dataset", "vae": "VAEs", "figures": "Fig. 9", "rl": "agents",
               "select": "snapshot selection", "eval": "Tables I-III",
               "generalise": "Table IV", "record": "recordings"}


def _commit() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                              check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def _summary(folder: Path) -> dict:
    """{(method, vehicles): summary row} of one evaluation folder."""
    return {(r["method"], int(r["vehicles"])): r for r in read_csv(folder / "summary.csv")}


def _cell(row: dict | None, metric: str) -> str:
    if row is None:
        return "not run yet"
    return f"{float(row[f'{metric}_mean']):.1f} ± {float(row[f'{metric}_std']):.1f}"


def side_by_side(summary: dict, scenario: str, methods, references, vehicles, metric: str) -> list[str]:
    """Markdown rows: method | paper at each vehicle count | sumo-bev at each vehicle count."""
    paper = paper_tables().get((scenario, metric), {})
    vs = [v for v in vehicles if metric != "red_light_pct" or v == max(vehicles)]
    head = ("| method | " + " | ".join(f"paper {v}" for v in vs) + " | "
            + " | ".join(f"sumo-bev {v}" for v in vs) + " |")
    out = [head, "|---|" + "---|" * (2 * len(vs))]
    for m in list(methods) + list(references):
        p = paper.get(paper_row(m), {})
        cells = [f"{p[v][0]:g} ± {p[v][1]:g}" if v in p else "–" for v in vs]
        cells += [_cell(summary.get((m, v)), metric) for v in vs]
        out.append(f"| {m} | " + " | ".join(cells) + " |")
    return out


def orderings(summary: dict, scenario: str, methods, vehicles, metric: str) -> list[str]:
    """One line per vehicle count: the paper's and this run's order of the methods both have, best first."""
    paper = paper_tables().get((scenario, metric), {})
    better_low = metric != "success_pct"
    out = []
    for v in vehicles:
        both = [m for m in methods if v in paper.get(paper_row(m), {}) and (m, v) in summary]
        if len(both) < 2:
            continue
        ours = {m: float(summary[(m, v)][f"{metric}_mean"]) for m in both}
        theirs = {m: paper[paper_row(m)][v][0] for m in both}
        rank = lambda d: sorted(d, key=lambda m: d[m] if better_low else -d[m])  # noqa: E731
        a, b = rank(theirs), rank(ours)
        same = "the same order" if a == b else (f"the same best ({a[0]})" if a[0] == b[0] else "a different best")
        out.append(f"- {v} cars, {METRIC_TITLES[metric]}: paper {' > '.join(a)}; sumo-bev {' > '.join(b)} ({same})")
    return out


def _runs_text(summary: dict) -> str:
    rows = list(summary.values())
    if not rows:
        return ""
    runs = sorted({int(r["runs"]) for r in rows})
    eps = sorted({int(r["episodes_per_run"]) for r in rows})
    return (f"{'/'.join(map(str, runs))} runs × {'/'.join(map(str, eps))} episodes per cell "
            f"(the paper: 3 × 100).")


def end_of_training(runs_dir: Path, scenario: str, methods, total_steps: int, share: float = 0.2) -> list[str]:
    """Markdown rows: each method's training episodes that ended in the last ``share`` of its decisions (the
    curves' final stretch), success / crash / timeout % as mean ± std over its finished seeds (population std).
    A seed has finished when it wrote its policy.pt or (a published copy, without it) its summary.json says so."""
    import numpy as np

    lo = (1.0 - share) * total_steps
    out = ["| method | seeds | episodes | success % | crash % | timeout % |", "|---|---|---|---|---|---|"]
    for m in methods:
        per_seed, n_eps = [], 0
        for d in sorted((runs_dir / scenario / m).glob("seed*")):
            if not (((d / "policy.pt").is_file() or agent_finished(d, total_steps)) and (d / "episodes.csv").is_file()):
                continue  # still training
            rows = [r for r in read_csv(d / "episodes.csv") if float(r["step"]) > lo and r.get("interrupted") != "1"]
            if rows:
                per_seed.append([100.0 * np.mean([float(r[k]) for r in rows]) for k in ("success", "crash", "timeout")])
                n_eps += len(rows)
        if not per_seed:
            out.append(f"| {m} | 0 | – | not run yet | not run yet | not run yet |")
            continue
        a = np.asarray(per_seed)
        cells = [f"{a[:, i].mean():.1f} ± {a[:, i].std():.1f}" for i in range(3)]
        out.append(f"| {m} | {len(per_seed)} | {n_eps} | " + " | ".join(cells) + " |")
    return out


def recording_rows(root: Path) -> list[str]:
    """Markdown rows: every recorded episode under ``eval/recordings_<scenario>/`` with its outcome and its GIF."""
    out = []
    for folder in sorted(root.glob("eval/recordings_*")):
        for r in read_csv(folder / "episodes.csv"):
            gif = folder / "gifs" / gif_name(r["method"], r["vehicles"], r["run"], r["episode"])
            if not gif.is_file():
                continue
            outcome = next((k for k in ("success", "crash", "off_road", "timeout", "ego_removed") if int(r[k])), "none")
            red = " (passed a red light)" if int(r["red_light"]) else ""
            rel = gif.relative_to(root).as_posix()
            out.append(f"| {folder.name.removeprefix('recordings_')} | {r['method']} | {outcome}{red} | "
                       f"{float(r['length_s']):.1f} | {float(r['progress_m']):.0f} | [{gif.name}]({rel}) |")
    return ["| scenario | method | outcome | length (s) | arc length along the route at the end (m) | recording |",
            "|---|---|---|---|---|---|"] + out if out else []


def stage_times(root: Path) -> list[str]:
    stages: dict = {}
    for r in read_units(root / "units.csv").values():  # rows of older runs read as one start
        s = stages.setdefault(r["unit"].split("/")[0], {"done": 0, "stopped": 0, "failed": 0, "wall": 0.0,
                                                         "starts": 0, "start": [], "end": []})
        s[r["status"] if r["status"] in ("done", "stopped") else "failed"] += 1
        s["wall"] += r["wall_s_all"]  # every start of a resumed unit
        s["starts"] += r["starts"]
        s["start"].append(r["start"])
        s["end"].append(r["start"] + r["wall_s"])
    out = ["| stage | units (done / stopped, to resume / failed) | starts | sum of unit wall times, every start | "
           "first start → last end |", "|---|---|---|---|---|"]
    hm = lambda s: f"{s / 3600:.2f} h" if s >= 3600 else f"{s / 60:.1f} min"  # noqa: E731
    for k, s in stages.items():
        span = max(s["end"]) - min(s["start"])
        out.append(f"| {STAGE_NAMES.get(k, k)} | {s['done']} / {s['stopped']} / {s['failed']} | {s['starts']} | "
                   f"{hm(s['wall'])} | {hm(span)} |")
    return out


def failed_units(root: Path) -> list[str]:
    """Markdown bullets: the units whose last start failed, each with why (``units.csv``'s ``error``: the unit, and
    under Ray the node and Ray's error); the next run of the pipeline starts them again."""
    rows = [r for r in read_units(root / "units.csv").values() if r["status"] == "failed"]
    if not rows:
        return []
    return ["Failed at their last start (the next run starts them again, from their checkpoints):", ""] + [
        f"- `{r['unit']}`: {(r.get('error') or 'see ' + str(r.get('log') or 'its log')).replace('|', '/')}"
        for r in rows] + [""]


def paired_section(root: Path, profile) -> list[str]:
    """``ours`` - ``dqn_rec`` per evaluation seed in every finished evaluation folder (Tables I-IV), and
    ``<root>/paired.md`` + ``paired.csv`` with every default pair (:func:`evaluation.tables.default_pairs`)."""
    from .tables import HEADLINE_PAIR, folder_paired, write_paired

    names = [s for s in profile.scenarios] + (["generalise"] if profile.generalise and "intersection5" in
                                              profile.scenarios else [])
    folders = [root / "eval" / n for n in names if (root / "eval" / n / "episodes.csv").is_file()]
    rows = [r for f in folders for r in folder_paired(f)]
    if not rows:
        return []
    write_paired(root / "paired", folders, rows)
    a, b = HEADLINE_PAIR
    head = [r for r in rows if (r["a"], r["b"]) == HEADLINE_PAIR]
    out = [f"## Paired differences: `{a}` − `{b}`", "",
           f"{a} − {b} per evaluation seed (both drove the same seeds), mean over the seeds in percentage points, with "
           "a bootstrap 95 % interval that resamples the runs (one trained agent each) and the episodes within them "
           "(intervals over episodes only, and every learned row against `rule`: [paired.md](paired.md)).", "",
           "| scenario | cars | seeds | success Δ | 95 % CI | crash Δ | 95 % CI |", "|---|---|---|---|---|---|---|"]
    for r in head:
        out.append(f"| {r['scenario']} | {r['vehicles']} | {r['seeds']} | {float(r['success_diff']):+.1f} | "
                   f"[{float(r['success_lo']):+.1f}, {float(r['success_hi']):+.1f}] | {float(r['crash_diff']):+.1f} | "
                   f"[{float(r['crash_lo']):+.1f}, {float(r['crash_hi']):+.1f}] |")
    return out + [""]


def write_report(profile, root, when: float | None = None, commit: str | None = None) -> str:
    """Write ``<root>/README.md`` from the plan of ``profile`` and the finished files under ``root``; returns its path.

    when (epoch seconds, default now) and commit (default the checkout's HEAD) are the stamp of its first lines."""
    root = Path(root)
    units = plan(profile, root)
    done = finished_units(units, root)
    per_stage: dict = {}
    for u in units:
        d = per_stage.setdefault(u.stage, [0, 0])
        d[0] += u.key in done
        d[1] += 1
    lines = [f"# The paper's experiments, profile `{profile.name}`", "",
             f"Produced by `python -m evaluation.pipeline --profile {profile.name} --root {root.as_posix()}` "
             f"(report rebuilt {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime(when))} "
             f"at commit {commit or _commit()}). "
             "Every number below is read from the files of this folder; a cell that says \"not run yet\" has no "
             "finished evaluation.", ""]
    if profile.description:
        lines += ["**Profile.** " + profile.description, ""]
    lines += [f"Seeds {profile.seeds}; {profile.rl_steps:,} decisions per agent; tables at "
              f"{'/'.join(map(str, profile.eval_vehicles))} vehicles, aggressive share "
              + ", ".join(f"{k} {v * 100:g} %" for k, v in profile.aggressive.items()) + ".", "",
              "## Progress", "", "| stage | units done / planned |", "|---|---|"]
    lines += [f"| {STAGE_NAMES.get(k, k)} | {d[0]} / {d[1]} |" for k, d in per_stage.items()]
    lines += ["", "Wall time of the units run so far (`units.csv`; units run side by side, so the stage spans overlap):",
              ""] + stage_times(root) + [""] + failed_units(root)

    scen_title = {"roundabout": "Roundabout", "intersection5": "5-way intersection"}
    for scenario in profile.scenarios:
        folder = root / "eval" / scenario
        summ = _summary(folder)
        lines += [f"## {scen_title.get(scenario, scenario)}: the paper (CARLA) next to sumo-bev", "",
                  f"{_runs_text(summ) or 'No evaluation finished yet.'} Full tables (with timeouts, off-road, reward, "
                  f"episode length): [eval/{scenario}/tables.md](eval/{scenario}/tables.md). The reference rows "
                  "(`rule`, `autopilot`: privileged drivers; `always_brake`) have no paper counterpart.", ""]
        for metric, table in (("crash_pct", "I"), ("success_pct", "II"), ("red_light_pct", "III")):
            if metric == "red_light_pct" and scenario != "intersection5":
                continue
            lines += [f"**Table {table}: {METRIC_TITLES[metric]}** ({scenario})", ""]
            lines += side_by_side(summ, scenario, profile.table_methods, profile.references, profile.eval_vehicles,
                                  metric) + [""]
            order = orderings(summ, scenario, profile.table_methods, profile.eval_vehicles, metric)
            if order:
                lines += ["Order of the methods both tables have (best first; ties in the order listed):", ""] + order + [""]
    if profile.generalise and "intersection5" in profile.scenarios:
        summ = _summary(root / "eval" / "generalise")
        lines += ["## Table IV: intersection5 agents on intersection4, no further training", "",
                  f"{_runs_text(summ) or 'No evaluation finished yet.'} Full tables: "
                  "[eval/generalise/tables.md](eval/generalise/tables.md).", ""]
        for metric in ("crash_pct", "success_pct", "red_light_pct"):
            lines += [f"**{METRIC_TITLES[metric]}**", ""]
            lines += side_by_side(summ, "intersection4", profile.table_methods, profile.references,
                                  profile.eval_vehicles, metric) + [""]
    lines += paired_section(root, profile)
    figs = sorted((root / "figures").glob("*.png"))
    if figs:
        lines += ["## Learning curves", "",
                  "Training episodes binned by decision (mean over seeds bold, each seed faint, band ±1 std); "
                  "`head_ablation_*` is the paper's Fig. 5 shape, `state_of_the_art_*` Fig. 6, `dataset_size_*` "
                  "Fig. 8. CSVs beside the PNGs.", ""]
        lines += [f"![{f.stem}](figures/{f.name})" for f in figs] + [""]
    curve_sub = curve_dir(profile)
    groups = [("head ablation (Fig. 5)", profile.ablation_methods), ("state of the art (Fig. 6)", profile.table_methods),
              ("dataset size (Fig. 8)", dataset_size_methods(profile))]
    if any(methods for _, methods in groups) and (root / curve_sub).is_dir():
        lines += ["## The curves' last stretch in numbers", "",
                  f"Training episodes that ended in the last 20 % of each agent's {profile.rl_steps:,} decisions "
                  f"(all at the curriculum's last stage, ε at its floor; `{curve_sub}/`), mean ± std over the finished "
                  "seeds. These are training episodes of the curriculum's traffic, not the evaluation protocol of the "
                  "tables.", ""]
        for title, methods in groups:
            for scenario in profile.scenarios if methods else []:
                lines += [f"**{title}, {scenario}**", ""]
                lines += end_of_training(root / curve_sub, scenario, methods, profile.rl_steps) + [""]
    lat = root / "figures" / "latent"
    if (lat / "latent_violin.png").is_file():
        lines += ["## Fig. 9: the latent space of the full-head VAE", "",
                  "![violins](figures/latent/latent_violin.png)", "", "![traversals](figures/latent/latent_traversal.png)",
                  ""]
    recordings = recording_rows(root)
    if recordings:
        lines += ["## Recordings (seed 0 agents, 100 vehicles)", "",
                  "One episode per row on the first evaluation seed (the same traffic for every row): the BEV, the "
                  "VAE's decoded heads where the method has them, speed, action, reward and the hazard signal.", ""]
        lines += recordings + [""]
    from sumo_bev.atomic import replacing

    path = root / "README.md"
    with replacing(path) as tmp:
        Path(tmp).write_text("\n".join(lines) + "\n")
    return str(path)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m evaluation.report", description=__doc__.split("\n\n")[0])
    ap.add_argument("--profile", default=None, metavar="NAME|FILE",
                    help=f"a shipped profile ({', '.join(profile_names())}) or a profile YAML file (default: the "
                         "profile the run wrote, ROOT/profile.yaml)")
    ap.add_argument("--root", required=True)
    a = ap.parse_args(argv)
    written = Path(a.root) / "profile.yaml"
    if a.profile is None and not written.is_file():
        ap.error(f"{written} not found: name the run's profile with --profile")
    print(write_report(load_profile(a.profile or written), a.root))
    return 0


if __name__ == "__main__":
    sys.exit(main())
