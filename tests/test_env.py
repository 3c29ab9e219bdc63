"""The gymnasium environment: spaces, registration, env_checker, determinism, reward terms,
episode endings and resets, one simulation per process, AsyncVectorEnv."""
from __future__ import annotations

import functools
import hashlib
import math
import subprocess
import sys
import warnings

import gymnasium as gym
from gymnasium.utils.env_checker import check_env
import numpy as np
import pytest

import sumo_bev
from conftest import ACCEL, BRAKE, COAST, RIGHT, S_COAST, ahead_of_ego, park_vehicle
from sumo_bev.bridge import SimulationError
from sumo_bev.config import ConfigError

pytestmark = pytest.mark.usefixtures("one_simulation")

TERMS = {"collision", "speed", "off_route", "steer", "lateral_accel", "red_light", "time", "off_road", "goal", "headway", "idle"}
IDS = {"sumo_bev/Roundabout-v0": "roundabout", "sumo_bev/Intersection5-v0": "intersection5",
       "sumo_bev/Intersection4-v0": "intersection4"}


def test_spaces(make_env):
    full = make_env("intersection5", bev={"height": 128, "width": 128})
    assert full.action_space == gym.spaces.Discrete(9)
    assert full.observation_space.shape == (11, 128, 128) and full.observation_space.dtype == np.uint8
    full.close()
    speed = make_env("intersection5", control="speed")
    assert speed.action_space == gym.spaces.Discrete(3)
    assert speed.observation_space.shape == (11, 64, 64)


@pytest.mark.timeout(120)
@pytest.mark.parametrize("env_id", sorted(IDS))
def test_registered_ids_make_working_envs(env_id):
    assert env_id in gym.registry
    env = gym.make(env_id, vehicles=5, aggressive=0.2, sim={"warmup_s": 2.0})
    try:
        assert env.unwrapped.scenario.name == IDS[env_id]
        obs, info = env.reset(seed=0)
        assert env.observation_space.contains(obs)
        for a in (BRAKE, COAST, ACCEL):
            obs, r, term, trunc, info = env.step(a)
            assert env.observation_space.contains(obs) and isinstance(r, float)
        assert 0 < info["vehicles"] <= 5
    finally:
        env.close()


@pytest.mark.timeout(180)
@pytest.mark.parametrize("control", ["full", "speed"])
def test_gymnasium_env_checker_passes(control):
    env = gym.make("sumo_bev/Intersection5-v0", vehicles=10, control=control, sim={"warmup_s": 2.0})
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # the checker reports problems as warnings too
            # render check off: it makes a second env from the spec while this one is open,
            # which one-simulation-per-process libsumo refuses (see the rgb_array test below)
            check_env(env.unwrapped, skip_render_check=True)
    finally:
        env.close()


@pytest.mark.timeout(120)
def test_render_rgb_array():
    from gymnasium.utils.passive_env_checker import env_render_passive_checker

    env = gym.make("sumo_bev/Intersection4-v0", vehicles=5, render_mode="rgb_array", sim={"warmup_s": 1.0})
    try:
        with pytest.raises(RuntimeError, match="reset"):
            env.unwrapped.render()
        env.reset(seed=1)
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            env_render_passive_checker(env.unwrapped)
        frame = env.render()
        assert frame.shape == (384, 384, 3) and frame.dtype == np.uint8 and frame.any()
    finally:
        env.close()
    plain = sumo_bev.make("intersection4", vehicles=0, sim={"warmup_s": 0.0})
    try:
        plain.reset(seed=0)
        assert plain.render() is None
    finally:
        plain.close()
    with pytest.raises(ValueError, match="render_mode"):
        sumo_bev.make("intersection4", render_mode="human")


# ---- determinism -----------------------------------------------------------------------------

ACTIONS = [int(a) for a in np.random.default_rng(0).integers(0, 9, 30)]


def _rollout(env, seed):
    obs, info = env.reset(seed=seed)
    frames, rewards, poses = [obs], [], [info["ego_pose"]]
    for a in ACTIONS:
        obs, r, term, trunc, info = env.step(a)
        frames.append(obs)
        rewards.append(r)
        poses.append(info["ego_pose"])
        if term or trunc:
            break
    return np.array(frames), np.array(rewards), np.array(poses)


def _digest(frames, rewards):
    return hashlib.sha1(frames.tobytes() + rewards.tobytes()).hexdigest()


@pytest.mark.timeout(120)
def test_same_seed_same_episode_different_seed_different(make_env):
    env = make_env("intersection5", vehicles=20, aggressive=0.3, sim={"warmup_s": 5.0})
    a = _rollout(env, 7)
    b = _rollout(env, 7)
    c = _rollout(env, 8)
    assert len(a[0]) == 31  # 30 steps, no early end
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1]) and np.array_equal(a[2], b[2])
    assert a[0][:, 4].any()  # there are vehicles in view: the traffic is part of what is compared
    n = min(len(a[0]), len(c[0]))
    assert not np.array_equal(a[0][:n], c[0][:n])
    # a fresh env with the same constructor seed repeats it (seed used on the first reset)
    env.close()
    env2 = make_env("intersection5", vehicles=20, aggressive=0.3, sim={"warmup_s": 5.0}, seed=7)
    obs, info = env2.reset()
    assert info["episode_seed"] == 7 and np.array_equal(obs, a[0][0])


@pytest.mark.timeout(120)
def test_same_seed_same_episode_in_another_process(make_env):
    env = make_env("intersection5", vehicles=20, aggressive=0.3, sim={"warmup_s": 5.0})
    here = _digest(*_rollout(env, 7)[:2])
    env.close()
    code = f"""
import hashlib, numpy as np, sumo_bev
env = sumo_bev.make("intersection5", vehicles=20, aggressive=0.3, decision_s=0.1, sim={{"warmup_s": 5.0}})
obs, info = env.reset(seed=7)
frames, rewards = [obs], []
for a in {ACTIONS!r}:
    obs, r, term, trunc, info = env.step(a)
    frames.append(obs); rewards.append(r)
    if term or trunc:
        break
env.close()
print(hashlib.sha1(np.array(frames).tobytes() + np.array(rewards).tobytes()).hexdigest())
"""
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == here


@pytest.mark.timeout(60)
def test_unseeded_resets_differ(make_env):
    env = make_env("intersection5", vehicles=10, sim={"warmup_s": 3.0})
    seeds = {env.reset()[1]["episode_seed"] for _ in range(3)}
    assert len(seeds) == 3


# ---- rewards ---------------------------------------------------------------------------------

@pytest.mark.timeout(120)
def test_reward_is_the_sum_of_its_terms(make_env):
    env = make_env("intersection5", vehicles=30, aggressive=0.3, seed=4, sim={"warmup_s": 10.0})
    rng = np.random.default_rng(1)
    obs, info = env.reset()
    assert info["reward_terms"] == {} and info["events"] == {}
    seen_nonzero = set()
    for _ in range(150):
        obs, r, term, trunc, info = env.step(int(rng.integers(9)))
        terms = info["reward_terms"]
        assert set(terms) == TERMS
        assert math.isclose(r, sum(terms.values()), rel_tol=1e-12, abs_tol=1e-12)
        w, dt = env.cfg.reward, env.dt  # rates times the step's seconds (one SUMO step per env step here)
        assert terms["time"] == pytest.approx(w.time * dt)
        assert terms["steer"] == pytest.approx(w.steer * info["steer"] ** 2 * dt)
        assert terms["lateral_accel"] == pytest.approx(w.lateral_accel * abs(info["lateral_accel"]) * dt)
        assert terms["off_route"] == pytest.approx(w.off_route * dt if info["events"]["off_route"] else 0.0)
        assert info["events"]["off_route"] == (info["events"]["route_distance"] > w.off_route_distance)
        seen_nonzero |= {k for k, v in terms.items() if v != 0.0}
        if term or trunc:
            env.reset()
    assert {"speed", "steer", "time", "lateral_accel"} <= seen_nonzero


@pytest.mark.timeout(60)
@pytest.mark.parametrize("v0,want", [(5.0, 5.0), (9.9, 9.9), (12.0, 0.0), (18.0, 0.0)])
def test_speed_term_is_capped_at_the_target_speed(make_env, v0, want):
    """Paper preset, one 0.1 s step: speed term = min(v, 10); above 10 m/s the overspeed penalty (-10) is added."""
    env = make_env("intersection5", seed=2, sim={"warmup_s": 0.0}, ego={"initial_speed": v0}, reward={"preset": "paper"})
    env.reset()
    _, r, _, _, info = env.step(COAST)
    v = info["speed"]
    assert v == pytest.approx(v0 - 0.1 * 0.1)  # coasting: 0.1 m/s^2
    expect = min(v, 10.0) + (-10.0 if v > 10.0 else 0.0)
    assert info["reward_terms"]["speed"] == pytest.approx(expect)
    assert info["reward_terms"]["speed"] == pytest.approx(want, abs=0.011)


@pytest.mark.timeout(60)
def test_reward_weights_are_configuration(make_env):
    env = make_env("intersection5", seed=2, sim={"warmup_s": 0.0}, ego={"initial_speed": 8.0},
                   reward={"speed_weight": 2.0, "target_speed": 6.0, "overspeed": -3.0, "time": -0.5, "steer": -2.0})
    env.reset()
    _, r, _, _, info = env.step(5)  # coast, steer left 0.15
    t = info["reward_terms"]
    assert t["speed"] == pytest.approx((2.0 * 6.0 - 3.0) * 0.1)  # per metre / per second, times the 0.1 s step
    assert t["time"] == pytest.approx(-0.05) and t["steer"] == pytest.approx(-2.0 * 0.15 ** 2 * 0.1)
    assert r == pytest.approx(sum(t.values()))


# ---- endings and resets ----------------------------------------------------------------------

@pytest.mark.timeout(120)
def test_reset_works_after_every_kind_of_ending(make_env):
    env = make_env("intersection5", control="full", seed=0, sim={"warmup_s": 0.0, "episode_length_s": 3.0},
                   ego={"initial_speed": 6.0})
    ends = {}
    # 1. time limit: truncated after exactly episode_length_s
    env.reset(seed=1)
    for k in range(100):
        _, _, term, trunc, info = env.step(BRAKE)
        if term or trunc:
            break
    assert trunc and not term and k + 1 == 30 and info["time_s"] == pytest.approx(3.0)
    ends["truncation"] = True
    # 2. collision
    env.reset(seed=2)
    park_vehicle(env, "wall", ahead_of_ego(env, 9.0), env.ego.yaw)
    for _ in range(100):
        _, _, term, trunc, info = env.step(ACCEL)
        if term or trunc:
            break
    assert term and info["events"]["collision"]
    ends["collision"] = True
    # 3. off-road
    env.reset(seed=3)
    for _ in range(100):
        _, _, term, trunc, info = env.step(RIGHT)
        if term or trunc:
            break
    assert term and info["events"]["off_road"]
    ends["off_road"] = True
    with pytest.raises(RuntimeError, match="reset"):
        env.step(COAST)
    # 4. goal, with the tracker steering and no time limit to speak of
    env.close()
    env = make_env("intersection5", control="speed", seed=0, sim={"warmup_s": 0.0}, ego={"initial_speed": 13.0})
    env.reset(seed=4)
    for _ in range(300):
        _, _, term, trunc, info = env.step(S_COAST)
        if term or trunc:
            break
    assert term and info["events"]["goal_reached"]
    # after each ending a reset gives a fresh, working episode
    for seed in (5, 6):
        obs, info = env.reset(seed=seed)
        assert info["step"] == 0 and info["episode_stats"] == {"red_lights": 0, "yellow_lights": 0, "collisions": 0}
        assert env.observation_space.contains(obs)
        _, _, term, trunc, info = env.step(S_COAST)
        assert not (term or trunc) and info["step"] == 1
    assert len(ends) == 3


@pytest.mark.timeout(120)
def test_close_twice_and_reopen():
    env = sumo_bev.make("intersection4", vehicles=3, sim={"warmup_s": 1.0})
    env.close()  # never reset
    env.close()
    env = sumo_bev.make("intersection4", vehicles=3, sim={"warmup_s": 1.0})
    env.reset(seed=0)
    env.step(COAST)
    env.close()
    env.close()
    with pytest.raises(RuntimeError, match=r"step\(\) called after close\(\): call reset\(\)"):
        env.step(COAST)
    # the process's libsumo is free again: another env opens, and a closed one can be reset again
    other = sumo_bev.make("roundabout", vehicles=3, sim={"warmup_s": 1.0})
    try:
        other.reset(seed=0)
        other.step(COAST)
    finally:
        other.close()
    env.reset(seed=1)
    env.step(COAST)
    env.close()


@pytest.mark.timeout(60)
def test_second_open_env_in_one_process_is_refused():
    first = sumo_bev.make("intersection4", vehicles=3, sim={"warmup_s": 1.0})
    second = sumo_bev.make("intersection5", vehicles=3, sim={"warmup_s": 1.0})
    try:
        first.reset(seed=0)
        with pytest.raises(SimulationError, match="one simulation per process"):
            second.reset(seed=0)
        # the first one still owns libsumo and works
        _, _, term, trunc, info = first.step(COAST)
        assert first.scenario.name == "intersection4" and info["vehicles"] <= 3
        assert first.bridge.libsumo.simulation.getNetBoundary()[1][0] == pytest.approx(250.0)
    finally:
        second.close()
        first.close()


@pytest.mark.timeout(60)
def test_start_must_not_be_doomed_by_traffic_from_behind(make_env):
    """Regression: the ego enters at standstill; when only the vehicles within the insertion
    clearance were removed, a car 11-14 m behind in the same lane at 13-14 m/s could not stop
    and rear-ended it within the first second, whatever the agent did (intersection4, 50
    vehicles, seeds 8 and 17 of 0..19). reset() now also removes the vehicles behind that
    cannot stop (SumoBridge.remove_unstoppable_behind)."""
    env = make_env("intersection4", vehicles=50, aggressive=0.0)
    doomed = []
    for seed in range(20):
        env.reset(seed=seed)
        for k in range(20):  # 2 s of full braking (the ego stands still)
            _, _, term, trunc, info = env.step(BRAKE)
            if term or trunc:
                if info["events"]["collision"]:
                    doomed.append((seed, k, info["events"]["collided_with"]))
                break
    assert doomed == [], f"episodes that start in an unavoidable collision: {doomed}"


# ---- vector env --------------------------------------------------------------------------------

@pytest.mark.timeout(240)
def test_async_vector_env_two_processes():
    fns = [functools.partial(sumo_bev.make, "intersection5", vehicles=5, aggressive=0.0, decision_s=0.1,
                             sim={"warmup_s": 1.0, "episode_length_s": 1.0}) for _ in range(2)]
    venv = gym.vector.AsyncVectorEnv(fns, context="spawn")
    try:
        obs, info = venv.reset(seed=[0, 1])
        assert obs.shape == (2, 11, 64, 64) and obs.dtype == np.uint8
        assert list(info["episode_seed"]) == [0, 1]
        assert not np.array_equal(obs[0], obs[1])  # two simulations, not one shared
        truncs = 0
        for k in range(14):
            obs, r, term, trunc, info = venv.step(np.array([BRAKE, COAST]))
            assert obs.shape == (2, 11, 64, 64) and r.shape == (2,)
            truncs += int(trunc.sum())
        assert truncs == 2  # both hit the 1 s limit at step 10, then were reset automatically
    finally:
        venv.close()
    venv.close()


@pytest.mark.timeout(120)
def test_vehicles_mix_draws_the_count_from_the_episode_seed(make_env):
    env = make_env("intersection5", vehicles=0, traffic={"vehicles_mix": [0, 7]}, sim={"warmup_s": 2.0})
    drawn = {}
    for seed in range(12):
        _, info = env.reset(seed=seed)
        drawn[seed] = env.episode_vehicles
        assert info["episode_vehicles"] == env.episode_vehicles
    assert set(drawn.values()) == {0, 7}
    assert all(env.reset(seed=s)[1]["episode_vehicles"] == v for s, v in list(drawn.items())[:4])  # deterministic
    env.reset(seed=0, options={"vehicles": 3})
    assert env.episode_vehicles == 3  # an explicit count wins
    env.set_traffic(vehicles_mix=[])
    env.reset(seed=1)
    assert env.episode_vehicles == 0
    with pytest.raises(ConfigError, match="vehicles_mix"):
        make_env("intersection5", traffic={"vehicles_mix": [-1]})
