"""Ego events in real SUMO: forced collisions on a lane and inside the junction, forced
red-light crossings (and green / yellow ones that must not count), goal and off-road."""
from __future__ import annotations

import math

import numpy as np
import pytest

from conftest import ACCEL, BRAKE, COAST, RIGHT, S_COAST, ahead_of_ego, ego_frame, lane_point, park_vehicle
from sumo_bev.config import RewardConfig
from sumo_bev.events import collisions, leader_gap
from sumo_bev.geometry import Boxes, Polyline, centre_from_front, yaw_from_sumo_angle

pytestmark = pytest.mark.usefixtures("one_simulation")

EGO_L = 4.5


def _drive_into(env, action, max_steps=200):
    """Step until the episode ends; return the list of (obs, reward, term, trunc, info)."""
    out = []
    for _ in range(max_steps):
        out.append(env.step(action))
        if out[-1][2] or out[-1][3]:
            return out
    pytest.fail("the episode did not end")


@pytest.mark.timeout(60)
@pytest.mark.parametrize("seed", [0, 5])
def test_collision_with_a_parked_car_ahead_on_the_lane(make_env, seed):
    env = make_env("intersection5", seed=seed, sim={"warmup_s": 0.0}, ego={"initial_speed": 5.0})
    env.reset()
    centre = ahead_of_ego(env, 14.0)
    park_vehicle(env, "parked", centre, env.ego.yaw)
    steps = []
    for _ in range(100):
        before = env.ego.pose.copy()
        step = env.step(ACCEL)
        steps.append(step)
        _, reward, term, trunc, info = step
        assert "parked" in env.other_ids
        # SUMO's pose of the parked car, converted once (front bumper -> centre), is where it was put
        i = env.other_ids.index("parked")
        assert np.allclose(env.others.poses[i, :2], centre, atol=1e-6)
        gap, lateral = ego_frame(env, centre)
        gap -= EGO_L  # bumper to bumper (both 4.5 m long)
        assert abs(lateral) < 1e-6
        if term:
            break
        assert not info["events"]["collision"], f"collision reported {gap:.2f} m before contact"
        assert gap > 0
    else:
        pytest.fail("the ego never reached the parked car")
    ev = info["events"]
    assert ev["collision"] and ev["collided_with"] == ["parked"]
    assert gap <= 0 and gap > -(info["speed"] * 0.1 + 1e-9)  # contact happened in this very step
    assert env.bridge.libsumo.vehicle.getLaneID("ego") == env.route_edges[0] + "_0"  # on the lane, not the junction
    assert info["reward_terms"]["collision"] == RewardConfig().collision
    assert term and not trunc
    assert info["episode_stats"]["collisions"] == 1
    assert all(s[1] > -100 for s in steps[:-1])
    with pytest.raises(RuntimeError, match="reset"):
        env.step(COAST)


@pytest.mark.timeout(60)
@pytest.mark.parametrize("lane,side_on", [(":C_2_0", False),   # stopped on the ego's own path through the junction
                                           (":C_7_0", True)])  # stopped across it (a1_in -> a3_out)
def test_collision_inside_the_junction(make_env, lane, side_on):
    env = make_env("intersection5", control="speed", seed=3, sim={"warmup_s": 0.0}, ego={"initial_speed": 8.0})
    env.reset()
    assert env.route_edges == ["a0_in", "a2_out"]
    t = env.bridge.libsumo
    n = len(t.trafficlight.getRedYellowGreenState("C"))
    t.trafficlight.setRedYellowGreenState("C", "G" * n)  # no red-light noise in this test
    if side_on:  # where that lane crosses the ego's route
        pl = Polyline(env.nm.lanes[lane].shape)
        ss = np.linspace(0, pl.length, 400)
        d = [env.route.project(pl.point_at(s)[0])[0] for s in ss]
        k = int(np.argmin(d))
        assert d[k] < 0.5, "this internal lane does not cross the ego's route"
        centre, yaw = pl.point_at(ss[k])
    else:
        centre, yaw = lane_point(env, lane, 0.5)
    park_vehicle(env, "blocker", centre, yaw)
    for k in range(150):
        _, reward, term, trunc, info = env.step(S_COAST)
        assert t.vehicle.getLaneID("blocker").startswith(":C_")
        if term or trunc:
            break
        assert not info["events"]["collision"]
    ev = info["events"]
    assert ev["collision"] and ev["collided_with"] == ["blocker"], ev
    assert term and not trunc and not ev["off_road"]
    assert t.vehicle.getLaneID("ego").startswith(":C_")  # the ego is inside the junction
    assert info["reward_terms"]["collision"] == RewardConfig().collision
    d_centres = np.linalg.norm(env.ego.pose[:2] - np.asarray(centre))
    assert d_centres < (EGO_L if not side_on else 0.5 * (EGO_L + 1.8)) + 0.5


@pytest.mark.timeout(60)
def test_collisions_function_on_real_sumo_poses(make_env):
    """events.collisions with boxes taken from SUMO: a car beside the ego in the next lane
    does not collide; the same car moved half a lane over does."""
    env = make_env("intersection5", seed=0, sim={"warmup_s": 0.0})
    env.reset()
    lane_w = env.nm.lanes["a0_in_1"].width
    left = np.array([-math.sin(env.ego.yaw), math.cos(env.ego.yaw)])
    park_vehicle(env, "beside", env.ego.pose[:2] + lane_w * left, env.ego.yaw)
    env.step(BRAKE)
    v = env.bridge.libsumo.vehicle
    assert v.getLaneID("beside") == "a0_in_1"
    front = np.array(v.getPosition("beside"))
    yaw = float(yaw_from_sumo_angle(v.getAngle("beside")))
    boxes = Boxes(np.array([[*centre_from_front(front, yaw, v.getLength("beside")), yaw]]),
                  np.array([v.getLength("beside")]), np.array([v.getWidth("beside")]))
    assert collisions(env.ego.pose, 4.5, 1.8, boxes, ["beside"]) == []
    shifted = Boxes(boxes.poses - [*(0.5 * lane_w * left), 0.0], boxes.length, boxes.width)
    assert collisions(env.ego.pose, 4.5, 1.8, shifted, ["beside"]) == ["beside"]
    # far away: culled before the box test
    far = Boxes(boxes.poses + [50.0, 0.0, 0.0], boxes.length, boxes.width)
    assert collisions(env.ego.pose, 4.5, 1.8, far, ["beside"]) == []
    assert collisions(env.ego.pose, 4.5, 1.8, Boxes.empty(), []) == []


# ---- red light ----------------------------------------------------------------------------

def _cross_stop_line(make_env, state_of, control="full", action=ACCEL, seed=3):
    """Drive the ego from its start across the a0_in stop line with the signal forced to
    state_of(n) on every step; return the per-step infos up to well past the line."""
    env = make_env("intersection5", control=control, seed=seed, sim={"warmup_s": 0.0}, ego={"initial_speed": 8.0})
    env.reset()
    t = env.bridge.libsumo
    n = len(t.trafficlight.getRedYellowGreenState("C"))
    state = state_of(n)
    stop_y = env.nm.stop_a[env.nm.stop_lanes.index("a0_in_0")][1]
    infos = []
    for _ in range(80):
        t.trafficlight.setRedYellowGreenState("C", state)
        _, reward, term, trunc, info = env.step(action)
        assert math.isclose(reward, sum(info["reward_terms"].values()), rel_tol=1e-12, abs_tol=1e-12)
        infos.append(info)
        if term or trunc or env.ego.y < stop_y - 8.0:
            break
    assert env.ego.y < stop_y - 2.0, "the ego did not get past the stop line"
    env.close()  # one simulation per process: callers may drive another one
    return infos


def _with(n, base, **chars):
    s = list(base * n)
    for i, c in chars.items():
        s[int(i[1:])] = c
    return "".join(s)


@pytest.mark.timeout(60)
@pytest.mark.parametrize("control,action", [("full", ACCEL), ("speed", S_COAST)])
def test_red_crossing_is_detected_once_and_costs_its_penalty(make_env, control, action):
    infos = _cross_stop_line(make_env, lambda n: "r" * n, control, action)
    flagged = [i for i, info in enumerate(infos) if info["events"]["red_light"]]
    assert len(flagged) == 1
    info = infos[flagged[0]]
    assert info["events"]["red_light_tls"] == ["C"]
    assert info["reward_terms"]["red_light"] == RewardConfig().red_light
    assert all(x["reward_terms"]["red_light"] == 0.0 for k, x in enumerate(infos) if k != flagged[0])
    assert infos[-1]["episode_stats"]["red_lights"] == 1
    assert not any(x["events"]["collision"] for x in infos)  # red lights only cost reward


@pytest.mark.timeout(60)
@pytest.mark.parametrize("colour", ["G", "g", "y"])
def test_green_or_yellow_crossing_is_not_a_red_light(make_env, colour):
    infos = _cross_stop_line(make_env, lambda n: colour * n)
    assert not any(x["events"]["red_light"] for x in infos)
    assert all(x["reward_terms"]["red_light"] == 0.0 for x in infos)
    assert infos[-1]["episode_stats"]["red_lights"] == 0


@pytest.mark.timeout(60)
def test_red_light_is_judged_by_the_link_toward_the_next_route_edge(make_env):
    """a0_in lane 0 has links 0 (to a4_out), 1 (a3_out) and 2 (a2_out, the ego's route).
    Only link 2 decides."""
    only_own_red = _cross_stop_line(make_env, lambda n: _with(n, "G", i2="r"))
    assert sum(x["events"]["red_light"] for x in only_own_red) == 1
    others_red = _cross_stop_line(make_env, lambda n: _with(n, "r", i2="G"))
    assert not any(x["events"]["red_light"] for x in others_red)


@pytest.mark.timeout(60)
def test_reversing_over_the_stop_line_is_not_a_crossing(make_env):
    """Moving out of the junction back over a red stop line (here: the ego placed just past
    the line, then rolled back by hand) must not count."""
    env = make_env("intersection5", seed=3, sim={"warmup_s": 0.0})
    env.reset()
    i = env.nm.stop_lanes.index("a0_in_0")
    mid = 0.5 * (env.nm.stop_a[i] + env.nm.stop_b[i])
    d = env.nm.stop_dir[i]
    from sumo_bev.events import red_crossings

    front_in, front_out = mid + 0.5 * d, mid - 0.5 * d
    nxt = {"a0_in": "a2_out"}.get
    assert red_crossings(env.nm, front_out, front_in, {"C": "r" * 26}, nxt) == ["C"]
    assert red_crossings(env.nm, front_in, front_out, {"C": "r" * 26}, nxt) == []
    assert red_crossings(env.nm, front_out, front_out, {"C": "r" * 26}, nxt) == []
    assert red_crossings(env.nm, front_out - d, front_out, {"C": "r" * 26}, nxt) == []  # short of the line


# ---- goal and off-road ---------------------------------------------------------------------

@pytest.mark.timeout(60)
@pytest.mark.parametrize("scen", ["intersection5", "intersection4", "roundabout"])
def test_goal_is_reached_following_the_route(make_env, scen):
    env = make_env(scen, control="speed", seed=1, sim={"warmup_s": 0.0}, ego={"initial_speed": 12.0})
    _, info0 = env.reset()
    goal_s = info0["goal_progress"]
    steps = _drive_into(env, S_COAST, 400)
    info = steps[-1][4]
    assert info["events"]["goal_reached"] and steps[-1][2] and not steps[-1][3]
    assert info["events"]["progress"] >= goal_s
    assert not any(s[4]["events"]["goal_reached"] for s in steps[:-1])
    assert not any(s[4]["events"]["off_route"] or s[4]["events"]["off_road"] for s in steps)
    assert np.linalg.norm(info["ego_pose"][:2] - env.goal_xy) < 12.0 * 0.1 + 3.0


@pytest.mark.timeout(60)
def test_leaving_the_road_ends_the_episode(make_env):
    env = make_env("intersection5", seed=1, sim={"warmup_s": 0.0}, ego={"initial_speed": 10.0})
    env.reset()
    steps = _drive_into(env, RIGHT, 100)  # turn right off the right-hand lane
    _, reward, term, trunc, info = steps[-1]
    assert term and not trunc
    assert info["events"]["off_road"] and info["reward_terms"]["off_road"] == RewardConfig().off_road
    assert not env.renderer.static.on_road(*info["ego_pose"][:2])
    assert len(steps) < 40
    assert not any(s[4]["events"]["off_road"] for s in steps[:-1])
    # off the right edge of the right-hand lane: the centre is about half a lane from the route
    lane_w = env.nm.lanes[env.route_edges[0] + "_0"].width
    assert 0.5 * lane_w - 0.2 < info["events"]["route_distance"] < 0.5 * lane_w + 1.0


def test_leader_gap_on_a_straight_route():
    route = Polyline(np.array([[0.0, 0.0], [100.0, 0.0]]))
    boxes = Boxes(np.array([[30.0, 0.5, 0.0], [20.0, 5.0, 0.0], [5.0, 0.0, 0.0]]), np.full(3, 4.0), np.full(3, 1.8))
    # ego centre at s = 10, 4.5 m long: front bumper at 12.25; the car at x = 30 (rear at 28) is the leader,
    # the one at y = 5 is outside the corridor, the one at x = 5 is behind
    assert leader_gap(route, 10.0, 4.5, boxes) == pytest.approx(28.0 - 12.25)
    assert leader_gap(route, 10.0, 4.5, boxes, look_ahead_m=10.0) == math.inf
    assert leader_gap(route, 10.0, 4.5, Boxes.empty()) == math.inf


@pytest.mark.timeout(60)
def test_headway_term_charges_closing_in_on_a_leader_not_standing_behind_it(make_env):
    w = {"headway": -10.0, "headway_gap_m": 2.0, "headway_s": 1.0}
    env = make_env("intersection5", seed=0, sim={"warmup_s": 0.0}, ego={"initial_speed": 5.0}, reward=w)
    env.reset()
    park_vehicle(env, "parked", ahead_of_ego(env, 20.0), env.ego.yaw)
    seen_far = seen_near = False
    for _ in range(100):
        _, reward, term, trunc, info = env.step(ACCEL)
        if term:
            break
        gap = ego_frame(env, env.others.poses[env.other_ids.index("parked"), :2])[0] - EGO_L
        safe = 2.0 + 1.0 * info["speed"]
        hw = info["reward_terms"]["headway"]
        if gap >= safe:
            assert hw == 0.0
            seen_far = True
        else:
            assert hw == pytest.approx(-10.0 * (1 - gap / safe) * info["speed"] * 0.1, rel=1e-6)
            assert hw < 0
            seen_near = True
        assert reward == pytest.approx(sum(info["reward_terms"].values()))
    assert term and info["events"]["collision"] and seen_far and seen_near
    env.close()  # one libsumo simulation per process
    # standing still close behind the leader costs nothing
    still = make_env("intersection5", seed=0, sim={"warmup_s": 0.0}, ego={"initial_speed": 0.0}, reward=w)
    still.reset()
    park_vehicle(still, "parked", ahead_of_ego(still, 5.5), still.ego.yaw)
    for _ in range(30):
        _, _, term, _, info = still.step(BRAKE)
    assert not term and info["speed"] == 0.0 and info["reward_terms"]["headway"] == 0.0
    still.close()
    # off by default
    env2 = make_env("intersection5", seed=0, sim={"warmup_s": 0.0}, ego={"initial_speed": 5.0})
    env2.reset()
    park_vehicle(env2, "parked", ahead_of_ego(env2, 12.0), env2.ego.yaw)  # inside the safe gap within 10 steps
    for _ in range(10):
        _, _, _, _, info = env2.step(ACCEL)
        assert info["reward_terms"]["headway"] == 0.0
