"""Outcome causes (sumo_bev.outcomes) on constructed situations in real SUMO: each crash kind, each
timeout kind and the red-light passes by phase, with vehicles placed by libsumo on intersection5
(seed 3: the ego's route is a0_in -> a2_out, its stop line about 45 m ahead of the start)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from conftest import BRAKE, S_BRAKE, S_COAST, ahead_of_ego, lane_point, park_vehicle, stop_line_s
from sumo_bev.geometry import Polyline, front_from_centre, sumo_angle_from_yaw

pytestmark = [pytest.mark.usefixtures("one_simulation"), pytest.mark.timeout(60)]


def _env(make_env, speed=8.0, length_s=None, control="speed"):
    sim = {"warmup_s": 0.0}
    if length_s is not None:
        sim["episode_length_s"] = length_s
    env = make_env("intersection5", control=control, seed=3, sim=sim, ego={"initial_speed": speed})
    env.reset()
    assert env.route_edges == ["a0_in", "a2_out"]
    return env


def _signal(env, state_of):
    t = env.bridge.libsumo.trafficlight
    t.setRedYellowGreenState("C", state_of(len(t.getRedYellowGreenState("C"))))


def _run(env, action, state_of=None, max_steps=400, action_at=None):
    """Step until the episode ends (forcing the signal state each step); the last info."""
    for k in range(max_steps):
        if state_of is not None:
            _signal(env, state_of)
        _, _, term, trunc, info = env.step(action_at(env, k) if action_at else action)
        if term or trunc:
            assert "outcome_cause" in info
            return info
        assert "outcome_cause" not in info
    pytest.fail("the episode did not end")


def _point_before_stop_line(env, metres):
    """World point and yaw on the ego's route, `metres` before its first stop line."""
    return env.route.point_at(stop_line_s(env) - metres)


def green(n):
    return "G" * n


def red(n):
    return "r" * n


def only_ego_green(n):  # the ego's link (a0_in_0 -> a2_out, index 2) green, every other red
    return "".join("G" if i == 2 else "r" for i in range(n))


# ---- crashes --------------------------------------------------------------------------------

@pytest.mark.parametrize("state_of,cause", [(red, "crash_queue_red"), (green, "crash_rear_end")])
def test_rolling_into_a_standing_queue_is_at_a_red_light_only_when_its_head_faces_red(make_env, state_of, cause):
    """Two standing cars, the first 2 m before the stop line, the second 6 m behind it: the ego hits
    the second one. Red: a queue at a red light (followed through SUMO's leaders); green: a plain rear-end."""
    env = _env(make_env)
    head, yaw = _point_before_stop_line(env, 4.5)
    tail, _ = _point_before_stop_line(env, 4.5 + 4.5 + 6.0)
    park_vehicle(env, "head", head, yaw)
    park_vehicle(env, "tail", tail, yaw)
    info = _run(env, S_COAST, state_of)
    assert info["events"]["collided_with"] == ["tail"]
    assert info["outcome_cause"] == cause


def test_a_slower_car_ahead_not_at_a_light_is_a_rear_end(make_env):
    env = _env(make_env, speed=10.0)
    park_vehicle(env, "slow", ahead_of_ego(env, 15.0), env.ego.yaw)
    env.step(S_COAST)
    env.bridge.libsumo.vehicle.setSpeed("slow", 2.0)  # it drives on, slower than the ego
    info = _run(env, S_COAST, green)
    assert info["events"]["collided_with"] == ["slow"] and info["outcome_cause"] == "crash_rear_end"


def test_a_car_running_into_the_standing_ego_from_behind(make_env):
    env = _env(make_env, speed=0.0)
    c, s = math.cos(env.ego.yaw), math.sin(env.ego.yaw)
    park_vehicle(env, "behind", env.ego.pose[:2] - 15.0 * np.array([c, s]), env.ego.yaw)
    env.step(S_BRAKE)
    v = env.bridge.libsumo.vehicle
    v.setSpeedMode("behind", 0)  # ignore safe speeds: it rams the ego
    v.setSpeed("behind", 8.0)
    info = _run(env, S_BRAKE, green)
    assert info["events"]["collided_with"] == ["behind"] and info["outcome_cause"] == "crash_from_behind"


def test_a_car_beside_the_ego_overlapping_it_is_a_side_impact(make_env):
    env = _env(make_env, speed=0.0, control="full")
    left = np.array([-math.sin(env.ego.yaw), math.cos(env.ego.yaw)])
    park_vehicle(env, "beside", env.ego.pose[:2] + 1.3 * left, env.ego.yaw)
    info = _run(env, BRAKE, green)
    assert info["events"]["collided_with"] == ["beside"] and info["outcome_cause"] == "crash_side"


def _across_the_route(env, lane):
    """Point and yaw of internal lane `lane` where it crosses the ego's route."""
    pl = Polyline(env.nm.lanes[lane].shape)
    ss = np.linspace(0, pl.length, 400)
    d = [env.route.project(pl.point_at(s)[0])[0] for s in ss]
    k = int(np.argmin(d))
    assert d[k] < 0.5
    return pl.point_at(ss[k])


@pytest.mark.parametrize("type_id,state_of,cause", [
    ("bg_normal", green, "crash_crossing"),             # its link green: a crossing conflict
    ("bg_aggressive", only_ego_green, "crash_red_runner"),  # an aggressive driver on its red link
    ("bg_normal", only_ego_green, "crash_crossing"),    # a normal driver on red is clearing the junction
])
def test_an_angled_impact_in_the_junction(make_env, type_id, state_of, cause):
    """A car standing across the ego's path on :C_7_0 (a1_in -> a3_out, link 7)."""
    env = _env(make_env)
    centre, yaw = _across_the_route(env, ":C_7_0")
    park_vehicle(env, "crosser", centre, yaw, type_id=type_id)
    info = _run(env, S_COAST, state_of)
    assert info["events"]["collided_with"] == ["crosser"]
    assert env.bridge.libsumo.vehicle.getLaneID("crosser") == ":C_7_0"
    assert info["outcome_cause"] == cause
    assert info["episode_stats"]["red_lights"] == 0  # the ego's own link was green


# ---- timeouts -------------------------------------------------------------------------------

def test_standing_with_a_free_road_ahead(make_env):
    env = _env(make_env, speed=0.0, length_s=8.0)
    info = _run(env, S_BRAKE)
    assert info["outcome_cause"] == "timeout_free" and info["speed"] == 0.0


def test_standing_behind_a_car_is_waiting_in_a_queue(make_env):
    env = _env(make_env, speed=0.0, length_s=8.0)
    park_vehicle(env, "ahead", ahead_of_ego(env, 12.0), env.ego.yaw)
    info = _run(env, S_BRAKE)
    assert info["outcome_cause"] == "timeout_queue"


@pytest.mark.parametrize("state_of,cause", [(red, "timeout_red"), (green, "timeout_free")])
def test_standing_before_the_stop_line(make_env, state_of, cause):
    """The ego brakes to a stop about 14 m before its stop line and stands there."""
    env = _env(make_env, speed=8.0, length_s=16.0)
    line = stop_line_s(env)

    def act(e, k):
        return S_COAST if e.route.project(e.ego.pose[:2])[1] < line - 30.0 and e.ego.speed > 0 else S_BRAKE

    info = _run(env, None, state_of, action_at=act)
    front = env.route.project(env.ego.pose[:2])[1] + 2.25
    assert 2.0 < line - front < 20.0 and info["speed"] == 0.0 and env.standing_s() >= 5.0
    assert info["outcome_cause"] == cause


def test_moving_too_slowly(make_env):
    env = _env(make_env, speed=1.5, length_s=8.0)
    info = _run(env, S_COAST)
    assert info["speed"] > 0.5 and info["outcome_cause"] == "timeout_slow"


def test_success_and_off_road_causes(make_env):
    env = _env(make_env, speed=12.0)
    assert _run(env, S_COAST, green)["outcome_cause"] == "success"
    env.close()
    from conftest import RIGHT

    env2 = make_env("intersection5", seed=1, sim={"warmup_s": 0.0}, ego={"initial_speed": 10.0})
    env2.reset()
    info = _run(env2, RIGHT)
    assert info["events"]["off_road"] and info["outcome_cause"] == "off_road"


# ---- red-light passes by phase --------------------------------------------------------------

@pytest.mark.parametrize("colour,red_n,yellow_n", [("r", 1, 0), ("y", 0, 1), ("G", 0, 0)])
def test_stop_line_passes_are_counted_by_phase(make_env, colour, red_n, yellow_n):
    env = _env(make_env, speed=8.0)
    line = stop_line_s(env)
    yellow_steps = 0
    for _ in range(80):
        _signal(env, lambda n: colour * n)
        _, _, term, trunc, info = env.step(S_COAST)
        yellow_steps += bool(info["events"]["yellow_light_tls"])
        if env.route.project(env.ego.pose[:2])[1] > line + 8.0:
            break
    stats = info["episode_stats"]
    assert (stats["red_lights"], stats["yellow_lights"]) == (red_n, yellow_n)
    assert yellow_steps == yellow_n
    assert info["reward_terms"]["red_light"] == 0.0 or colour == "r"


def test_a_faster_car_cutting_in_ahead_is_a_side_impact_not_a_rear_end(make_env):
    """A car that appears overlapping the standing ego's front and drives off faster than the ego came
    in from the side; the same car standing still there is a rear-end."""
    for speed, cause in ((6.0, "crash_side"), (0.0, "crash_rear_end")):
        env = _env(make_env, speed=0.0, control="full")
        park_vehicle(env, "cutter", ahead_of_ego(env, 12.0), env.ego.yaw)
        env.step(BRAKE)  # in the simulation now; then moved onto the ego's front at `speed`
        v = env.bridge.libsumo.vehicle
        front = front_from_centre(ahead_of_ego(env, 4.3), env.ego.yaw, 4.5)
        v.moveToXY("cutter", "", -1, float(front[0]), float(front[1]), sumo_angle_from_yaw(env.ego.yaw), 2)
        v.setSpeed("cutter", speed)
        v.setPreviousSpeed("cutter", speed)
        info = _run(env, BRAKE, green)
        assert info["events"]["collided_with"] == ["cutter"], speed
        assert info["outcome_cause"] == cause, (speed, env.bridge.libsumo.vehicle.getSpeed("cutter"))
        env.close()
