"""Background traffic in real SUMO: the vehicle count holds at the target, the aggressive
share holds, per-episode traffic options work, and the red-light monitor sees aggressive
drivers (and only them) crossing on red."""
from __future__ import annotations

import collections

import pytest

from conftest import BRAKE, steps_across_episodes
from sumo_bev.traffic import AGGRESSIVE, NORMAL

pytestmark = pytest.mark.usefixtures("one_simulation")


def _live_types(env):
    v = env.bridge.libsumo.vehicle
    return collections.Counter(v.getTypeID(i) for i in env.other_ids)


@pytest.mark.timeout(180)
@pytest.mark.parametrize("scen,target,tol", [
    ("intersection5", 50, 5),   # +-10 %
    ("intersection5", 10, 2),   # two may leave in one step: +-2 vehicles
    ("roundabout", 100, 10),    # +-10 %: the two-lane roundabout must not jam at 100
])
def test_vehicle_count_holds_near_target(make_env, scen, target, tol):
    """For 60 s of simulated time after reset (ego braking at its start): running + pending
    stays within target - tol .. target on every step, never above, and the running count
    within the same band (nothing piles up waiting to enter). Tolerances: +-10 % of the
    target, but at least 2 vehicles (two can leave the network in the same 0.1 s step)."""
    env = make_env(scen, vehicles=target, aggressive=0.2, seed=3, sim={"warmup_s": 20.0, "episode_length_s": 70.0})
    _, info = env.reset(seed=3)
    assert target - tol <= info["vehicles"] <= target
    live, running = [], []
    for *_, info, resets in steps_across_episodes(env, BRAKE, 600, seed=3):
        live.append(env.traffic.count(env._ids))
        running.append(len(env.other_ids))
        assert info["vehicles"] == running[-1]
    assert resets <= 1  # an ego hit at its start would restart the episode (see test_env), not more
    assert min(live) >= target - tol and max(live) <= target, (min(live), max(live))
    assert min(running) >= target - tol and max(running) <= target, (min(running), max(running))
    assert sum(running) / len(running) >= target - 0.05 * target - 0.5  # on average almost exact
    # vehicles really come and go (the count is held by top-up, not by a frozen network)
    assert env.traffic.n_added > target + 5


@pytest.mark.timeout(120)
def test_aggressive_share_is_held(make_env):
    env = make_env("intersection5", vehicles=40, aggressive=0.25, seed=5, sim={"warmup_s": 20.0})
    env.reset(seed=5)
    want = round(0.25 * 40)
    for k, (*_, resets) in enumerate(steps_across_episodes(env, BRAKE, 300, seed=5)):
        assert resets <= 1
        if k % 30 == 0:
            types = _live_types(env)
            assert set(types) <= {AGGRESSIVE, NORMAL}
            assert want - 2 <= types[AGGRESSIVE] <= want, types
            assert types[NORMAL] >= 40 - want - 3


@pytest.mark.timeout(120)
def test_reset_options_change_traffic_for_one_episode(make_env):
    env = make_env("intersection5", vehicles=30, aggressive=0.5, seed=1, sim={"warmup_s": 5.0})
    _, info = env.reset(options={"vehicles": 8, "aggressive": 0.0})
    assert info["vehicles"] <= 8 and env.traffic.count(env._ids) == 8
    for _ in range(20):
        env.step(BRAKE)
    assert env.traffic.count(env._ids) >= 6
    assert _live_types(env)[AGGRESSIVE] == 0
    # the next reset without options is back to the configured traffic
    _, info = env.reset(seed=2)
    assert env.traffic.count(env._ids) == 30
    env.step(BRAKE)
    assert 13 <= _live_types(env)[AGGRESSIVE] <= 15


@pytest.mark.timeout(240)
@pytest.mark.parametrize("scen", ["intersection5", "intersection4"])
def test_aggressive_drivers_cross_on_red_and_ordinary_ones_never(make_env, scen):
    """120 s of simulated traffic at a signal, 40 vehicles, half the drivers aggressive.

    Aggressive drivers are expected to cross on red many times (7 to 16 crossings in each
    120 s run tried, seeds 11-13, 20, 30 on intersection5); 3 are required. Ordinary drivers
    must never. If an episode ends early (e.g. someone hits the waiting ego), the run goes
    on in a new episode.
    """
    env = make_env(scen, vehicles=40, aggressive=0.5, seed=11, traffic={"monitor_red": True},
                   sim={"warmup_s": 10.0, "episode_length_s": 200.0})
    crossings = []
    steps, episodes = 0, 0
    v = env.bridge.libsumo.vehicle
    while steps < 1200:
        env.reset(seed=11 + episodes)
        episodes += 1
        seen = 0
        while steps < 1200:
            _, _, term, trunc, info = env.step(BRAKE)
            steps += 1
            assert info["speed"] == 0.0  # the ego waits at its start, out of the junction
            new = env.traffic.red_crossings[seen:]
            seen = len(env.traffic.red_crossings)
            for vid, typ, t in new:  # the label is the vehicle's real type in SUMO
                assert v.getTypeID(vid) == typ
                assert t == pytest.approx(env.bridge.time())
            crossings += new
            if term or trunc:
                break
    by_type = collections.Counter(typ for _, typ, _ in crossings)
    assert by_type[NORMAL] == 0, [c for c in crossings if c[1] == NORMAL]
    assert by_type[AGGRESSIVE] >= 3, by_type
    assert episodes <= 3
    print(f"{scen}: red crossings {dict(by_type)} in {episodes} episode(s)")


@pytest.mark.timeout(60)
def test_red_monitor_no_crossings_without_aggressive_drivers(make_env):
    env = make_env("intersection4", vehicles=40, aggressive=0.0, seed=4, traffic={"monitor_red": True},
                   sim={"warmup_s": 10.0, "episode_length_s": 100.0})
    env.reset()
    ends = 0
    for _ in range(900):
        _, _, term, trunc, _ = env.step(BRAKE)
        if term or trunc:
            assert not env.traffic.red_crossings
            env.reset()
            ends += 1
    assert not env.traffic.red_crossings
    assert ends <= 2


@pytest.mark.timeout(60)
def test_red_monitor_judges_a_crossing_by_the_state_before_that_step(make_env):
    """monitor_red(running, tls_states, t) is called after each step with the signal states
    as of the previous step (the env passes the states observed before the step); those
    states, not older ones, decide whether a move into the junction in that step was on red.

    A probe vehicle drives through a signal held green in SUMO (same seed, same run each
    time); the monitor is fed state strings chosen here: red only on the call that sees the
    probe enter the junction must record it; red only on the call before must not.
    """
    env = make_env("intersection5", vehicles=0, sim={"warmup_s": 0.0})

    def run(red_call):
        env.reset(seed=0)
        t = env.bridge.libsumo
        n = len(t.trafficlight.getRedYellowGreenState("C"))
        t.trafficlight.setRedYellowGreenState("C", "G" * n)
        t.route.add("probe_route", ["a1_in", "a3_out"])
        t.vehicle.add("probe", "probe_route", typeID=NORMAL, depart="now", departLane="0", departPos="150",
                      departSpeed="10")
        env.traffic.red_crossings.clear()
        prev = None
        for k in range(300):
            env.step(BRAKE)
            ids = env.bridge.vehicle_ids()
            lane = t.vehicle.getLaneID("probe") if "probe" in ids else ""
            env.traffic.monitor_red(ids, {"C": ("r" if k == red_call else "G") * n}, env.bridge.time())
            if lane.startswith(":") and prev and not prev.startswith(":"):
                return k, [c[0] for c in env.traffic.red_crossings]
            prev = lane
        pytest.fail("the probe never entered the junction")

    k_enter, none = run(red_call=-1)
    assert none == [] and k_enter > 5
    assert run(red_call=k_enter) == (k_enter, ["probe"])
    assert run(red_call=k_enter - 1) == (k_enter, [])
