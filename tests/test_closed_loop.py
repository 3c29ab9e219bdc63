"""The learnable closed loop: decision interval, reward in physical units, signal offsets, reference drivers."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from sumo_bev.config import ConfigError, EnvConfig, RewardConfig, from_dict, merge
from sumo_bev.env import REWARD_TERMS

from conftest import S_ACCEL, ahead_of_ego, park_vehicle, stop_line_s

pytestmark = pytest.mark.usefixtures("one_simulation")

SHORT = {"sim": {"episode_length_s": 12.0, "warmup_s": 3.0}}


def _drive(env, action, seed):
    """Constant action until the episode ends: (return, per-term sums, last info, env steps)."""
    env.reset(seed=seed)
    total, terms, n = 0.0, dict.fromkeys(REWARD_TERMS, 0.0), 0
    while True:
        _, r, term, trunc, info = env.step(action)
        total += r
        n += 1
        for k, v in info["reward_terms"].items():
            terms[k] += v
        if term or trunc:
            return total, terms, info, n


def test_same_trajectory_same_return_at_two_decision_intervals(make_env):
    out = {}
    for dec in (0.1, 0.5):
        env = make_env("intersection5", vehicles=10, aggressive=0.5, control="speed", decision_s=dec, **SHORT)
        out[dec] = _drive(env, S_ACCEL, seed=11)
        env.close()
    (r1, t1, i1, n1), (r5, t5, i5, n5) = out[0.1], out[0.5]
    assert i1["step"] == i5["step"] and n1 == i1["step"] and n5 == -(-i5["step"] // 5)  # 5 SUMO steps per decision
    assert r1 == pytest.approx(r5, abs=1e-6)
    for k in REWARD_TERMS:
        assert t1[k] == pytest.approx(t5[k], abs=1e-6), k
    assert t1["speed"] > 10.0  # metres driven (capped at the target speed), not speed per step


def test_return_does_not_depend_on_step_length(make_env):
    """Rates times elapsed time: halving the SUMO step keeps the time term and (nearly) the speed term."""
    res = {}
    for dt in (0.1, 0.05):
        env = make_env("intersection5", vehicles=0, control="speed", decision_s=0.5,
                       sim={"episode_length_s": 8.0, "warmup_s": 1.0, "step_length": dt})
        res[dt] = _drive(env, S_ACCEL, seed=3)
        env.close()
    (_, a, ia, _), (_, b, ib, _) = res[0.1], res[0.05]
    assert ia["time_s"] == pytest.approx(8.0) and ib["time_s"] == pytest.approx(8.0)
    assert a["time"] == pytest.approx(-8.0) and b["time"] == pytest.approx(-8.0)
    assert b["speed"] == pytest.approx(a["speed"], rel=0.03)


def test_collision_inside_an_action_repeat_ends_at_that_sumo_step(make_env):
    steps = {}
    for dec in (0.1, 1.0):
        env = make_env("intersection5", vehicles=0, control="speed", decision_s=dec, **SHORT)
        env.reset(seed=5)
        park_vehicle(env, "parked", ahead_of_ego(env, 12.0), env.ego.yaw)
        n = 0
        while True:
            _, r, term, trunc, info = env.step(S_ACCEL)
            n += 1
            if term or trunc:
                break
        assert term and info["events"]["collision"] and info["reward_terms"]["collision"] == env.cfg.reward.collision
        steps[dec] = (info["step"], n)
        env.close()
    assert steps[0.1][0] == steps[1.0][0]  # the same SUMO step
    assert steps[1.0][0] % 10 != 0 or steps[1.0][1] == steps[1.0][0] // 10  # ended inside the repeat, not after it
    assert steps[1.0][1] == -(-steps[0.1][0] // 10)


def test_red_crossings_inside_a_repeat_are_all_counted(make_env):
    env = make_env("intersection5", vehicles=0, control="speed", decision_s=2.0,
                   sim={"episode_length_s": 30.0, "warmup_s": 1.0, "random_signal_offset": False})
    env.reset(seed=1)
    tl = env.bridge.libsumo.trafficlight
    tl.setPhase("C", 3)  # another approach's green: the ego's stop line stays red
    tl.setPhaseDuration("C", 60.0)
    total_red = 0
    while True:
        _, r, term, trunc, info = env.step(S_ACCEL)
        total_red += info["reward_terms"]["red_light"] != 0.0
        if term or trunc:
            break
    assert info["episode_stats"]["red_lights"] == 1 and total_red == 1


def test_signal_offset_from_episode_seed(make_env):
    env = make_env("intersection5", vehicles=0, control="speed", **SHORT)
    env.reset(seed=21)
    a = dict(env.signal_offsets)
    state_a = env.bridge.tls_states()
    env.reset(seed=21)
    assert env.signal_offsets == a and env.bridge.tls_states() == state_a
    offsets = set()
    for s in range(6):
        env.reset(seed=100 + s)
        offsets.add(round(env.signal_offsets["C"], 3))
    assert len(offsets) == 6 and all(0 <= o < 95 for o in offsets)  # intersection5's cycle is 95 s
    env.close()
    fixed = make_env("intersection5", vehicles=0, control="speed", sim={**SHORT["sim"], "random_signal_offset": False})
    fixed.reset(seed=21)
    assert fixed.signal_offsets == {}
    # the program's own start: a0 green for the first 14 s, so after the 3 s warm-up the state is phase 0
    assert fixed.bridge.libsumo.trafficlight.getPhase("C") == 0


def test_reward_presets():
    paper = from_dict(RewardConfig, {"preset": "paper"})
    assert paper.speed_weight * 0.1 == pytest.approx(1.0) and paper.time * 0.1 == pytest.approx(-0.1)
    assert paper.collision == -200 and paper.red_light == -10 and paper.overspeed * 0.1 == pytest.approx(-10)
    over = from_dict(RewardConfig, {"preset": "paper", "collision": -50})
    assert over.collision == -50 and over.speed_weight == 10.0
    cfg = merge(EnvConfig(), {"reward": {"preset": "paper"}})
    assert cfg.reward.preset == "paper" and cfg.reward.time == -1.0
    again = merge(cfg, {"reward": {"red_light": -20}})  # later overrides keep the preset's other weights
    assert again.reward.time == -1.0 and again.reward.red_light == -20
    with pytest.raises(ConfigError, match="reward.preset"):
        merge(EnvConfig(), {"reward": {"preset": "nope"}})
    with pytest.raises(ConfigError, match="reward.collision"):
        merge(EnvConfig(), {"reward": {"collision": float("nan")}})
    with pytest.raises(ConfigError, match="decision_s"):
        merge(EnvConfig(), {"decision_s": 0.25})  # not a multiple of the 0.1 s step


def test_paper_preset_gives_the_paper_per_step_terms(make_env):
    env = make_env("intersection5", vehicles=0, control="speed", decision_s=0.1, reward={"preset": "paper"}, **SHORT)
    env.reset(seed=2)
    for _ in range(30):
        _, _, _, _, info = env.step(S_ACCEL)
    t = info["reward_terms"]
    assert t["time"] == pytest.approx(-0.1) and t["speed"] == pytest.approx(min(info["speed"], 10.0), rel=1e-9)


def test_default_weights_make_waiting_for_green_and_not_crashing_pay():
    """The README's arithmetic, on the shipped scenario sizes (route lengths measured from the nets)."""
    w = RewardConfig()
    longest_red_s = 95 - 14  # intersection5: the ego's approach is green 14 s of a 95 s cycle
    progress_after_stop_line = 75.0  # metres of route from intersection5's stop line to the goal (~73 m)
    assert -w.red_light > progress_after_stop_line * w.speed_weight - w.time * longest_red_s
    longest_episode_s, longest_route_m = 150.0, 200.0
    assert -w.collision > longest_route_m * w.speed_weight - w.time * longest_episode_s
    assert -w.time * longest_episode_s > -w.collision / 3  # standing through an episode is not free


def test_lateral_resolution_follows_control():
    assert merge(EnvConfig(), {"control": "speed"}).lateral_resolution == 0.0
    assert merge(EnvConfig(), {"control": "full"}).lateral_resolution == 0.8
    assert merge(EnvConfig(), {"control": "speed", "sim": {"lateral_resolution": 0.4}}).lateral_resolution == 0.4


# --------------------------------------------------------------------------------------
# reference drivers
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize("policy", ["rule", "always_accelerate"])
def test_rule_driver_stops_at_a_red(make_env, policy):
    from evaluation.policies import load_policy

    env = make_env("intersection5", vehicles=0, control="speed",
                   sim={"episode_length_s": 25.0, "warmup_s": 1.0, "random_signal_offset": False})
    obs, _ = env.reset(seed=4)
    tl = env.bridge.libsumo.trafficlight
    tl.setPhase("C", 3)
    tl.setPhaseDuration("C", 60.0)  # red for the ego all episode
    pol = load_policy(policy, control="speed")
    pol.reset(4)
    if hasattr(pol, "attach"):
        pol.attach(env)
    stop_s = stop_line_s(env)
    while True:
        obs, r, term, trunc, info = env.step(int(pol.act(obs)[0]))
        if term or trunc:
            break
    _, s, _ = env.route.project(env.ego.pose[:2])
    front = s + env.cfg.ego.length_m / 2
    if policy == "rule":
        assert trunc and info["episode_stats"]["red_lights"] == 0
        assert env.ego.speed < 0.1 and stop_s - 6.0 < front <= stop_s  # waiting at the line
    else:
        assert info["episode_stats"]["red_lights"] == 1  # the test can tell the difference


def test_idle_term_costs_standing_on_a_free_road_not_waiting_at_a_red(make_env):
    from evaluation.policies import load_policy

    env = make_env("intersection5", vehicles=0, control="speed", reward={"idle": -5.0},
                   sim={"episode_length_s": 40.0, "warmup_s": 1.0, "random_signal_offset": False})
    obs, _ = env.reset(seed=4)
    tl = env.bridge.libsumo.trafficlight
    tl.setPhase("C", 3)
    tl.setPhaseDuration("C", 60.0)  # red for the ego all episode
    stop_s = stop_line_s(env)
    brake = int(np.argmin(env.actions[:, 0]))
    idle = []
    for _ in range(40):          # 4 s of braking: the ego comes to a stand far before the red line
        obs, r, term, trunc, info = env.step(brake)
        idle.append((info["speed"], info["reward_terms"]["idle"]))
    _, s, _ = env.route.project(env.ego.pose[:2])
    assert stop_s - (s + env.cfg.ego.length_m / 2) > 20.0
    standing = [t for v, t in idle if v < env.cfg.reward.idle_speed]
    assert len(standing) >= 5 and all(t == pytest.approx(-5.0 * env.dt) for t in standing)
    assert all(t == 0.0 for v, t in idle if v >= env.cfg.reward.idle_speed)
    pol = load_policy("rule", control="speed")   # now drive up to the red line and wait there
    pol.attach(env)
    at_line = []
    while True:
        obs, r, term, trunc, info = env.step(int(pol.act(obs)[0]))
        _, s, _ = env.route.project(env.ego.pose[:2])
        if info["speed"] < 0.1 and stop_s - (s + env.cfg.ego.length_m / 2) < 6.0:
            at_line.append(info["reward_terms"]["idle"])
        if term or trunc:
            break
    # waiting at the red line is free (the step it comes to a stand the judge may still see room to creep)
    assert info["episode_stats"]["red_lights"] == 0 and len(at_line) >= 20 and all(t == 0.0 for t in at_line[1:])


@pytest.mark.parametrize("field,value", [("idle", 1.0), ("idle_speed", 0.0)])
def test_idle_term_fields_are_checked(field, value):
    with pytest.raises(ConfigError, match=field):
        from_dict(EnvConfig, {"reward": {field: value}}, "env")


def test_rule_driver_follows_a_stopped_car_without_hitting_it(make_env):
    from evaluation.policies import load_policy

    env = make_env("intersection5", vehicles=0, control="speed", **SHORT)
    obs, _ = env.reset(seed=8)
    park_vehicle(env, "parked", ahead_of_ego(env, 25.0), env.ego.yaw)
    pol = load_policy("rule", control="speed")
    pol.attach(env)
    moved = 0.0
    while True:
        obs, r, term, trunc, info = env.step(int(pol.act(obs)[0]))
        moved = max(moved, info["speed"])
        if term or trunc:
            break
    assert trunc and not info["events"]["collision"] and moved > 2.0


def test_autopilot_drives_the_ego_along_the_route(make_env):
    from evaluation.policies import load_policy

    env = make_env("intersection5", vehicles=0, control="speed",
                   sim={"episode_length_s": 60.0, "warmup_s": 1.0, "random_signal_offset": False})
    obs, _ = env.reset(seed=6)
    pol = load_policy("autopilot", control="speed")
    with pytest.raises(RuntimeError, match="attach"):
        pol.act(obs)
    pol.attach(env)
    x0 = env.ego.pose.copy()
    speeds = []
    while True:
        obs, r, term, trunc, info = env.step(int(pol.act(obs)[0]))
        speeds.append(info["speed"])
        if term or trunc:
            break
    assert np.linalg.norm(env.ego.pose[:2] - x0[:2]) > 50.0
    assert info["events"]["goal_reached"] and info["episode_stats"]["red_lights"] == 0
    assert max(speeds) <= env.cfg.reward.target_speed + 0.5  # SUMO drives it up to the reward's target speed


def test_evaluate_seed_base_changes_episodes_and_stays_deterministic(tmp_path):
    from evaluation.episodes import evaluate
    from sumo_bev.csvio import read_csv

    kw = dict(vehicles=[10], runs=1, episodes=2, aggressive=0.5, control="speed",
              env={"sim": {"episode_length_s": 8.0, "warmup_s": 3.0}}, progress=False)
    evaluate(["random", "rule"], tmp_path / "a", seed_base=2**30, **kw)
    evaluate(["random", "rule"], tmp_path / "b", seed_base=2**30 + 777, **kw)
    evaluate(["random", "rule"], tmp_path / "c", seed_base=2**30 + 777, **kw)
    a, b, c = (read_csv(tmp_path / x / "episodes.csv") for x in "abc")
    assert {r["seed"] for r in a} == {str(2**30), str(2**30 + 1)}
    assert {r["seed"] for r in b} == {str(2**30 + 777), str(2**30 + 778)}
    assert b == c
    assert [r["reward"] for r in a] != [r["reward"] for r in b]
    assert "1073742601 + run * 100000 + episode" in (tmp_path / "b" / "tables.md").read_text()
    with pytest.raises(ValueError, match="seed-base"):
        evaluate(["random"], tmp_path / "d", seed_base=-1, **kw)


# --------------------------------------------------------------------------------------
# shipped agents (models/)
# --------------------------------------------------------------------------------------

MODELS = Path(__file__).resolve().parents[1] / "models"


def _shipped():
    return sorted(MODELS.glob("*/*/seed*/policy.pt"))


def test_shipped_models_are_there_and_small():
    pols = _shipped()
    found = {(p.parents[2].name, p.parents[1].name) for p in pols}
    assert {("intersection5", "ours"), ("intersection5", "dqn_rec"), ("roundabout", "ours"), ("roundabout", "dqn_rec"),
            ("roundabout", "sac_ae_continuous"), ("roundabout", "curl_continuous")} <= found
    total = sum(f.stat().st_size for f in MODELS.rglob("*") if f.is_file())
    assert total <= 40 * 2**20, f"models/ holds {total / 2**20:.1f} MB"
    for p in pols:
        assert (p.parent / "config.yaml").is_file()


def test_shipped_models_load_and_act(monkeypatch, tmp_path):
    from evaluation.policies import load_policy
    from training.policy_file import read_policy_file

    monkeypatch.chdir(tmp_path)  # the encoder path is found relative to the policy file, not the working directory
    env = None
    try:
        import sumo_bev

        env = sumo_bev.make("intersection5", vehicles=10, aggressive=0.5, control="speed", **SHORT)
        obs, _ = env.reset(seed=2**30)
        for p in _shipped():
            if read_policy_file(p)["control"] == "accel":  # the continuous SAC-AE and CURL: one float command
                pol = load_policy(p, control="accel")
                a = pol.act(np.stack([obs, obs]))
                assert a.shape == (2, 1) and a.dtype == np.float32 and np.all(np.abs(a) <= 1)
                assert np.allclose(a[0], a[1], atol=1e-5)  # the same frame twice (rows of a batch may round apart)
                assert pol.method in ("sac_ae_continuous", "curl_continuous") and pol.rep.state_dim == obs.size  # pixels
                continue
            pol = load_policy(p, control="speed")
            a = pol.act(np.stack([obs, obs]))
            assert a.shape == (2,) and a.dtype == np.int64 and 0 <= a.min() and a.max() < 3 and a[0] == a[1]
            readings = len((pol.meta["config"] or {}).get("affordances") or ("free", "trail", "stop"))
            assert pol.rep.state_dim == {"ours": 21, "dqn_rec": 20, "ours_aff": 22 + readings}[pol.method]
            obs, *_ = env.step(int(a[0]))
    finally:
        if env is not None:
            env.close()


def test_evaluate_seeds_as_runs_puts_one_seed_on_each_run(tmp_path):
    from evaluation.episodes import evaluate
    from sumo_bev.csvio import read_csv

    kw = dict(vehicles=[0], episodes=1, aggressive=0.0, control="speed",
              env={"sim": {"episode_length_s": 4.0, "warmup_s": 1.0}}, progress=False)
    res = evaluate(["random", "always_accelerate", "always_brake"], tmp_path / "s", labels=["m", "m", "always_brake"],
                   runs=1, seeds_as_runs=True, **kw)
    rows = read_csv(tmp_path / "s" / "results.csv")
    assert sorted((r["method"], r["run"]) for r in rows) == [("always_brake", "0"), ("always_brake", "1"), ("m", "0"), ("m", "1")]
    eps = {(r["method"], r["run"]): r for r in read_csv(tmp_path / "s" / "episodes.csv")}
    # run 1 of 'm' is always_accelerate (the second member): it drives further than run 0's random policy
    assert float(eps[("m", "1")]["progress_m"]) > float(eps[("m", "0")]["progress_m"])
    assert res["summary"][0]["runs"] == 2
    assert "run i = the agent of training seed i" in (tmp_path / "s" / "tables.md").read_text()
    with pytest.raises(ValueError, match="same number of seeds"):
        evaluate(["random", "always_accelerate", "always_brake", "random", "always_coast"], tmp_path / "t",
                 labels=["m", "m", "b", "b", "b"], runs=1, seeds_as_runs=True, **kw)


def test_demo_records_the_rule_driver(tmp_path):
    from sumo_bev.demo import main as demo_main

    assert demo_main(["--scenario", "intersection5", "--vehicles", "5", "--steps", "6", "--out", str(tmp_path)]) == 0
    for f in ("episode.gif", "channels.png", "episode.csv", "config.yaml"):
        assert (tmp_path / f).stat().st_size > 0, f
    import csv

    rows = list(csv.DictReader((tmp_path / "episode.csv").open()))
    assert len(rows) == 6 and all(r["driver"] for r in rows) and float(rows[-1]["time_s"]) == pytest.approx(3.0)
