"""evaluation.training_bins: training episodes binned by decision, shares in %, interrupted rows left out."""
from __future__ import annotations

import csv

from evaluation.training_bins import COLUMNS, main, run_bins


def _episodes(path, rows):
    path.parent.mkdir(parents=True)
    keys = ["step", "success", "crash", "off_road", "timeout", "vehicles", "epsilon", "interrupted"]
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, keys)
        w.writeheader()
        for r in rows:
            w.writerow(dict(zip(keys, r)))


def test_bins_count_each_episode_once_in_the_bin_of_its_last_decision(tmp_path):
    run = tmp_path / "sac_ae" / "seed0"
    _episodes(run / "episodes.csv", [(100, 1, 0, 0, 0, 10, 0.1, 0), (200, 0, 1, 0, 0, 10, 0.1, 0),
                                     (250, 0, 0, 0, 1, 50, 0.12, 0), (300, 0, 0, 1, 0, 50, 0.13, 0),
                                     (320, 0, 0, 0, 0, 50, 0.13, 1)])
    rows = run_bins(run, 250)
    assert [(r["decisions_from"], r["episodes"]) for r in rows] == [(0, 3), (250, 1)]
    first, second = rows
    assert (first["success_pct"], first["crash_pct"], first["timeout_pct"]) == (33.3, 33.3, 33.3)
    assert first["vehicles"] == "10/50" and first["exploration_end"] == "0.12" and first["entropy_mean"] == ""
    assert second["off_road_pct"] == 100.0  # the interrupted row (step 320) is not an outcome


def test_the_command_writes_every_run_and_names_an_empty_folder(tmp_path, capsys):
    _episodes(tmp_path / "runs" / "a" / "seed0" / "episodes.csv", [(10, 1, 0, 0, 0, 0, 0.1, 0)])
    _episodes(tmp_path / "runs" / "b" / "seed1" / "episodes.csv", [(10, 0, 0, 0, 1, 0, 0.1, 0)])
    assert main(["--runs", str(tmp_path / "runs"), "--out", str(tmp_path / "bins.csv")]) == 0
    rows = list(csv.DictReader((tmp_path / "bins.csv").open()))
    assert [(r["variant"], r["seed"]) for r in rows] == [("a", "seed0"), ("b", "seed1")] and list(rows[0]) == COLUMNS
    assert main(["--runs", str(tmp_path / "none"), "--out", str(tmp_path / "x.csv")]) == 2
    assert "no <variant>/seed<k>/episodes.csv" in capsys.readouterr().err
