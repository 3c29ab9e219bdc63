"""The published CPU run (docs/results/reproduce/cpu) rebuilds byte for byte from its finished files.

The run's folder is copied without its model files (``*.pt``; the dataset is not in git either) into a
scratch checkout (with the driving config its profile names), and there:

* every evaluation folder (``eval/*``: Tables I-IV and the recordings, written by the pipeline;
  ``diagnostics/behaviour/*``, written by ``python -m evaluation.evaluate``) gets its ``results.csv``
  anew from its ``episodes.csv``, then its ``summary.csv`` and ``tables.md`` from those results and its
  ``config.json`` (the title is the one the command that wrote the folder gives: the pipeline none, the
  generalisation its Table IV title, the evaluate command "Evaluation on <scenario>"; the rows in the order
  they were written, which is the registry's (:func:`evaluation.tables.table_order`) except in
  ``eval/recordings_roundabout``, whose last rows were added before the tables took the registry's order);
* then ``README.md``, the run's report, from the plan of the ``cpu`` profile and the finished files
  (``units.csv``, the VAEs' and agents' summaries and training logs, the rebuilt evaluation folders, the
  recordings), stamped with the date and commit its first lines name.

The rebuilt files are deleted before they are rebuilt, and each must equal the committed one byte for byte.
Not covered: the figures (PNGs and the CSVs beside them, drawn from the training logs by the pipeline's
last step), the GIFs (simulations) and ``diagnostics/README.md`` (written by hand). The ``cpu`` profile
(evaluation/pipeline/profiles/cpu.yaml) is checked against the ``profile.yaml`` the run wrote.
"""
from __future__ import annotations

import calendar
import json
import re
import shutil
import time
from pathlib import Path

from sumo_bev.config import load_yaml, to_dict
from sumo_bev.csvio import read_csv, write_csv_atomic

from evaluation.generalise import generalisation_title
from evaluation.pipeline import load_profile
from evaluation.protocol import RESULT_COLUMNS
from evaluation.report import write_report
from evaluation.tables import result_row, sort_rows, table_order, write_summary

REPO = Path(__file__).resolve().parents[1]
RUN = "docs/results/reproduce/cpu"
REBUILT = ("results.csv", "summary.csv", "tables.md")


def _rebuild_evaluation(folder: Path, title: str):
    """results.csv from episodes.csv, then summary.csv and tables.md, as the evaluation wrote them."""
    cfg = json.loads((folder / "config.json").read_text())
    episodes = read_csv(folder / "episodes.csv")
    order = list(dict.fromkeys(r["method"] for r in episodes))  # as written (sorted by the order of that day)
    runs: dict = {}
    for r in episodes:
        runs.setdefault((r["method"], int(r["vehicles"]), int(r["run"])), []).append(r)
    results = [result_row(cfg["scenario"], m, v, run, rows, cfg["seeds"]["base"]) for (m, v, run), rows in runs.items()]
    sort_rows(results, order)
    write_csv_atomic(folder / "results.csv", RESULT_COLUMNS, results)
    style = "generalise" if "generalisation" in cfg else "separate"
    write_summary(folder, results, cfg, order, style, title)


def test_the_published_cpu_run_rebuilds_byte_for_byte_without_its_model_files(tmp_path, monkeypatch):
    src = REPO / RUN
    run = tmp_path / RUN
    shutil.copytree(src, run, ignore=shutil.ignore_patterns("*.pt", "data"))
    assert not list(run.rglob("*.pt"))
    profile = load_profile("cpu")
    (tmp_path / Path(profile.rl_config).parent).mkdir(parents=True)
    shutil.copy(REPO / profile.rl_config, tmp_path / profile.rl_config)
    monkeypatch.chdir(tmp_path)  # the report names its root as given, relative to the checkout

    published = load_yaml(run / "profile.yaml")  # the profile the run ran: the shipped one, field by field
    assert {k: v for k, v in to_dict(profile).items() if k in published} == published

    folders = sorted(p.parent for p in run.glob("*/**/config.json"))
    assert [f.relative_to(run).as_posix() for f in folders] == [
        "diagnostics/behaviour/intersection5", "diagnostics/behaviour/roundabout", "eval/generalise",
        "eval/intersection5", "eval/recordings_intersection5", "eval/recordings_roundabout", "eval/roundabout"]
    for folder in folders:
        for name in REBUILT:
            (folder / name).unlink()
        cfg = json.loads((folder / "config.json").read_text())
        if "generalisation" in cfg:
            title = generalisation_title(cfg["generalisation"]["trained_on"], cfg["scenario"])
        elif folder.parts[-2] == "behaviour":
            title = f"Evaluation on {cfg['scenario']}"
        else:
            title = ""
        _rebuild_evaluation(folder, title)
        written = list(dict.fromkeys(r["method"] for r in read_csv(folder / "results.csv")))
        assert (table_order(written) == written) == (folder.name != "recordings_roundabout")
        for name in REBUILT:
            rel = (folder / name).relative_to(run)
            assert (folder / name).read_bytes() == (src / rel).read_bytes(), f"{rel} differs"

    committed = (src / "README.md").read_text()
    stamp = re.search(r"report rebuilt (\d{4}-\d\d-\d\d \d\d:\d\d) UTC at commit (\w+)", committed)
    (run / "README.md").unlink()
    when = calendar.timegm(time.strptime(stamp.group(1), "%Y-%m-%d %H:%M"))
    path = write_report(profile, RUN, when=when, commit=stamp.group(2))
    assert Path(path).read_bytes() == (src / "README.md").read_bytes()
