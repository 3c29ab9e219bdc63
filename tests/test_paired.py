"""Paired differences (evaluation.tables.paired_differences), the outcome-cause tables and the
`python -m evaluation.tables` command, on constructed episode rows (no SUMO)."""
from __future__ import annotations

import json

import numpy as np
import pytest

from evaluation.protocol import EPISODE_COLUMNS, eval_seed
from evaluation.tables import (NOT_RECORDED, PAIRED_COLUMNS, default_pairs, main, paired_differences, parse_pair,
                               render_causes, result_row)
from sumo_bev.csvio import read_csv, write_csv_atomic


def _rows(method, success, crash, runs=3, vehicles=10, cause=None):
    """Episode rows of `method`: success/crash given per run as lists of 0/1."""
    out = []
    for run in range(runs):
        for k, (s, c) in enumerate(zip(success[run], crash[run])):
            out.append({"method": method, "vehicles": vehicles, "run": run, "episode": k, "seed": eval_seed(run, k),
                        "success": s, "crash": c, "red_lights": 0, "timeout": int(not s and not c), "reward": 0.0,
                        "length_s": 1.0, "off_road": 0, "red_light": 0,
                        **({} if cause is None else {"cause": cause(s, c), "yellow_lights": 0})})
    return out


def test_paired_difference_is_the_mean_per_seed_difference_with_intervals_around_it():
    rng = np.random.default_rng(1)
    a_s = rng.integers(0, 2, (3, 40))
    b_s = rng.integers(0, 2, (3, 40))
    a_c, b_c = 1 - a_s, np.zeros((3, 40), int)
    rows = _rows("A", a_s, a_c) + _rows("B", b_s, b_c)
    [r] = paired_differences(rows, "x", [("A", "B")])
    assert (r["a"], r["b"], r["vehicles"], r["runs"], r["seeds"]) == ("A", "B", 10, 3, 120)
    assert r["success_diff"] == pytest.approx(100 * (a_s - b_s).mean(), abs=0.01)
    assert r["crash_diff"] == pytest.approx(100 * (a_c - b_c).mean(), abs=0.01)
    for m in ("success", "crash"):
        assert r[f"{m}_lo"] <= r[f"{m}_diff"] <= r[f"{m}_hi"]
        assert r[f"{m}_lo_episodes"] <= r[f"{m}_diff"] <= r[f"{m}_hi_episodes"]
    # deterministic, and independent of the other cells computed with it
    again = paired_differences(rows + _rows("C", a_s, a_c), "x", [("C", "B"), ("A", "B")])
    assert again[1] == r and list(r) == PAIRED_COLUMNS


def test_identical_rows_differ_by_zero_and_a_sure_win_excludes_zero():
    ones, zeros = np.ones((3, 20), int), np.zeros((3, 20), int)
    [same] = paired_differences(_rows("A", ones, zeros) + _rows("B", ones, zeros), "x", [("A", "B")])
    assert all(same[k] == 0 for k in PAIRED_COLUMNS[6:])
    [win] = paired_differences(_rows("A", ones, zeros) + _rows("B", zeros, ones), "x", [("A", "B")])
    assert (win["success_diff"], win["success_lo"], win["crash_hi"]) == (100.0, 100.0, -100.0)


def test_runs_resampling_widens_the_interval_when_the_runs_disagree():
    """Run 0 of A always succeeds, runs 1 and 2 never: the episodes-only interval is narrow (these agents),
    the runs + episodes one spans nearly everything (the method)."""
    a = np.array([[1] * 30, [0] * 30, [0] * 30])
    b = np.zeros((3, 30), int)
    z = np.zeros((3, 30), int)
    [r] = paired_differences(_rows("A", a, z) + _rows("B", b, z), "x", [("A", "B")])
    assert r["success_diff"] == pytest.approx(33.33, abs=0.01)
    assert r["success_lo_episodes"] == r["success_hi_episodes"] == pytest.approx(33.33, abs=0.01)
    assert r["success_lo"] == 0.0 and r["success_hi"] == 100.0


def test_only_seeds_both_rows_drove_are_paired():
    a = _rows("A", np.ones((1, 5), int), np.zeros((1, 5), int), runs=1)
    b = _rows("B", np.zeros((1, 3), int), np.zeros((1, 3), int), runs=1)
    [r] = paired_differences(a + b, "x", [("A", "B")])
    assert r["seeds"] == 3 and r["success_diff"] == 100.0
    assert paired_differences(a + b, "x", [("A", "Z")]) == []


def test_default_pairs_and_parse_pair():
    cfg = {"policies": [{"label": m, "kind": "learned"} for m in ("ours", "dqn_rec", "curl")]
           + [{"label": "rule", "kind": "reference"}, {"label": "always_brake", "kind": "scripted"}],
           "pairs": ["curl,dqn_rec"]}
    methods = ["curl", "ours", "dqn_rec", "rule", "always_brake"]
    assert default_pairs(cfg, methods) == [("ours", "dqn_rec"), ("curl", "dqn_rec"), ("curl", "rule"),
                                           ("ours", "rule"), ("dqn_rec", "rule")]
    assert default_pairs({"policies": []}, ["always_brake"]) == []
    assert parse_pair(" ours , dqn_rec ") == ("ours", "dqn_rec")
    for bad in ("ours", "ours,ours", "a,b,c", ",b"):
        with pytest.raises(ValueError, match="--pair"):
            parse_pair(bad)


def test_cause_tables_count_each_kind_and_say_not_recorded_for_old_rows():
    cfg = {"scenario": "x"}

    def cause(s, c):
        return "success" if s else "crash_queue_red" if c else "timeout_free"

    new = _rows("A", [[1, 0, 0, 1]], [[0, 1, 0, 0]], runs=1, cause=cause)
    md = "\n".join(render_causes(new, cfg, ["A"]))
    assert "| A | 10 | 4 | 1 (25.0 %) | 0 (0.0 %) |" in md  # crash: queue red, rear end, ...
    assert "| A | 10 | 4 | 1 (25.0 %) | 0 (0.0 %) | 0 (0.0 %) | 0 (0.0 %) |" in md  # timeout: free, queue, red, slow
    assert "| A | 10 | 4 | 0 (0.0 %) | 0 (0.0 %) |" in md  # passes: yellow, red
    old = _rows("A", [[1, 0]], [[0, 1]], runs=1)
    text = "\n".join(render_causes(old, cfg, ["A"]))
    assert NOT_RECORDED in text and "Crashes by kind" not in text
    mixed = "\n".join(render_causes(new + [dict(r, run=1) for r in old], cfg, ["A"]))
    assert f"| {NOT_RECORDED} |" in mixed and "| A | 10 | 6 | 1 (16.7 %) |" in mixed


def test_the_tables_command_rebuilds_a_folder_and_writes_the_pairs_of_several(tmp_path, capsys):
    folders = []
    rng = np.random.default_rng(0)
    for scen in ("s1", "s2"):
        f = tmp_path / scen
        f.mkdir()
        eps = []
        for m, kind in (("ours", "learned"), ("dqn_rec", "learned"), ("rule", "reference")):
            eps += _rows(m, rng.integers(0, 2, (2, 10)), np.zeros((2, 10), int), runs=2)
        write_csv_atomic(f / "episodes.csv", EPISODE_COLUMNS, eps)
        res = [result_row(scen, m, 10, run, [e for e in eps if (e["method"], e["run"]) == (m, run)], 2**30)
               for m in ("ours", "dqn_rec", "rule") for run in (0, 1)]
        from evaluation.protocol import RESULT_COLUMNS

        write_csv_atomic(f / "results.csv", RESULT_COLUMNS, res)
        cfg = {"scenario": scen, "episodes": 10, "aggressive": 0.2, "control": "speed", "env": {},
               "seeds": {"base": 2**30, "formula": "x"}, "policies": [{"label": "ours", "kind": "learned"},
                                                                      {"label": "dqn_rec", "kind": "learned"},
                                                                      {"label": "rule", "kind": "reference"}]}
        (f / "config.json").write_text(json.dumps(cfg))
        folders.append(str(f))
    assert main(folders + ["--pair", "rule,dqn_rec", "--out", str(tmp_path / "paired")]) == 0
    rows = read_csv(tmp_path / "paired.csv")
    assert [(r["scenario"], r["a"], r["b"]) for r in rows] == [
        (s, a, b) for s in ("s1", "s2") for a, b in (("ours", "dqn_rec"), ("rule", "dqn_rec"), ("ours", "rule"),
                                                     ("dqn_rec", "rule"))]
    md = (tmp_path / "paired.md").read_text()
    assert "## Paired differences (s1)" in md and "| ours − dqn_rec | 10 | 20 |" in md
    tables = (tmp_path / "s1" / "tables.md").read_text()
    assert "## Paired differences (s1)" in tables and NOT_RECORDED in tables
    assert json.loads((tmp_path / "s1" / "config.json").read_text())["pairs"] == ["rule,dqn_rec"]
    assert main([folders[0], "--pair", "ours"]) == 2 and "--pair" in capsys.readouterr().err


def _folder(path, scenario, episodes, cfg_extra=None):
    path.mkdir(parents=True)
    write_csv_atomic(path / "episodes.csv", EPISODE_COLUMNS, episodes)
    cfg = {"scenario": scenario, "episodes": 10, "aggressive": 0.2, "control": "speed", "env": {},
           "seeds": {"base": 2**30, "formula": "x"}, "seeds_as_runs": True, **(cfg_extra or {})}
    (path / "config.json").write_text(json.dumps(cfg))
    return str(path)


def test_rows_of_two_folders_pair_by_seed_when_their_protocol_is_the_same(tmp_path, capsys):
    rng = np.random.default_rng(3)
    new, old, ref = (rng.integers(0, 2, (3, 10)) for _ in range(3))
    zero = np.zeros((3, 10), int)
    a = _folder(tmp_path / "old", "s1", _rows("ours", old, zero) + _rows("rule", ref, zero))
    b = _folder(tmp_path / "new", "s1", _rows("curl_continuous", new, zero) + _rows("rule", ref, zero),
                {"control": "accel"})  # the table's control may differ: only the reference rows follow it
    before = (tmp_path / "old" / "config.json").read_text()
    assert main([a, b, "--across", "--pair", "curl_continuous,ours", "--out", str(tmp_path / "p")]) == 0
    rows = read_csv(tmp_path / "p.csv")
    assert [(r["a"], r["b"], r["seeds"]) for r in rows] == [("curl_continuous", "ours", "30")]
    assert float(rows[0]["success_diff"]) == pytest.approx((new - old).mean() * 100, abs=0.01)
    assert (tmp_path / "old" / "config.json").read_text() == before and not (tmp_path / "old" / "tables.md").exists()
    # another protocol, or a row with other episodes under the same label, is refused by name
    c = _folder(tmp_path / "other", "s1", _rows("rule", ref, zero), {"aggressive": 0.5})
    assert main([a, c, "--across", "--pair", "rule,ours", "--out", str(tmp_path / "q")]) == 2
    assert "aggressive" in capsys.readouterr().err
    d = _folder(tmp_path / "clash", "s1", _rows("rule", 1 - ref, zero))
    assert main([a, d, "--across", "--pair", "rule,ours", "--out", str(tmp_path / "q")]) == 2
    assert "row 'rule'" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main([a, b, "--across", "--out", str(tmp_path / "q")])  # no --pair
