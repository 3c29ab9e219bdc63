"""The experiment pipeline: its unit graph, and a tiny profile run end to end (real SUMO, real torch, child processes)."""
from __future__ import annotations

import csv
from pathlib import Path

import pytest

from conftest import tiny_profile  # noqa: E402
from evaluation.pipeline import Profile, is_done, load_profile, plan, profile_names
from evaluation.pipeline.plan import learns_from_pixels
from evaluation.pipeline.runner import run
from sumo_bev.config import to_dict, write_yaml


def test_cpu_profile_plan_covers_every_experiment_in_a_useful_order(tmp_path):
    prof = load_profile("cpu")
    units = plan(prof, tmp_path)
    keys = [u.key for u in units]
    assert len(keys) == len(set(keys))
    by = {u.key: u for u in units}
    for sc in prof.scenarios:
        for m in prof.table_methods + prof.ablation_methods + ["ours_half", "ours_quarter"]:
            for s in prof.seeds:
                assert f"rl/{sc}/{m}/seed{s}" in by, (sc, m, s)
        for r in prof.references + prof.table_methods:
            assert f"eval/{sc}/{r}" in by
    assert {f"generalise/intersection4/{m}" for m in prof.table_methods} <= set(keys)
    assert {k for k in keys if k.startswith("vae/")} == {
        "vae/rec", "vae/rec_plan", "vae/rec_pred", "vae/rec_plan_pred", "vae/rec_plan_pred_half", "vae/rec_plan_pred_quarter"}
    half = by["rl/roundabout/ours_half/seed1"]
    assert half.deps == ["vae/rec_plan_pred_half"] and half.args["config"]["encoder"].endswith("rec_plan_pred_half/vae.pt")
    assert by["vae/rec_plan_pred_quarter"].args["over"]["fraction"] == 0.25
    for u in units:
        if u.kind == "rl":
            cfg = u.args["config"]
            assert cfg["total_steps"] == prof.rl_steps and cfg["control"] == "speed"
            assert cfg.get("train_every") == (4 if learns_from_pixels(cfg["method"]) else None)
            assert cfg.get("batch_size") == (32 if learns_from_pixels(cfg["method"]) else None)
    ev = by["eval/intersection5/ours"]
    assert ev.deps == [f"rl/intersection5/ours/seed{s}" for s in prof.seeds] and ev.args["episodes"] == prof.eval_episodes
    assert by["eval/roundabout/rule"].deps == []
    # the cheap agents, then the tables, then the curves' cheap agents, then the pixel methods' agents
    first_eval = keys.index("eval/roundabout/rule")
    first_pixel = min(keys.index(k) for k in keys if "/dqn_cnn_e2e/seed" in k)
    assert max(keys.index(f"rl/{sc}/{m}/seed{s}") for sc in prof.scenarios for m in ("ours", "dqn_rec")
               for s in prof.seeds) < first_eval < first_pixel
    assert max(keys.index(k) for k in keys if "/ours_quarter/seed" in k or "/dqn_rec_pred/seed" in k) < first_pixel
    # one recording unit per row, each needing only its own seed-0 agent: the frozen-VAE ones before the pixel agents
    for sc in prof.scenarios:
        for r in prof.references + prof.table_methods:
            rec = by[f"record/{sc}/{r}"]
            assert rec.deps == ([] if r in prof.references else [f"rl/{sc}/{r}/seed{prof.seeds[0]}"])
            assert rec.args["label"] == r and rec.args["out"].endswith(f"recordings_{sc}") and rec.args["record"] == 1
        assert keys.index(f"record/{sc}/ours") < first_pixel


def test_table_agents_keep_snapshots_and_the_tables_evaluate_the_one_chosen_on_validation_seeds(tmp_path):
    import dataclasses

    prof = dataclasses.replace(load_profile("cpu"), snapshots=3, select_episodes=7)
    units = plan(prof, tmp_path)
    keys = [u.key for u in units]
    by = {u.key: u for u in units}
    for sc in prof.scenarios:
        for m in prof.table_methods:
            for s in prof.seeds:
                agent, sel = by[f"rl/{sc}/{m}/seed{s}"], by[f"select/{sc}/{m}/seed{s}"]
                assert agent.args["config"]["keep_snapshots"] == 3
                assert sel.deps == [agent.key] and sel.args["run"] == agent.args["out"]
                assert sel.args["episodes"] == 7 and sel.args["vehicles"] == prof.eval_vehicles
                assert keys.index(sel.key) == keys.index(agent.key) + 1   # chosen as soon as its agent is done
        ev = by[f"eval/{sc}/ours"]
        assert ev.deps == [f"select/{sc}/ours/seed{s}" for s in prof.seeds]
        assert all(p.endswith("policy_selected.pt") for p in ev.args["policies"])
        assert by[f"record/{sc}/ours"].args["policies"][0].endswith("seed0/policy_selected.pt")
    # the curves' own agents (not in the tables) are not selected; the shipped cpu profile (its published run) selects none
    assert "select/roundabout/ours_half/seed0" not in by and "keep_snapshots" not in by["rl/roundabout/ours_half/seed0"].args["config"]
    assert not [k for k in (u.key for u in plan(load_profile("cpu"), tmp_path)) if k.startswith("select/")]
    assert load_profile("paper").snapshots > 0 and load_profile("demo").snapshots > 0
    with pytest.raises(ValueError, match="snapshots"):
        dataclasses.replace(prof, snapshots=-1).validate()


def test_continuous_baselines_train_under_accel_and_join_the_tables_of_the_discrete_rows(tmp_path):
    prof = load_profile("baselines")
    units = plan(prof, tmp_path)
    by = {u.key: u for u in units}
    assert "dataset" not in by and not [k for k in by if k.startswith("vae/")]  # pixel methods only: no VAE, no data
    for sc in prof.scenarios:
        for m in prof.table_methods:
            for s in prof.seeds:
                agent, sel = by[f"rl/{sc}/{m}/seed{s}"], by[f"select/{sc}/{m}/seed{s}"]
                assert agent.args["config"]["control"] == "accel" and sel.args["control"] == "accel"
                assert agent.args["config"]["train_every"] == 4 and agent.args["config"]["keep_snapshots"] == 5
            # the table's control stays the references' (the evaluation runs a continuous policy under its own)
            assert by[f"eval/{sc}/{m}"].args["control"] == "speed" == by[f"eval/{sc}/rule"].args["control"]
    # a profile mixing both kinds: each agent gets the control its method takes
    import dataclasses

    mixed = {u.key: u for u in plan(dataclasses.replace(prof, table_methods=["curl", "curl_continuous"]), tmp_path)}
    assert mixed["rl/roundabout/curl/seed0"].args["config"]["control"] == "speed"
    assert mixed["rl/roundabout/curl_continuous/seed0"].args["config"]["control"] == "accel"


def test_profiles_survive_their_yaml_and_bad_methods_are_named(tmp_path):
    for name in profile_names():
        prof = load_profile(name)
        write_yaml(to_dict(prof), tmp_path / f"{name}.yaml")
        assert load_profile(tmp_path / f"{name}.yaml") == prof
    bad = Profile(name="x", frames=1, vae_profile="cpu", vae_max_steps=1, table_methods=["ours", "dqn_best"],
                  scenarios=["intersection5"], seeds=[0], rl_steps=1, curriculum=[])
    with pytest.raises(ValueError, match="dqn_best"):
        plan(bad, tmp_path)


def test_profile_files_are_validated_with_named_errors(tmp_path):
    """A profile names methods as data; a name the registry does not know, or a field that does not exist, is a
    ConfigError naming the file and the field; so is a profile that is neither shipped nor a file."""
    from sumo_bev.config import ConfigError

    good = to_dict(load_profile("demo"))
    for change, field_name in (({"ablation_methods": ["ours", "dqn_best"]}, "ablation_methods"),
                               ({"method_overrides": {"dqn_magic": {"batch_size": 8}}}, "method_overrides"),
                               ({"fractions": {"half": 0.5}}, "fraction_method"),
                               ({"jobz": 2}, "jobz")):
        write_yaml({**good, **change}, tmp_path / "p.yaml")
        with pytest.raises(ConfigError, match=rf"p\.yaml.*{field_name}"):
            load_profile(tmp_path / "p.yaml")
    with pytest.raises(ConfigError, match="unknown profile 'nope': choose one of baselines, budget, cpu, demo, paper"):
        load_profile("nope")


def test_the_papers_numbers_are_data_checked_against_the_method_registry(tmp_path):
    from sumo_bev.config import ConfigError

    from evaluation.paper_numbers import load_paper_numbers, paper_tables

    tables = paper_tables()
    assert tables[("intersection5", "success_pct")]["ours"][10] == (84.7, 3.4)  # Table II
    assert set(tables[("intersection4", "red_light_pct")]["curl"]) == {100}  # Table IV: 100 cars only
    (tmp_path / "n.yaml").write_text("roundabout:\n  crash_pct:\n    dqn_best: {10: [1, 2]}\n")
    with pytest.raises(ConfigError, match=r"n\.yaml: roundabout\.crash_pct\.dqn_best: unknown method"):
        load_paper_numbers(tmp_path / "n.yaml")
    (tmp_path / "n.yaml").write_text("roundabout:\n  crash_pct:\n    ours: {10: [1]}\n")
    with pytest.raises(ConfigError, match=r"ours\.10: expected a vehicle count and \[mean, std\]"):
        load_paper_numbers(tmp_path / "n.yaml")
    # the continuous SAC-AE and CURL sit beside the paper's rows of those methods (their papers run them so)
    from evaluation.paper_numbers import paper_row
    from evaluation.report import side_by_side

    assert [paper_row(m) for m in ("sac_ae_continuous", "curl_continuous", "curl", "ours", "rule")] == [
        "sac_ae", "curl", "curl", "ours", "rule"]
    rows = side_by_side({}, "roundabout", ["curl_continuous"], ["rule"], [10, 50, 100], "success_pct")
    assert rows[2].startswith("| curl_continuous | 60.4 ± 2.9 | 45 ± 1.7 | 48 ± 3 | not run yet")
    assert rows[3].startswith("| rule | – | – | – |")


TINY = tiny_profile()


def test_tiny_profile_runs_every_stage_in_child_processes_and_resumes(tmp_path):
    root = tmp_path / "run"
    out = run(TINY, root, device="cpu")
    assert out["failed"] == [] and out["ran"] == out["units"]
    assert all(is_done(u) for u in plan(TINY, root))
    with open(root / "eval" / "intersection5" / "results.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert sorted(r["method"] for r in rows) == ["ours", "rule"]
    with open(root / "units.csv", newline="") as f:
        assert {r["status"] for r in csv.DictReader(f)} == {"done"}
    assert (root / "figures" / "latent" / "latent_violin.png").is_file()
    assert list((root / "figures").glob("state_of_the_art_success*.png"))
    report = (root / "README.md").read_text()
    assert "84.7 ± 3.4" in report  # the paper's Table II, ours at 10 cars, next to ...
    ours10 = next(line for line in report.splitlines() if line.startswith("| ours |") and "84.7" in line)
    assert "not run yet" not in ours10  # ... this run's number
    assert "**state of the art (Fig. 6), intersection5**" in report  # the curves' last stretch, per figure
    # everything done: a second run starts nothing and rewrites the report
    again = run(TINY, root, device="cpu")
    assert again["ran"] == 0 and again["failed"] == []
    assert Path(again["report"]).is_file()
    # a lost output: only its unit runs again, and units.csv keeps the earlier units' rows beside the new one
    (root / "figures" / "latent" / "latent_violin.png").unlink()
    third = run(TINY, root, device="cpu")
    assert third["ran"] == 1 and third["failed"] == []
    with open(root / "units.csv", newline="") as f:
        assert len(list(csv.DictReader(f))) == out["units"]


def test_one_job_in_process_runs_a_table_whose_agent_is_planned_after_its_evaluation(tmp_path):
    """The plan lists the pixel methods' agents after the evaluations (the cheap tables first); with one job the
    units run in the scheduler's own process, and the evaluation must still start once its agent is done."""
    prof = tiny_profile(table_methods=["curl_continuous"], latent_figures=False, jobs=1, snapshots=2, select_episodes=1,
                        rl_overrides={**TINY.rl_overrides, "checkpoint_every": 60, "batch_size": 8})
    keys = [u.key for u in plan(prof, tmp_path / "run")]
    assert keys.index("eval/intersection5/curl_continuous") < keys.index("rl/intersection5/curl_continuous/seed0")
    out = run(prof, tmp_path / "run", device="cpu")
    assert out["failed"] == [] and out["ran"] == out["units"] == len(keys)
    with open(tmp_path / "run" / "eval" / "intersection5" / "results.csv", newline="") as f:
        assert sorted(r["method"] for r in csv.DictReader(f)) == ["curl_continuous", "rule"]
    # the agent exports as the tables evaluated it: the policy chosen on validation seeds, its encoder inside it
    import numpy as np

    from evaluation.policies import load_policy
    from training.export import export_run

    agent = tmp_path / "run" / "rl" / "intersection5" / "curl_continuous" / "seed0"
    res = export_run(agent, tmp_path / "models")
    assert res["selected"] and res["vae"] is None
    shipped = tmp_path / "models" / "intersection5" / "curl_continuous" / "seed0"
    assert (shipped / "selection.json").read_text() == (agent / "selection.json").read_text()
    frames = np.random.default_rng(0).integers(0, 256, (3, 11, 64, 64), dtype=np.uint8)
    assert np.array_equal(load_policy(shipped / "policy.pt").act(frames), load_policy(agent / "policy_selected.pt").act(frames))


def test_a_unit_runs_once_at_a_time_and_a_dead_holders_lock_is_taken_over(tmp_path):
    import subprocess

    from evaluation.pipeline import Unit
    from evaluation.pipeline.runner import UnitBusy, _lock_path, run_unit, unit_holder

    unit = Unit("figures/latent", "latent", {"vae": str(tmp_path / "missing" / "vae.pt"), "data": str(tmp_path),
                                              "out": str(tmp_path / "fig")})
    lock = _lock_path(tmp_path, unit.key)
    lock.parent.mkdir(parents=True)
    other = subprocess.Popen(["sleep", "30"])
    try:
        lock.write_text(str(other.pid))
        assert unit_holder(tmp_path, unit.key) == other.pid
        with pytest.raises(UnitBusy, match=str(other.pid)):
            run_unit(unit, tmp_path)
    finally:
        other.kill()
        other.wait()
    assert unit_holder(tmp_path, unit.key) is None  # its holder is gone: the lock is stale
    with pytest.raises(FileNotFoundError):  # taken over, the unit runs (and fails on its missing VAE) ...
        run_unit(unit, tmp_path)
    assert not lock.exists()  # ... and lets go of the lock


def test_a_stopped_pipeline_stops_its_children(tmp_path):
    """SIGTERM to the scheduler ends the unit processes it started (they resume from their checkpoints later) and
    still rewrites the report."""
    import os
    import signal
    import subprocess
    import sys
    import time

    from evaluation.pipeline.runner import _lock_path

    write_yaml(to_dict(TINY), tmp_path / "tiny.yaml")
    root = tmp_path / "run"
    code = ("import signal, sys; from evaluation.pipeline import load_profile; "
            "from evaluation.pipeline.runner import _exit_on_sigterm, run; "
            "signal.signal(signal.SIGTERM, _exit_on_sigterm); run(load_profile(sys.argv[1]), sys.argv[2], device='cpu')")
    parent = subprocess.Popen([sys.executable, "-c", code, str(tmp_path / "tiny.yaml"), str(root)],
                              cwd=Path(__file__).resolve().parents[1], stdout=subprocess.DEVNULL)
    lock = _lock_path(root, "dataset")
    deadline = time.time() + 180  # a loaded machine starts Python slowly
    while not lock.is_file() and time.time() < deadline:
        time.sleep(0.2)
    assert lock.is_file(), "the dataset unit never started"
    child = int(lock.read_text() or 0) or None
    while child is None:
        time.sleep(0.1)
        child = int(lock.read_text() or 0) or None
    parent.send_signal(signal.SIGTERM)
    assert parent.wait(timeout=90) == 128 + signal.SIGTERM
    with pytest.raises(ProcessLookupError):
        os.kill(child, 0)
    assert not lock.exists()
    from evaluation.pipeline import read_units

    assert read_units(root / "units.csv")["dataset"]["status"] == "stopped"  # its time is kept for the resume
    assert (root / "README.md").is_file()  # the report is rewritten from what was done, stopped or not


def test_report_orders_the_methods_as_the_paper_and_this_run_rank_them():
    from evaluation.report import orderings, side_by_side

    summ = {("ours", 10): {"crash_pct_mean": "20", "crash_pct_std": "1"},
            ("dqn_rec", 10): {"crash_pct_mean": "10", "crash_pct_std": "2"}}
    lines = orderings(summ, "intersection5", ["dqn_rec", "ours"], [10, 50], "crash_pct")
    assert lines == ["- 10 cars, crash %: paper ours > dqn_rec; sumo-bev dqn_rec > ours (a different best)"]
    rows = side_by_side(summ, "intersection5", ["dqn_rec", "ours"], ["rule"], [10, 50], "crash_pct")
    assert rows[2] == "| dqn_rec | 26.7 ± 0.5 | 33.7 ± 1.7 | 10.0 ± 2.0 | not run yet |"
    assert rows[4].startswith("| rule | – | – | not run yet")


def test_end_of_training_reads_the_last_stretch_of_finished_runs_only(tmp_path):
    from evaluation.report import end_of_training

    cols = ["step", "success", "crash", "timeout"]

    def run(seed, rows, finished=True):
        d = tmp_path / "roundabout" / "ours" / f"seed{seed}"
        d.mkdir(parents=True)
        with (d / "episodes.csv").open("w", newline="") as f:
            w = csv.writer(f)
            w.writerow(cols)
            w.writerows(rows)
        if finished:
            (d / "policy.pt").write_bytes(b"x")

    run(0, [[100, 0, 1, 0], [900, 1, 0, 0], [950, 0, 1, 0]])   # last 20 % of 1000: steps > 800 -> 50 % success
    run(1, [[850, 1, 0, 0], [990, 1, 0, 0]])                   # 100 % success
    run(2, [[900, 0, 0, 1]], finished=False)                   # still training: left out
    rows = end_of_training(tmp_path, "roundabout", ["ours", "dqn_rec"], 1000)
    assert rows[2] == "| ours | 2 | 4 | 75.0 ± 25.0 | 25.0 ± 25.0 | 0.0 ± 0.0 |"
    assert rows[3] == "| dqn_rec | 0 | – | not run yet | not run yet | not run yet |"


def test_recording_rows_give_each_recorded_episode_its_outcome_and_link(tmp_path):
    from evaluation.protocol import EPISODE_COLUMNS
    from evaluation.report import recording_rows

    folder = tmp_path / "eval" / "recordings_roundabout"
    (folder / "gifs").mkdir(parents=True)
    base = {c: 0 for c in EPISODE_COLUMNS}
    rows = [{**base, "method": "ours", "vehicles": 100, "timeout": 1, "length_s": 100.0, "progress_m": 351.4},
            {**base, "method": "rule", "vehicles": 100, "success": 1, "red_light": 1, "length_s": 33.0},
            {**base, "method": "curl", "vehicles": 100, "crash": 1}]  # no GIF (not recorded): left out
    with (folder / "episodes.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, EPISODE_COLUMNS)
        w.writeheader()
        w.writerows(rows)
    for m in ("ours", "rule"):
        (folder / "gifs" / f"{m}_100veh_run0_ep0.gif").write_bytes(b"GIF89a")
    out = recording_rows(tmp_path)
    assert len(out) == 4
    assert out[2] == ("| roundabout | ours | timeout | 100.0 | 351 | "
                      "[ours_100veh_run0_ep0.gif](eval/recordings_roundabout/gifs/ours_100veh_run0_ep0.gif) |")
    assert out[3].startswith("| roundabout | rule | success (passed a red light) | 33.0 | 0 |")
    assert recording_rows(tmp_path / "nothing") == []


def _record_many(path: str, who: str, n: int):
    from evaluation.pipeline.runner import _record_unit

    for i in range(n):
        _record_unit(Path(path), {"unit": f"rl/{who}/{i}", "stage": "rl", "status": "done", "start": float(i),
                                  "wall_s": 1.0, "log": ""})


def test_pipelines_sharing_a_root_keep_each_others_rows_in_units_csv(tmp_path):
    """Two schedulers on one root (the run resumed beside a second one) each record their units: no row is lost,
    and a unit recorded again replaces its row."""
    import multiprocessing as mp

    from evaluation.pipeline import read_units
    from evaluation.pipeline.runner import _record_unit

    path = tmp_path / "units.csv"
    ctx = mp.get_context("fork")
    procs = [ctx.Process(target=_record_many, args=(str(path), who, 40)) for who in ("a", "b")]
    for p in procs:
        p.start()
    for p in procs:
        p.join(60)
        assert p.exitcode == 0
    rows = read_units(path)
    assert len(rows) == 80 and {k.split("/")[1] for k in rows} == {"a", "b"}
    _record_unit(path, {"unit": "rl/a/3", "stage": "rl", "status": "failed", "start": 3.0, "wall_s": 9.0, "log": "x"})
    rows = read_units(path)
    assert len(rows) == 80 and rows["rl/a/3"]["status"] == "failed" and rows["rl/b/3"]["status"] == "done"
    assert (rows["rl/a/3"]["starts"], rows["rl/a/3"]["wall_s_all"]) == (1, 9.0)  # a done unit run again starts over


def test_a_resumed_unit_counts_the_wall_time_of_every_start(tmp_path):
    """units.csv: a unit stopped twice and then finished has 3 starts and the sum of their wall times; the stage
    table adds them; a done unit that runs again (lost output) counts afresh; rows of older runs read as 1 start."""
    from evaluation.pipeline import read_units
    from evaluation.pipeline.runner import _record_unit
    from evaluation.report import stage_times

    path = tmp_path / "units.csv"
    path.write_text("unit,stage,status,start,wall_s,log\nrl/old/0,rl,done,1.0,5.0,\n")  # before starts/wall_s_all
    for status, wall in (("stopped", 100.0), ("stopped", 50.0), ("done", 25.0)):
        _record_unit(path, {"unit": "rl/x/0", "stage": "rl", "status": status, "start": 10.0, "wall_s": wall, "log": ""})
    rows = read_units(path)
    assert (rows["rl/x/0"]["starts"], rows["rl/x/0"]["wall_s_all"], rows["rl/x/0"]["wall_s"]) == (3, 175.0, 25.0)
    assert (rows["rl/old/0"]["starts"], rows["rl/old/0"]["wall_s_all"]) == (1, 5.0)
    assert stage_times(tmp_path)[2].startswith("| agents | 2 / 0 / 0 | 4 | 3.0 min |")
    _record_unit(path, {"unit": "rl/x/0", "stage": "rl", "status": "done", "start": 99.0, "wall_s": 7.0, "log": ""})
    assert (read_units(path)["rl/x/0"]["starts"], read_units(path)["rl/x/0"]["wall_s_all"]) == (1, 7.0)


def test_the_report_reads_the_plan_and_nothing_calls_back():
    """One way: the runner writes the report at the end; the report reads the plan and the profiles, never the
    runner; the plan and the profiles import neither (imports inside functions count too)."""
    import ast

    root = Path(__file__).resolve().parents[1]

    def imports(rel: str) -> set[str]:
        path = root / rel
        package = rel.removesuffix(".py").replace("/", ".").rsplit(".", 1)[0]
        out = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                out |= {a.name for a in node.names}
            elif isinstance(node, ast.ImportFrom):
                base = package.rsplit(".", node.level - 1)[0] if node.level else ""
                mod = ".".join(p for p in (base, node.module or "") if p)
                out |= {mod} | {f"{mod}.{a.name}" for a in node.names}
        return out

    report = imports("evaluation/report.py")
    assert {"evaluation.pipeline.plan", "evaluation.pipeline.profiles"} <= report
    assert not {m for m in report if m.startswith(("evaluation.pipeline.runner", "evaluation.pipeline.__main__"))}
    for rel in ("evaluation/pipeline/plan.py", "evaluation/pipeline/profiles.py", "evaluation/pipeline/__init__.py"):
        bad = {m for m in imports(rel) if m.startswith(("evaluation.report", "evaluation.pipeline.runner"))}
        assert not bad, (rel, bad)
    assert "evaluation.report.write_report" in imports("evaluation/pipeline/runner.py")


def test_a_published_copy_keeps_records_and_figures_lists_the_model_files_and_reads_as_finished(tmp_path):
    import hashlib

    from evaluation.pipeline.publish import main as publish_main
    from evaluation.pipeline.publish import publish

    prof = tiny_profile(latent_figures=False, snapshots=2, select_episodes=1)
    root = tmp_path / "run"
    assert run(prof, root, device="cpu")["failed"] == []
    (root / "eval" / "intersection5" / "big.gif").write_bytes(b"GIF89a" + bytes(2000))
    res = publish(root, tmp_path / "pub", max_gif_bytes=1000)
    pub = tmp_path / "pub"
    assert not list(pub.rglob("*.pt")) and not list(pub.rglob("*.sha256")) and not (pub / "data").exists()
    assert not [p for p in pub.rglob("*") if {"tb", "locks", "logs", "snapshots"} & set(p.relative_to(pub).parts)]
    assert (pub / "eval" / "intersection5" / "tables.md").read_text() == (root / "eval" / "intersection5" / "tables.md").read_text()
    assert res["left_out"] == ["eval/intersection5/big.gif"] and not (pub / "eval" / "intersection5" / "big.gif").exists()
    policy = root / "rl" / "intersection5" / "ours" / "seed0" / "policy.pt"
    listed = (pub / "checkpoints.md").read_text()
    assert f"| `rl/intersection5/ours/seed0/policy.pt` | {policy.stat().st_size} | `{hashlib.sha256(policy.read_bytes()).hexdigest()[:16]}" in listed
    # the copy holds what the plan needs to call every unit finished (without the model files)
    assert {u.key for u in plan(prof, pub) if is_done(u, binaries=False)} == {u.key for u in plan(prof, root)} - {"dataset"}
    res = publish(root, tmp_path / "pub2", exclude=["eval/*/tables.md"])
    assert "eval/intersection5/tables.md" in res["left_out"] and not (tmp_path / "pub2" / "eval" / "intersection5" / "tables.md").exists()
    assert (tmp_path / "pub2" / "eval" / "intersection5" / "results.csv").is_file()
    assert publish_main(["--root", str(tmp_path / "nothing"), "--out", str(tmp_path / "x")]) == 2
    assert publish_main(["--root", str(root), "--out", str(root / "inside")]) == 2
    # a run restored from its published copy (no model files), with one more unit run: publishing it again keeps the
    # copied units' model rows and left-out files, and lists the new unit's model file with its own digest
    import shutil

    restored = tmp_path / "restored"
    shutil.copytree(pub, restored)
    extra = restored / "rl" / "intersection5" / "ours" / "seed9" / "policy.pt"
    extra.parent.mkdir(parents=True)
    extra.write_bytes(b"new unit")
    res = publish(restored, tmp_path / "pub3")
    relisted = (tmp_path / "pub3" / "checkpoints.md").read_text()
    old_rows = [line for line in listed.splitlines() if line.startswith("| `")]
    assert old_rows and all(line in relisted for line in old_rows)
    assert f"| `rl/intersection5/ours/seed9/policy.pt` | 8 | `{hashlib.sha256(b'new unit').hexdigest()[:16]}" in relisted
    assert res["models"] == [("rl/intersection5/ours/seed9/policy.pt", 8, hashlib.sha256(b"new unit").hexdigest())]
    assert res["left_out"] == ["eval/intersection5/big.gif"] and "`eval/intersection5/big.gif`" in relisted
    # a model file the run holds again is listed with its new digest, not the copied row
    policy_rel = "rl/intersection5/ours/seed0/policy.pt"
    (restored / policy_rel).write_bytes(b"retrained")
    publish(restored, tmp_path / "pub4")
    rows4 = [line for line in (tmp_path / "pub4" / "checkpoints.md").read_text().splitlines() if f"`{policy_rel}`" in line]
    assert rows4 == [f"| `{policy_rel}` | 9 | `{hashlib.sha256(b'retrained').hexdigest()[:16]}…` |"]
