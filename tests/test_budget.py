"""The budget study (evaluation.pipeline.budget): one pipeline per budget, the curriculum's shape kept, the VAEs shared,
and the study's table and figure (real SUMO, real torch, child processes)."""
from __future__ import annotations

import csv
import json

import pytest

from conftest import tiny_profile  # noqa: E402
from evaluation.pipeline import is_done, load_profile, plan
from evaluation.pipeline.budget import budget_dir, budget_profile, run_study, split_only, write_study
from evaluation.pipeline.runner import run
from sumo_bev.config import ConfigError, to_dict, write_yaml


def test_each_budget_scales_the_curriculum_and_only_the_first_runs_the_references(tmp_path):
    prof = load_profile("budget")
    assert prof.budgets == [45000, 90000, 180000] and prof.table_methods == ["dqn_rec", "ours", "ours_aff"]
    subs = [budget_profile(prof, b, tmp_path) for b in prof.budgets]
    assert [s.rl_steps for s in subs] == prof.budgets and all(s.budgets == [] for s in subs)
    assert [[st["steps"] for st in s.curriculum] for s in subs] == [[2000, 7000, 14000, 0], [4000, 14000, 28000, 0],
                                                                    [8000, 28000, 56000, 0]]
    assert [[st["vehicles"] for st in s.curriculum] for s in subs] == [[0, 10, 50, 100]] * 3
    assert subs[0].references == ["rule", "autopilot", "always_brake"] and subs[1].references == subs[2].references == []
    # every other field is the profile's
    same = lambda s: {k: v for k, v in to_dict(s).items()  # noqa: E731
                      if k not in ("name", "rl_steps", "curriculum", "budgets", "references", "description")}
    assert same(subs[0]) == same(subs[1]) == same(subs[2]) == same(prof)
    # the shipped VAEs serve every budget; without vae_from the later budgets read the first one's
    assert {s.vae_from for s in subs} == {"models/vae"}
    own = tiny_profile(budgets=[60, 120], rl_steps=60)
    assert budget_profile(own, 60, tmp_path).vae_from == ""
    assert budget_profile(own, 120, tmp_path).vae_from == str(tmp_path / "b60" / "vae")
    assert [budget_dir(b) for b in (45000, 90000, 1500)] == ["b45k", "b90k", "b1500"]


def test_only_picks_budgets_or_units_of_every_budget():
    assert split_only(None, [1000, 2000]) == {1000: None, 2000: None}
    assert split_only("b2k", [1000, 2000]) == {2000: None}
    assert split_only("b1k/rl/x,eval", [1000, 2000]) == {1000: "rl/x,eval", 2000: "eval"}


def test_bad_budgets_and_a_vae_folder_without_a_vae_are_named(tmp_path):
    for bad in ([45000, 45000], [0], [-5]):
        with pytest.raises(ConfigError, match="budgets"):
            tiny_profile(budgets=bad).validate()
    with pytest.raises(ConfigError, match="vae_from"):
        tiny_profile(vae_from="models/vae", fractions={"half": 0.5}, fraction_method="ours").validate()
    prof = tiny_profile(table_methods=["dqn_rec"], vae_from=str(tmp_path / "nowhere"), snapshots=0,
                        latent_figures=False)
    units = plan(prof, tmp_path / "run")
    assert [u.key for u in units if u.stage in ("dataset", "vae")] == ["vae/rec"]  # no dataset to build
    assert units[0].kind == "vae_copy"
    out = run(prof, tmp_path / "run", device="cpu", only="vae")
    assert out["failed"] == ["vae/rec"]
    assert "profile field vae_from: " + str(tmp_path / "nowhere" / "rec") in (tmp_path / "run" / "logs" / "vae__rec.log").read_text()


def test_a_tiny_study_trains_every_budget_on_one_vae_and_tables_them_against_budget(tmp_path):
    prof = tiny_profile(table_methods=["dqn_rec"], budgets=[60, 120], rl_steps=60, snapshots=2, select_episodes=1,
                        latent_figures=False, curriculum=[{"vehicles": 0, "steps": 30}, {"vehicles": 10, "steps": 0}],
                        rl_overrides={**tiny_profile().rl_overrides, "checkpoint_every": 30, "learning_starts": 20})
    root = tmp_path / "study"
    out = run_study(prof, root, device="cpu")
    assert out["failed"] == []
    first, second = budget_profile(prof, 60, root), budget_profile(prof, 120, root)
    assert all(is_done(u) for u in plan(first, root / "b60")) and all(is_done(u) for u in plan(second, root / "b120"))
    # the second budget built no dataset and copied the first one's VAE
    assert not (root / "b120" / "data").exists()
    for f in ("vae.pt", "vae.pt.sha256", "summary.json"):  # the checksum too: the agents load it verified
        assert (root / "b120" / "vae" / "rec" / f).read_bytes() == (root / "b60" / "vae" / "rec" / f).read_bytes()
    cfg = json.loads((root / "b120" / "rl" / "intersection5" / "dqn_rec" / "seed0" / "summary.json").read_text())
    assert cfg["steps"] == 120
    resolved = (root / "b120" / "rl" / "intersection5" / "dqn_rec" / "seed0" / "config.yaml").read_text()
    assert "steps: 60" in resolved  # the first stage scaled from 30 to 60 decisions
    with open(root / "budget.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert {(r["method"], r["budget"]) for r in rows} == {("dqn_rec", "60"), ("dqn_rec", "120"), ("rule", "0")}
    assert all(r["paper_success"] == "71.3" for r in rows if r["method"] == "dqn_rec")  # Table II, 10 cars
    md = (root / "budget.md").read_text()
    assert "| dqn_rec | 60 |" in md and "| dqn_rec | 120 |" in md and "| rule (reference) |" in md and "| dqn_rec (paper, CARLA) |" in md
    assert (root / "budget.png").is_file()
    with open(root / "budget_wall.csv", newline="") as f:
        walls = list(csv.DictReader(f))
    assert [int(w["agents"]) for w in walls] == [1, 1] and all(float(w["agent_wall_s"]) > 0 for w in walls)
    # everything done: a second start runs nothing and rewrites the study's files
    (root / "budget.md").unlink()
    again = run_study(prof, root, device="cpu")
    assert again["failed"] == [] and all(v["ran"] == 0 for v in again["budgets"].values())
    assert (root / "budget.md").is_file()
    # the profile the study ran is beside it and loads as it was
    assert load_profile(root / "profile.yaml") == prof
    write_yaml(to_dict(prof), tmp_path / "p.yaml")
    assert write_study(load_profile(tmp_path / "p.yaml"), root)["study_rows"] == len(rows)


def test_the_report_command_reads_the_profile_the_run_wrote(tmp_path, capsys):
    """`python -m evaluation.report --root R` rebuilds R's report with R/profile.yaml (a budget's run, a custom
    profile), not with a shipped profile that has other scenarios; without that file it says to name one."""
    from evaluation.report import main

    prof = budget_profile(load_profile("budget"), 90000, tmp_path)
    write_yaml(to_dict(prof), tmp_path / "b90k" / "profile.yaml")
    assert main(["--root", str(tmp_path / "b90k")]) == 0
    report = (tmp_path / "b90k" / "README.md").read_text()
    assert "profile `budget-b90k`" in report and "90,000 decisions per agent" in report
    assert "eval/roundabout" not in report and "eval/generalise" not in report
    with pytest.raises(SystemExit):
        main(["--root", str(tmp_path / "nothing")])
    assert "profile.yaml not found: name the run's profile with --profile" in capsys.readouterr().err
