"""The benchmarks' one home (benchmarks/): every section is registered, and a tiny run of the simulator section
prints one JSON object whose ratio is measured in that run (raw libsumo and the env side by side)."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _run(*args, timeout=240):
    return subprocess.run([sys.executable, "-m", "benchmarks", *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=timeout)


def test_every_section_is_registered_in_one_cli():
    r = _run("--help")
    assert r.returncode == 0, r.stderr
    choices = r.stdout.split("--only {", 1)[1].split("}", 1)[0].split(",")
    assert set(choices) == {"results", "dataset", "vae", "agent", "methods", "ray", "updates"}


def test_a_tiny_simulator_run_gives_json_with_the_ratio_of_the_same_run():
    r = _run("--json", "--only", "results", "--scenarios", "intersection5", "--vehicles", "10", "--steps", "40",
             "--blocks", "2")
    assert r.returncode == 0, r.stderr[-2000:]
    out = json.loads(r.stdout)  # only the JSON object on stdout (SUMO's own output goes to stderr)
    row, = out["results"]
    assert row["raw_steps_per_s"] > 0 and row["env_steps_per_s"] > 0
    assert abs(row["env_over_raw"] - row["env_steps_per_s"] / row["raw_steps_per_s"]) < 0.01
    assert out["meta"]["sections"] == ["results"] and out["meta"]["steps"] == 40


def test_a_bad_scenario_is_a_usage_error_naming_it():
    r = _run("--scenarios", "no_such_net", "--only", "results")
    assert r.returncode == 2 and "no_such_net" in r.stderr and "Traceback" not in r.stderr


def test_the_update_section_times_every_pixel_method_beside_the_reference_in_one_run():
    from benchmarks.updates import AGENTS, measure

    out = measure(batch_sizes=(4,), rounds=1, shape=(11, 64, 64))
    ms, ratio = out["batch4"]["ms"], out["batch4"]["over_nature_dqn"]
    assert set(ms) == {"nature_dqn", *AGENTS} and all(v > 0 for v in ms.values())
    assert all(abs(ratio[k] - ms[k] / ms["nature_dqn"]) < 0.01 + 0.01 * ratio[k] for k in AGENTS)  # same run's ratio
