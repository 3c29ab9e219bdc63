"""Evaluation: protocol counts, tables and files, recording, generalisation, learning curves, bad input.

Real SUMO and real (tiny) models: a dataset of two short SUMO episodes, a VAE trained for 5
steps (width 8) and a DQN trained for 200 steps are built once per session and shared.
"""
from __future__ import annotations

import csv
import json
import math
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from conftest import ACCEL, BRAKE, S_ACCEL, S_BRAKE, ahead_of_ego, park_vehicle
from evaluation.episodes import evaluate
from evaluation.evaluate import main as evaluate_main
from evaluation.protocol import EPISODE_COLUMNS, RESULT_COLUMNS, eval_seed
from evaluation.tables import SUMMARY_COLUMNS, run_metrics
from evaluation.policies import LearnedPolicy, ScriptedPolicy, load_policy

pytestmark = pytest.mark.usefixtures("one_simulation", "one_torch_thread")  # beside SUMO, more threads only spin
ROOT = Path(__file__).resolve().parents[1]
SHORT = {"sim": {"episode_length_s": 8.0, "warmup_s": 3.0}}


def _rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


@pytest.fixture(scope="session")
def tiny(tmp_path_factory):
    """A tiny VAE and a tiny DQN policy (speed control) trained on intersection5."""
    from sumo_bev import dataset as ds
    from training.loop import Stage, TrainConfig, train
    from training.vae.__main__ import main as vae_main

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp("eval_artefacts")
    try:
        ds.build(root / "data", ds.DatasetConfig(scenarios=["intersection5"], episodes_per_shard=1, vehicles=20,
                                                 episode_s=8.0, warmup_s=5.0, frame_every=4, frames=1),
                 workers=1, progress=False, max_shards=2)
        rc = vae_main(["--data", str(root / "data"), "--out", str(root / "vae"), "--profile", "cpu", "--max-steps", "5",
                       "--channels", "8", "--batch-size", "8", "--no-progress", "--set", "threads=1"])
        assert rc == 0
        run = root / "rl" / "intersection5" / "ours" / "seed0"
        train(TrainConfig(scenario="intersection5", method="ours", encoder=str(root / "vae" / "vae.pt"), control="speed",
                          total_steps=200, num_envs=1, learning_starts=50, batch_size=16, buffer_size=1000,
                          curriculum=[Stage(0, 0)], env={"sim": {"warmup_s": 3, "episode_length_s": 10}, "decision_s": 0.1},
                          progress=False,
                          device="cpu"), run)
    finally:
        torch.set_num_threads(before)
    return {"root": root, "vae": root / "vae" / "vae.pt", "policy": run / "policy.pt", "run": run}


# --------------------------------------------------------------------------------------
# policies
# --------------------------------------------------------------------------------------


def test_scripted_policies_pick_the_right_actions():
    assert ScriptedPolicy("always_brake", "speed").action == S_BRAKE
    assert ScriptedPolicy("always_accelerate", "speed").action == S_ACCEL
    assert ScriptedPolicy("always_brake", "full").action == BRAKE
    assert ScriptedPolicy("always_accelerate", "full").action == ACCEL
    obs = np.zeros((4, 11, 64, 64), np.uint8)
    assert load_policy("scripted:always_accelerate", control="full").act(obs).tolist() == [ACCEL] * 4
    r = load_policy("random", control="full")
    r.reset(7)
    a = r.act(obs)
    r.reset(7)
    assert np.array_equal(a, r.act(obs)) and a.min() >= 0 and a.max() < 9  # seeded by the episode seed


def test_learned_policy_is_the_state_pipeline_plus_greedy_q(tiny):
    from training.latent_env import FrozenRepresentation

    pi = load_policy(tiny["policy"])
    assert isinstance(pi, LearnedPolicy) and pi.label == "ours" and pi.control == "speed" and pi.n_actions == 3
    assert pi.rep.use_hazard and pi.rep.state_dim == 21
    rng = np.random.default_rng(0)
    obs = rng.integers(0, 256, (3, 11, 64, 64), dtype=np.uint8)
    rep = FrozenRepresentation(tiny["vae"], use_hazard=True)
    q = pi.q(torch.as_tensor(rep(obs))).detach().numpy()
    assert pi.act(obs).tolist() == q.argmax(1).tolist()
    ex = pi.explain(obs[0])
    assert set(ex["heads"]) == {"rec", "plan", "pred"}
    assert ex["heads"]["rec"].shape == (64, 64, 3) and ex["heads"]["rec"].dtype == np.uint8
    assert ex["heads"]["plan"].shape == ex["heads"]["pred"].shape == (64, 64)
    assert ex["hazard"] == pytest.approx(float(rep(obs[:1])[0, -1]), abs=1e-5)  # the h the DQN sees


def test_behaviour_mode_acts_as_training_ended_epsilon_greedy_seeded_by_the_episode(tiny, tmp_path, capsys):
    from evaluation.policies import BEHAVIOUR_SEED
    from training.agents.base import epsilon_greedy

    greedy, pi = load_policy(tiny["policy"]), load_policy(tiny["policy"], act="behaviour")
    assert pi.label == "ours_behaviour" and pi.describe()["act"] == "behaviour" and greedy.describe()["act"] == "greedy"
    obs = np.random.default_rng(1).integers(0, 256, (64, 11, 64, 64), dtype=np.uint8)
    g = greedy.act(obs)
    pi.meta["config"]["agent"]["eps_end"] = 0.0  # no exploration left: the greedy actions
    assert np.array_equal(pi.act(obs), g)
    pi.meta["config"]["agent"]["eps_end"] = 1.0  # all exploration: uniform actions, drawn from the episode's generator
    pi.reset(11)
    a = pi.act(obs)
    assert set(a.tolist()) == {0, 1, 2} and not np.array_equal(a, g)
    pi.reset(11)
    assert np.array_equal(pi.act(obs), a)  # the same episode seed, the same draws
    assert np.array_equal(a, epsilon_greedy(g.copy(), 1.0, 3, np.random.default_rng([11, BEHAVIOUR_SEED])))
    pi.reset(12)
    assert not np.array_equal(pi.act(obs), a)
    with pytest.raises(ValueError, match="--act must be one of greedy, behaviour"):
        load_policy(tiny["policy"], act="sampled")
    # the CLI: once per --policy; a label evaluated greedily is not resumed in behaviour mode
    out = tmp_path / "o"
    args = ["--policy", str(tiny["policy"]), "--references", "none", "--vehicles", "0", "--runs", "1", "--episodes", "1",
            "--set", "sim.episode_length_s=4", "--set", "sim.warmup_s=2", "--out", str(out), "--no-progress"]
    assert evaluate_main(args + ["--act", "behaviour", "--act", "greedy"]) == 2
    assert "--act given 2 times for 1 --policy" in capsys.readouterr().err
    assert evaluate_main(args) == 0
    assert evaluate_main(args + ["--act", "behaviour", "--label", "ours"]) == 2
    assert "was evaluated with --act greedy, now behaviour" in capsys.readouterr().err
    assert evaluate_main(args + ["--act", "behaviour"]) == 0  # its own row beside the greedy one
    cfg = json.loads((out / "config.json").read_text())
    assert {(p["label"], p["act"]) for p in cfg["policies"]} == {("ours", "greedy"), ("ours_behaviour", "behaviour")}
    assert {r["method"] for r in _rows(out / "results.csv")} == {"ours", "ours_behaviour"}
    assert "ours_behaviour acting as at the end of training" in (out / "tables.md").read_text()
    assert "the other trained rows greedily" in (out / "tables.md").read_text()


# --------------------------------------------------------------------------------------
# counting on scripted episodes (real SUMO)
# --------------------------------------------------------------------------------------


@pytest.mark.timeout(120)
def test_always_brake_never_succeeds_and_never_crashes_on_an_empty_road(tmp_path):
    res = evaluate(["always_brake"], tmp_path, vehicles=[0], runs=2, episodes=2, aggressive=0.0, env=SHORT,
                   progress=False)
    eps = _rows(tmp_path / "episodes.csv")
    assert len(eps) == 4 and {int(e["run"]) for e in eps} == {0, 1}
    assert sorted(int(e["seed"]) for e in eps) == [eval_seed(r, k) for r in (0, 1) for k in (0, 1)]
    for e in eps:
        assert (e["success"], e["crash"], e["off_road"], e["timeout"], e["red_lights"]) == ("0", "0", "0", "1", "0")
        assert (e["cause"], e["yellow_lights"]) == ("timeout_free", "0")  # standing, nothing ahead
        assert int(e["steps"]) == 16 and float(e["length_s"]) == pytest.approx(8.0)  # 0.5 s decisions
        assert float(e["reward"]) == pytest.approx(-8.0)  # standing still: only the time term, -1 per second
    for r in res["results"]:
        assert (r["crash_pct"], r["success_pct"], r["red_light_pct"], r["timeout_pct"]) == (0.0, 0.0, 0.0, 100.0)
        assert r["mean_length_s"] == pytest.approx(8.0)


@pytest.mark.timeout(120)
def test_always_accelerate_reaches_the_goal_or_runs_a_red_and_counts_match_the_env(tmp_path, make_env):
    # warm-up 8 s puts the first seeds' arrival at the junction in different signal phases
    env_over = {"sim": {"episode_length_s": 20.0, "warmup_s": 8.0}}
    res = evaluate(["always_accelerate"], tmp_path, vehicles=[0], runs=2, episodes=2, aggressive=0.0, control="speed",
                   env=env_over, progress=False)
    eps = _rows(tmp_path / "episodes.csv")
    assert len(eps) == 4
    # replay every evaluation episode by hand and count from the per-step info
    env = make_env("intersection5", vehicles=0, aggressive=0.0, control="speed", decision_s=0.5, **env_over)  # as evaluated
    for e in eps:
        env.reset(seed=int(e["seed"]))
        total, steps, reds = 0.0, 0, 0
        while True:
            _, r, term, trunc, info = env.step(S_ACCEL)
            total, steps = total + r, steps + 1
            reds += len(info["events"]["red_light_tls"])
            if term or trunc:
                break
        ev = info["events"]
        assert int(e["steps"]) == steps and float(e["reward"]) == pytest.approx(total, abs=1e-3)
        assert int(e["success"]) == int(ev["goal_reached"]) and int(e["crash"]) == int(ev["collision"])
        assert int(e["red_lights"]) == reds == info["episode_stats"]["red_lights"]
        assert int(e["red_light"]) == int(reds > 0)
        assert int(e["success"]) or reds > 0
    assert {int(e["red_light"]) for e in eps} == {0, 1}, "expected both a red crossing and a clean pass"
    for r in res["results"]:
        mine = [e for e in eps if int(e["run"]) == r["run"]]
        assert r["red_light_pct"] == pytest.approx(100 * np.mean([int(e["red_light"]) for e in mine]))
        assert r["success_pct"] == pytest.approx(100 * np.mean([int(e["success"]) for e in mine]))
        assert r["mean_reward"] == pytest.approx(np.mean([float(e["reward"]) for e in mine]), abs=1e-3)


@pytest.mark.timeout(120)
def test_driving_into_a_parked_car_is_a_crash(tmp_path):
    def park_ahead(env):
        park_vehicle(env, "parked", ahead_of_ego(env, 14.0), env.ego.yaw)

    env_over = {"sim": {"episode_length_s": 10.0, "warmup_s": 3.0}}
    res = evaluate(["always_accelerate", "always_brake"], tmp_path, vehicles=[0], runs=1, episodes=2, aggressive=0.0,
                   control="speed", env=env_over, on_reset=park_ahead, progress=False)
    by = {r["method"]: r for r in res["results"]}
    assert by["always_accelerate"]["crash_pct"] == 100.0 and by["always_accelerate"]["success_pct"] == 0.0
    assert by["always_brake"]["crash_pct"] == 0.0 and by["always_brake"]["timeout_pct"] == 100.0
    for e in _rows(tmp_path / "episodes.csv"):
        if e["method"] == "always_accelerate":
            assert e["crash"] == "1" and float(e["length_s"]) < 10.0 and float(e["reward"]) < -100  # the -200 term
            assert e["cause"] == "crash_rear_end"
        else:
            assert e["cause"] == "timeout_queue"  # standing 9.5 m behind the parked car
    md = (tmp_path / "tables.md").read_text()
    crashes = _table(md, "## Crashes by kind")
    assert crashes[0][:4] == ["Method", "cars", "episodes", "queue red"]
    crash_of = {r[0]: r for r in crashes[2:]}
    assert crash_of["always_accelerate"][:5] == ["always_accelerate", "0", "2", "0 (0.0 %)", "2 (100.0 %)"]
    timeouts = _table(md, "## Timeouts by kind")
    assert timeouts[0][3:] == ["free", "queue", "red", "slow"]
    assert {r[0]: r[3:] for r in timeouts[2:]}["always_brake"] == ["0 (0.0 %)", "2 (100.0 %)", "0 (0.0 %)", "0 (0.0 %)"]
    passes = {r[0]: r for r in _table(md, "## Red-light passes by phase")[2:]}
    assert passes["always_accelerate"] == ["always_accelerate", "0", "2", "0 (0.0 %)", "0 (0.0 %)"]


# --------------------------------------------------------------------------------------
# files, tables, resume, recording
# --------------------------------------------------------------------------------------


def _table(md: str, heading_start: str) -> list[list[str]]:
    lines = md.splitlines()
    i = next(k for k, ln in enumerate(lines) if ln.startswith(heading_start))
    rows = []
    for ln in lines[i + 1:]:
        if ln.startswith("## "):
            break
        if ln.startswith("|"):
            rows.append([c.strip() for c in ln.strip("|").split("|")])
    return rows


@pytest.mark.timeout(180)
def test_outputs_have_the_papers_shape_resume_and_record(tiny, tmp_path):
    out = tmp_path / "eval"
    kw = dict(vehicles="0,3", episodes=1, aggressive=0.0, env={"sim": {"episode_length_s": 5.0, "warmup_s": 2.0}},
              progress=False)
    res = evaluate([tiny["policy"], "always_brake"], out, runs=2, record=1, record_every=5, **kw)
    assert res["control"] == "speed" and res["units_run"] == 8
    results, summary, eps = (_rows(out / f) for f in ("results.csv", "summary.csv", "episodes.csv"))
    assert list(results[0]) == RESULT_COLUMNS and list(summary[0]) == SUMMARY_COLUMNS and list(eps[0]) == EPISODE_COLUMNS
    assert len(results) == 8 and len(eps) == 8 and len(summary) == 4
    assert {(r["method"], r["vehicles"], r["run"]) for r in results} == \
        {(m, v, r) for m in ("ours", "always_brake") for v in ("0", "3") for r in ("0", "1")}
    for s in summary:
        rs = [r for r in results if (r["method"], r["vehicles"]) == (s["method"], s["vehicles"])]
        vals = [float(r["success_pct"]) for r in rs]
        assert float(s["success_pct_mean"]) == pytest.approx(np.mean(vals)) and float(s["success_pct_std"]) == \
            pytest.approx(np.std(vals))
    md = (out / "tables.md").read_text()
    for head in ("## Table I: Crash %", "## Table II: Success %", "## Table III: Red-light passing %"):
        t = _table(md, head)
        assert t[0] == ["Method", "0 cars", "3 cars"] and [r[0] for r in t[2:]] == ["ours", "always_brake"]
        assert all(re_cell(c) for r in t[2:] for c in r[1:])
    assert "at least one red-light crossing" in md
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["seeds"]["base"] == 2**30 and cfg["vehicles"] == [0, 3] and cfg["runs"] == 2
    assert [p["label"] for p in cfg["policies"]] == ["ours", "always_brake"]
    assert cfg["policies"][0]["encoder"] == str(tiny["vae"]) and cfg["policies"][0]["use_hazard"] is True
    # one GIF per method and vehicle count (run 0, episode 0): BEV + 3 VAE heads for ours, BEV only for the script
    import imageio.v3 as iio

    gifs = sorted(p.name for p in (out / "gifs").glob("*.gif"))
    assert gifs == ["always_brake_0veh_run0_ep0.gif", "always_brake_3veh_run0_ep0.gif", "ours_0veh_run0_ep0.gif",
                    "ours_3veh_run0_ep0.gif"]
    frames = iio.imread(out / "gifs" / "ours_0veh_run0_ep0.gif", index=None)
    steps = int(next(e["steps"] for e in eps if (e["method"], e["vehicles"], e["run"]) == ("ours", "0", "0")))
    assert frames.shape[0] == math.ceil(steps / 5) + 1 and frames.shape[2] == 4 * 128
    assert iio.imread(out / "gifs" / "always_brake_0veh_run0_ep0.gif", index=None).shape[2] >= 128
    # resume: nothing to do; one more run adds only its units; another protocol is refused
    again = evaluate([tiny["policy"], "always_brake"], out, runs=2, **kw)
    assert again["units_run"] == 0 and _rows(out / "results.csv") == results
    more = evaluate([tiny["policy"], "always_brake"], out, runs=3, **kw)
    assert more["units_run"] == 4 and len(_rows(out / "results.csv")) == 12
    assert _rows(out / "results.csv")[:2] == [r for r in results if r["method"] == "ours" and r["vehicles"] == "0"]
    with pytest.raises(ValueError, match="other settings"):
        evaluate(["always_brake"], out, runs=1, **{**kw, "episodes": 2})


def re_cell(c: str) -> bool:
    import re

    return re.fullmatch(r"(\*\*)?-?\d+\.\d ± \d+\.\d(\*\*)?", c) is not None


@pytest.mark.timeout(180)
def test_generalise_command_on_a_tiny_model(tiny, tmp_path):
    out = tmp_path / "gen"
    cmd = [sys.executable, "-m", "evaluation.generalise", "--policy", str(tiny["policy"]), "--policy", "always_brake",
           "--vehicles", "0,2", "--runs", "2", "--episodes", "1", "--set", "sim.episode_length_s=5",
           "--set", "sim.warmup_s=2", "--out", str(out), "--workers", "2", "--no-progress", "--references", "none"]
    p = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=170,
                       env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert p.returncode == 0, p.stderr[-3000:]
    results = _rows(out / "results.csv")
    assert len(results) == 8 and {r["scenario"] for r in results} == {"intersection4"}
    md = (out / "tables.md").read_text()
    assert "trained on intersection5, evaluated on intersection4" in md
    t = _table(md, "## Table IV")
    assert t[0] == ["Metric", "Method", "0 cars", "2 cars"]
    assert [(r[0], r[1]) for r in t[2:]] == [("Crash %", "ours"), ("", "always_brake"), ("Success %", "ours"),
                                             ("", "always_brake"), ("Red-light passing %", "ours"), ("", "always_brake")]
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["scenario"] == "intersection4"
    assert cfg["generalisation"]["trained_on"][str(tiny["policy"])] == "intersection5"
    for r in results:
        assert float(r["crash_pct"]) + float(r["success_pct"]) + float(r["off_road_pct"]) + float(r["timeout_pct"]) == 100


# --------------------------------------------------------------------------------------
# learning curves
# --------------------------------------------------------------------------------------


def _write_episodes(path: Path, rewards, steps):
    from training.loop import EPISODE_COLUMNS as COLS

    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, COLS)
        w.writeheader()
        for i, (r, s) in enumerate(zip(rewards, steps)):
            w.writerow({c: 0 for c in COLS} | {"step": s, "episode": i, "reward": r})


def test_learning_curves_group_by_method_and_bin_on_a_common_grid(tiny, tmp_path):
    from evaluation.curves import main as curves_main

    rl = tmp_path / "rl"
    shutil.copytree(tiny["run"], rl / "intersection5" / "ours" / "seed0")
    steps = list(range(10, 201, 10))
    _write_episodes(rl / "intersection5" / "dqn_rec" / "seed0" / "episodes.csv", [1.0] * 20, steps)
    _write_episodes(rl / "intersection5" / "dqn_rec" / "seed1" / "episodes.csv", [3.0] * 10, steps[::2])
    _write_episodes(rl / "roundabout" / "ours" / "seed0" / "episodes.csv", [5.0] * 20, steps)
    (rl / "intersection5" / "eval").mkdir()
    (rl / "intersection5" / "eval" / "episodes.csv").write_text("method,reward\nx,1\n")  # not a training log: skipped
    assert curves_main(["--runs", str(rl), "--out", str(tmp_path / "c" / "curves.png"), "--bins", "4"]) == 0
    assert (tmp_path / "c" / "curves_intersection5.png").stat().st_size > 1000
    assert (tmp_path / "c" / "curves_roundabout.png").is_file()
    rows = _rows(tmp_path / "c" / "curves.csv")
    dq = [r for r in rows if r["method"] == "dqn_rec"]
    assert [float(r["step_hi"]) for r in dq] == [50.0, 100.0, 150.0, 200.0]
    assert all(float(r["mean"]) == 2.0 and float(r["std"]) == 1.0 and r["n_seeds"] == "2" for r in dq)
    ours = [r for r in rows if r["scenario"] == "intersection5" and r["method"] == "ours"]
    logged = _rows(tiny["run"] / "episodes.csv")
    assert len(ours) >= 1 and float(ours[-1]["mean"]) == pytest.approx(float(logged[-1]["reward"]))
    # one scenario: the PNG is --out itself
    assert curves_main(["--runs", str(rl / "roundabout"), "--out", str(tmp_path / "r.png")]) == 0
    assert (tmp_path / "r.png").is_file()
    assert curves_main(["--runs", str(tmp_path / "nothing"), "--out", str(tmp_path / "x.png")]) == 2
    # finished_only: only the runs that wrote policy.pt (the tiny run did; the hand-written logs did not)
    from evaluation.curves import make_curves
    res = make_curves(rl, tmp_path / "f.png", "reward", finished_only=True)
    assert res["runs"] == {"intersection5": {"ours": 1}}
    with pytest.raises(FileNotFoundError, match="finished"):
        make_curves(rl / "roundabout", tmp_path / "g.png", "reward", finished_only=True)


# --------------------------------------------------------------------------------------
# bad input
# --------------------------------------------------------------------------------------


def test_bad_policies_are_refused_with_clear_errors(tiny, tmp_path, capsys):
    with pytest.raises(FileNotFoundError, match="policy checkpoint not found"):
        load_policy(tmp_path / "nope" / "policy.pt")
    assert evaluate_main(["--policy", str(tmp_path / "nope.pt"), "--out", str(tmp_path / "o"), "--no-progress"]) == 2
    assert "error: policy checkpoint not found" in capsys.readouterr().err
    assert not (tmp_path / "o" / "results.csv").exists()

    def policy_copy(name, **changes):
        ck = torch.load(tiny["policy"], weights_only=True)
        ck.update(changes)
        torch.save(ck, tmp_path / name)
        return tmp_path / name

    # encoder trained with another channel spec
    vae = torch.load(tiny["vae"], weights_only=True)
    vae["channel_spec"] = {**vae["channel_spec"], "channels": list(reversed(vae["channel_spec"]["channels"]))}
    torch.save(vae, tmp_path / "vae_other_spec.pt")
    with pytest.raises(ValueError, match="channel spec"):
        load_policy(policy_copy("spec.pt", encoder=str(tmp_path / "vae_other_spec.pt")))
    assert evaluate_main(["--policy", str(tiny["policy"]), "--encoder", str(tmp_path / "vae_other_spec.pt"),
                          "--out", str(tmp_path / "o"), "--no-progress"]) == 2
    assert "channel spec" in capsys.readouterr().err
    # unknown method, missing encoder, wrong control, not a policy file, unknown script
    with pytest.raises(ValueError, match="unknown method 'dqn_magic'"):
        load_policy(policy_copy("method.pt", method="dqn_magic"))
    with pytest.raises(FileNotFoundError, match="encoder checkpoint of method 'ours' not found"):
        load_policy(policy_copy("enc.pt", encoder=str(tmp_path / "gone" / "vae.pt")))
    with pytest.raises(ValueError, match="trained with control 'speed'"):
        load_policy(tiny["policy"], control="full")
    with pytest.raises(ValueError, match="not a policy written by training.train"):
        load_policy(tiny["vae"])
    with pytest.raises(ValueError, match="unknown scripted policy"):
        load_policy("scripted:fly")
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="unreadable"):
        load_policy(tmp_path / "junk.pt")
    # a relative encoder path (as training stores it, relative to where it ran) is also found above the policy
    moved = tiny["root"] / "rl" / "moved"
    moved.mkdir(exist_ok=True)
    shutil.copy(policy_copy("rel.pt", encoder="vae/vae.pt"), moved / "policy.pt")
    assert load_policy(moved / "policy.pt").rep.checkpoint == str(tiny["vae"])
    # a trainer checkpoint.pt is accepted too (its online network)
    assert load_policy(tiny["run"] / "checkpoint.pt").n_actions == 3


def test_bad_protocol_arguments(tmp_path):
    from sumo_bev.config import ConfigError
    from sumo_bev.scenario import ScenarioError

    for kw, err, msg in (({"vehicles": "10,x"}, ValueError, "--vehicles"), ({"runs": 0}, ValueError, "--runs"),
                         ({"aggressive": 1.5}, ValueError, "--aggressive"),
                         ({"env": {"sim": {"episode_length_s": -1}}}, ConfigError, "episode_length_s"),
                         ({"scenario": "nowhere"}, ScenarioError, "nowhere"),
                         ({"device": "gpu"}, ConfigError, "--device: 'gpu' is not a device")):
        with pytest.raises(err, match=msg):
            evaluate(["always_brake"], tmp_path / "o", **{"episodes": 1, "progress": False, **kw})
    assert not (tmp_path / "o" / "results.csv").exists()  # refused before anything ran
    assert run_metrics([{"crash": 1, "success": 0, "red_light": 1, "off_road": 0, "timeout": 0, "reward": -3.0,
                         "length_s": 2.0, "red_lights": 2}])["red_light_pct"] == 100.0


@pytest.mark.timeout(180)
def test_a_dead_worker_is_named_with_its_unit_and_seed_and_nothing_hangs(tmp_path):
    import re
    import signal
    import threading
    import time

    from sumo_bev.procs import WorkerDied

    killed = {}

    def kill_a_worker_after_the_first_result():
        while not (tmp_path / "results.csv").is_file():
            time.sleep(0.05)
        r = subprocess.run(["pgrep", "-P", str(os.getpid())], capture_output=True, text=True)
        kids = sorted(int(x) for x in r.stdout.split()
                      if "spawn_main" in Path(f"/proc/{x}/cmdline").read_text(errors="replace"))
        killed["pid"], killed["t"] = kids[0], time.time()
        os.kill(kids[0], signal.SIGKILL)

    threading.Thread(target=kill_a_worker_after_the_first_result, daemon=True).start()
    with pytest.raises(WorkerDied) as err:
        evaluate(["always_brake"], tmp_path, scenario="intersection4", vehicles=[0], runs=6, episodes=6,
                 aggressive=0.0, env={"sim": {"episode_length_s": 20.0, "warmup_s": 1.0}}, workers=2, progress=False)
    assert time.time() - killed["t"] < 10
    m = re.fullmatch(rf"evaluation worker \(pid {killed['pid']}, exit code -9\) died running always_brake on "
                     r"intersection4, 0 vehicles, run (\d), episode (\d) \(seed (\d+)\)", str(err.value))
    assert m, str(err.value)
    run, episode, seed = map(int, m.groups())
    assert seed == eval_seed(run, episode)
    done = {int(r["run"]) for r in _rows(tmp_path / "results.csv")}
    assert run not in done                       # the unit it was running is not reported as finished
    r = subprocess.run(["pgrep", "-P", str(os.getpid())], capture_output=True, text=True)
    assert not [x for x in r.stdout.split() if "spawn_main" in Path(f"/proc/{x}/cmdline").read_text(errors="replace")]


def test_table_rows_follow_the_method_registry_then_the_references_however_they_were_added():
    """An evaluation folder filled over several calls (references first, a baseline later) still lists the paper's
    agent and its baselines first, then the reference rows, then other labels in the order given."""
    from evaluation.tables import table_order

    assert table_order(["rule", "dqn_cnn_e2e", "mine", "always_brake", "autopilot", "dqn_rec", "ours", "rule"]) == \
        ["ours", "dqn_rec", "dqn_cnn_e2e", "rule", "autopilot", "always_brake", "mine"]


def test_a_recording_over_the_limit_is_written_smaller(tmp_path):
    """EpisodeRecorder.save re-encodes a GIF above max_bytes (noisy frames compress badly) and keeps it a GIF."""
    from PIL import Image

    from evaluation.record import shrink_gif

    rng = np.random.default_rng(0)
    frames = [rng.integers(0, 255, (96, 128, 3), dtype=np.uint8) for _ in range(24)]
    big = tmp_path / "big.gif"
    frames_img = [Image.fromarray(f) for f in frames]
    frames_img[0].save(big, save_all=True, append_images=frames_img[1:], duration=500, loop=0)
    limit = big.stat().st_size // 3
    small = tmp_path / "small.gif"
    step, colours = shrink_gif(frames, 500, small, limit)
    assert small.stat().st_size <= limit and step > 1
    with Image.open(small) as im:
        assert im.n_frames == len(frames[::step]) and im.info["duration"] == 500 * step
