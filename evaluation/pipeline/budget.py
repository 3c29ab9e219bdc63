"""The budget study: a profile's table agents trained at several budgets (``Profile.budgets``), and what each buys.

Each budget is one pipeline run of its own (:func:`budget_profile`) under ``<root>/b<k>k``: ``rl_steps`` is the
budget, the curriculum's stage lengths are scaled by budget / ``rl_steps`` (the same shape; the trainer's
exploration already decays over a share of the budget), every other setting is the profile's. The reference rows
run in the first budget's tables only (they have no budget). The later budgets read the first one's VAEs when the
profile names none (``vae_from``), so every budget's agents read the same representation.

:func:`study_rows` gathers every budget's tables (``eval/<scenario>/results.csv``: mean and population std over the
runs) and the wall time its units took (``units.csv``); :func:`write_study` writes ``budget.csv``, ``budget.md``
(beside the paper's numbers, the reference rows and each budget's paired differences) and ``budget.png``
(success, crash and red-light rate against budget) under the root. ``python -m evaluation.pipeline --profile
budget`` runs it all; the study's files are rewritten at the end of every start from whatever is done.
"""
from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np

from .profiles import Profile

STUDY_METRICS = ("success_pct", "crash_pct", "red_light_pct", "timeout_pct")
STUDY_COLUMNS = ["scenario", "method", "budget", "vehicles", "runs", "episodes_per_run"] + \
    [f"{m}_{s}" for m in STUDY_METRICS for s in ("mean", "std")] + ["paper_success", "paper_crash", "paper_red_light"]
WALL_COLUMNS = ["budget", "agents", "agent_wall_s", "agent_wall_s_mean", "select_wall_s", "eval_wall_s", "units_done"]


def budget_dir(budget: int) -> str:
    """The folder of one budget's run under the study's root: ``b45k`` for 45 000 decisions, else ``b<n>``."""
    return f"b{budget // 1000}k" if budget % 1000 == 0 else f"b{budget}"


def budget_label(budget: int) -> str:
    """A budget as the tables write it: ``45 k``, or the number of decisions when it is not whole thousands."""
    return f"{budget // 1000} k" if budget % 1000 == 0 else f"{budget}"


def budget_profile(profile: Profile, budget: int, root) -> Profile:
    """The profile of one budget's run (see the module docstring); ``root`` is the study's root."""
    scale = budget / profile.rl_steps
    first = budget == profile.budgets[0]
    vae_from = profile.vae_from or ("" if first else str(Path(root) / budget_dir(profile.budgets[0]) / "vae"))
    return dataclasses.replace(
        profile, name=f"{profile.name}-{budget_dir(budget)}", rl_steps=int(budget), budgets=[], vae_from=vae_from,
        curriculum=[{**s, "steps": int(round(int(s.get("steps", 0)) * scale))} for s in profile.curriculum],
        references=list(profile.references) if first else [],
        description=f"{profile.description} This run: the {budget}-decision budget.".strip())


def split_only(only: str | None, budgets: list[int]) -> dict[int, str | None]:
    """``--only`` of a study, per budget: a prefix ``b90k`` (a budget's folder) takes that budget whole,
    ``b90k/rl/...`` those units of it, and a prefix without a budget folder those units of every budget. A budget
    no prefix names is left out (None: all of it; '' is never returned)."""
    prefixes = [p for p in (only or "").split(",") if p]
    if not prefixes:
        return {b: None for b in budgets}
    dirs = {budget_dir(b): b for b in budgets}
    per: dict[int, list[str]] = {}
    for p in prefixes:
        head, _, rest = p.partition("/")
        if head in dirs:
            per.setdefault(dirs[head], []).append(rest)
        else:
            for b in budgets:
                per.setdefault(b, []).append(p)
    return {b: (None if "" in ps else ",".join(ps)) for b, ps in per.items()}


def run_study(profile: Profile, root, device: str = "auto", jobs: int | None = None, only: str | None = None,
              executor: str = "local", ray_address: str | None = None) -> dict:
    """Run (or resume) every budget's pipeline in budget order, then the study's table and figure."""
    from sumo_bev.config import to_dict, write_yaml

    from .runner import _say, run

    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    write_yaml(to_dict(profile), root / "profile.yaml")
    outputs: dict = {"budgets": {}}
    failed: list[str] = []
    for budget, sub_only in split_only(only, profile.budgets).items():
        sub = root / budget_dir(budget)
        _say(f"budget {budget} decisions: {sub}")
        out = run(budget_profile(profile, budget, root), sub, device, jobs, sub_only, executor, ray_address)
        outputs["budgets"][budget] = {k: out[k] for k in ("units", "done", "ran", "wall_s_this_run") if k in out}
        failed += [f"{budget_dir(budget)}/{k}" for k in out.get("failed", [])]
    outputs["failed"] = failed
    outputs.update(write_study(profile, root))
    (root / "outputs.json").write_text(json.dumps(outputs, indent=1, default=str))
    return outputs


# --------------------------------------------------------------------------------------
# the study's table and figure
# --------------------------------------------------------------------------------------


def study_rows(profile: Profile, root) -> list[dict]:
    """One row per scenario x table row x budget x vehicle count that a budget's tables hold with all its runs (their
    ``summary.csv``: mean and population std over the runs), with the paper's numbers for the method (``budget`` 0:
    a reference row)."""
    from sumo_bev.csvio import read_csv

    from evaluation.paper_numbers import paper_row, paper_tables
    from evaluation.tables import round_floats

    paper = paper_tables()
    rows = []
    for budget in profile.budgets:
        for scenario in profile.scenarios:
            summary = Path(root) / budget_dir(budget) / "eval" / scenario / "summary.csv"
            if not summary.is_file():
                continue
            for r in read_csv(summary):
                if int(r["runs"]) < profile.eval_runs:
                    continue  # a cell whose evaluation is still running
                method, v = r["method"], int(r["vehicles"])
                row = {"scenario": scenario, "method": method, "vehicles": v, "runs": int(r["runs"]),
                       "budget": budget if method in profile.table_methods else 0,
                       "episodes_per_run": int(r["episodes_per_run"]),
                       **{f"{m}_{k}": float(r[f"{m}_{k}"]) for m in STUDY_METRICS for k in ("mean", "std")}}
                for m, col in (("success_pct", "paper_success"), ("crash_pct", "paper_crash"),
                               ("red_light_pct", "paper_red_light")):
                    cell = paper.get((scenario, m), {}).get(paper_row(method), {}).get(v)
                    row[col] = "" if cell is None else cell[0]
                rows.append(round_floats(row, 2))
    return rows


def wall_rows(profile: Profile, root) -> list[dict]:
    """Per budget: the agents' training wall time (every start, summed over the agents, and per agent), the snapshot
    selections' and the evaluations' (``units.csv``; units ran side by side, so these are not elapsed times)."""
    from .plan import read_units

    out = []
    for budget in profile.budgets:
        units = read_units(Path(root) / budget_dir(budget) / "units.csv")
        done = {k: u for k, u in units.items() if u["status"] == "done"}
        agents = [u["wall_s_all"] for k, u in done.items() if u["stage"] == "rl"]
        out.append({"budget": budget, "agents": len(agents), "agent_wall_s": round(sum(agents), 1),
                    "agent_wall_s_mean": round(float(np.mean(agents)), 1) if agents else "",
                    "select_wall_s": round(sum(u["wall_s_all"] for u in done.values() if u["stage"] == "select"), 1),
                    "eval_wall_s": round(sum(u["wall_s_all"] for u in done.values() if u["stage"] == "eval"), 1),
                    "units_done": len(done)})
    return out


def _cell(r: dict, m: str) -> str:
    return f"{float(r[m + '_mean']):.1f} ± {float(r[m + '_std']):.1f}"


def render_study(profile: Profile, root, rows: list[dict], walls: list[dict]) -> str:
    """``budget.md``: per scenario and metric, a table of rows = method x budget (then the references and the
    paper), columns = vehicle counts; the paired differences of ``ours`` against ``dqn_rec`` at every budget; the
    wall time of every budget."""
    from sumo_bev.csvio import read_csv

    from evaluation.paper_numbers import paper_row, paper_tables
    from evaluation.tables import ci_text

    vehicles = list(profile.eval_vehicles)
    lines = [f"# Budget study ({profile.name})", "", profile.description, "",
             f"Budgets: {', '.join(budget_label(b) for b in profile.budgets)} decisions; mean ± std over the runs "
             "(run i = the agent of training seed i; the number of episodes per run is in `budget.csv`). Budget "
             "folders: " + ", ".join(f"`{budget_dir(b)}/`" for b in profile.budgets) + ".", ""]
    titles = {"success_pct": "Success %", "crash_pct": "Crash %", "red_light_pct": "Red-light passing %",
              "timeout_pct": "Timeout %"}
    for scenario in profile.scenarios:
        sr = [r for r in rows if r["scenario"] == scenario]
        if not sr:
            continue
        by = {(r["method"], int(r["budget"]), int(r["vehicles"])): r for r in sr}
        for m in STUDY_METRICS:
            lines += [f"## {titles[m]} ({scenario})", "", "| row | budget | " + " | ".join(f"{v} cars" for v in vehicles)
                      + " |", "|---|---|" + "---|" * len(vehicles)]
            for method in profile.table_methods:
                for b in profile.budgets:
                    if any((method, b, v) in by for v in vehicles):
                        lines.append(f"| {method} | {budget_label(b)} | " + " | ".join(
                            _cell(by[(method, b, v)], m) if (method, b, v) in by else "–" for v in vehicles) + " |")
                paper = paper_tables().get((scenario, m), {}).get(paper_row(method), {})
                if paper:
                    lines.append(f"| {method} (paper, CARLA) | – | " + " | ".join(
                        f"{paper[v][0]:.1f}" if v in paper else "–" for v in vehicles) + " |")
            for ref in profile.references:
                if any((ref, 0, v) in by for v in vehicles):
                    lines.append(f"| {ref} (reference) | – | " + " | ".join(
                        _cell(by[(ref, 0, v)], m) if (ref, 0, v) in by else "–" for v in vehicles) + " |")
            lines.append("")
        paired = []
        for b in profile.budgets:
            p = Path(root) / budget_dir(b) / "eval" / scenario / "paired.csv"
            if p.is_file():
                paired += [{**r, "budget": b} for r in read_csv(p) if (r["a"], r["b"]) == ("ours", "dqn_rec")]
        if paired:
            lines += [f"## ours − dqn_rec at every budget ({scenario})", "",
                      "Per evaluation seed (both rows drove the same seeds), in percentage points, with the bootstrap "
                      "95 % interval over runs and episodes (evaluation.tables.paired_differences); * marks an "
                      "interval that excludes 0.", "",
                      "| budget | cars | seeds | success Δ | 95 % CI | crash Δ | 95 % CI |", "|---|---|---|---|---|---|---|"]
            for r in paired:
                lines.append(f"| {budget_label(int(r['budget']))} | {r['vehicles']} | {r['seeds']} | "
                             f"{float(r['success_diff']):+.1f} | {ci_text(r, 'success')} | "
                             f"{float(r['crash_diff']):+.1f} | {ci_text(r, 'crash')} |")
            lines.append("")
    if walls:
        lines += ["## Wall time", "",
                  f"Summed over the units of each budget (every start; {profile.jobs} units at once, so these are "
                  "machine time, not elapsed time).", "",
                  "| budget | agents | agents' training (min) | per agent (min) | selections (min) | evaluations (min) |",
                  "|---|---|---|---|---|---|"]
        for w in (w for w in walls if w["agents"]):
            mins = lambda s: f"{float(s) / 60:.1f}" if s != "" else "–"  # noqa: E731
            lines.append(f"| {budget_label(w['budget'])} | {w['agents']} | {mins(w['agent_wall_s'])} | "
                         f"{mins(w['agent_wall_s_mean'])} | {mins(w['select_wall_s'])} | {mins(w['eval_wall_s'])} |")
        lines.append("")
    lines += ["![budget](budget.png)", ""]
    return "\n".join(lines)


def plot_study(profile: Profile, rows: list[dict], path) -> bool:
    """``budget.png``: success, crash and red-light rate (rows) against budget (log axis) at each vehicle count
    (columns); one line per method with its spread over runs, the paper's number dashed in the method's colour, the
    reference rows grey. False when there is nothing to draw."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    learned = [r for r in rows if int(r["budget"]) > 0]
    if not learned:
        return False
    scenario = learned[0]["scenario"]
    vehicles = list(profile.eval_vehicles)
    metrics = ("success_pct", "crash_pct", "red_light_pct")
    fig, axes = plt.subplots(len(metrics), len(vehicles), figsize=(4 * len(vehicles), 3 * len(metrics)),
                             sharex=True, squeeze=False)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    paper_col = {"success_pct": "paper_success", "crash_pct": "paper_crash", "red_light_pct": "paper_red_light"}
    for i, m in enumerate(metrics):
        for j, v in enumerate(vehicles):
            ax = axes[i][j]
            for k, method in enumerate(profile.table_methods):
                rs = sorted((r for r in learned if r["method"] == method and int(r["vehicles"]) == v
                             and r["scenario"] == scenario), key=lambda r: int(r["budget"]))
                if not rs:
                    continue
                x = [int(r["budget"]) * 2 ** (0.05 * (k - (len(profile.table_methods) - 1) / 2)) for r in rs]  # apart
                y = np.array([float(r[m + "_mean"]) for r in rs])
                s = np.array([float(r[m + "_std"]) for r in rs])
                c = colours[k % len(colours)]
                ax.errorbar(x, y, yerr=s, fmt="o-", color=c, capsize=3, label=method)
                paper = rs[0][paper_col[m]]
                if paper != "":
                    ax.axhline(float(paper), color=c, ls="--", lw=1)
            for k, ref in enumerate(profile.references):
                r = next((r for r in rows if r["method"] == ref and int(r["vehicles"]) == v
                          and r["scenario"] == scenario), None)
                if r is not None:
                    ax.axhline(float(r[m + "_mean"]), color="0.5", lw=1, label=f"{ref} (reference)",
                               ls=(":", "-.", (0, (1, 4)), (0, (5, 3)))[k % 4])
            ax.set_xscale("log", base=2)
            ax.set_xlim(min(profile.budgets) / 1.3, max(profile.budgets) * 1.3)
            ax.set_xticks(profile.budgets, [budget_label(b).replace(" ", "") for b in profile.budgets])
            ax.set_ylim(-3, 103)
            ax.grid(alpha=0.3)
            if i == 0:
                ax.set_title(f"{scenario}, {v} vehicles")
            if j == 0:
                ax.set_ylabel(m.replace("_pct", " %").replace("_", " "))
            if i == len(metrics) - 1:
                ax.set_xlabel("budget (decisions)")
    axes[0][0].legend(fontsize=7, loc="best")
    fig.suptitle("mean ± std over runs; dashed, in a method's colour: the paper (CARLA); grey: reference drivers",
                 fontsize=9)
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(path).with_suffix(".tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    tmp.replace(path)
    return True


def write_study(profile: Profile, root) -> dict:
    """``budget.csv``, ``budget_wall.csv``, ``budget.md`` and ``budget.png`` under ``root`` from whatever is done."""
    from sumo_bev.atomic import write_text
    from sumo_bev.csvio import write_csv_atomic

    root = Path(root)
    rows, walls = study_rows(profile, root), wall_rows(profile, root)
    write_csv_atomic(root / "budget.csv", STUDY_COLUMNS, rows)
    write_csv_atomic(root / "budget_wall.csv", WALL_COLUMNS, walls)
    write_text(root / "budget.md", render_study(profile, root, rows, walls), fsync=True)
    drew = plot_study(profile, rows, root / "budget.png")
    return {"study": str(root / "budget.md"), "study_rows": len(rows), "figure": str(root / "budget.png") if drew else ""}
