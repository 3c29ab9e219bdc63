"""Shared fixtures for the sumo-bev test suite.

Everything here runs real SUMO (libsumo, netconvert); nothing is mocked. libsumo runs one
simulation per process, so every environment a test opens is closed by the fixture that
made it, and `one_simulation` (used by every module here that runs SUMO) fails a test that
leaves one open.
"""
from __future__ import annotations

import math
import os

import numpy as np
import pytest

import sumo_bev
from sumo_bev import bridge as _bridge
from sumo_bev.geometry import Polyline, front_from_centre, sumo_angle_from_yaw

# action indices of control='full' with the default levels (accel major, see ego.action_table)
BRAKE = 1       # accel -0.3, steer 0
COAST = 4       # accel 0, steer 0
ACCEL = 7       # accel +0.3, steer 0
RIGHT = 3       # accel 0, steer -0.15 (right)
LEFT = 5        # accel 0, steer +0.15 (left)
# control='speed'
S_BRAKE, S_COAST, S_ACCEL = 0, 1, 2


@pytest.fixture
def make_env():
    """Factory for environments that are all closed when the test ends (pass or fail)."""
    envs = []

    def _make(scenario="intersection5", **kw):
        kw.setdefault("vehicles", 0)
        kw.setdefault("aggressive", 0.0)
        kw.setdefault("decision_s", 0.1)  # per-step mechanics: one env step = one SUMO step unless a test says otherwise
        env = sumo_bev.make(scenario, **kw)
        envs.append(env)
        return env

    yield _make
    for env in envs:
        env.close()


@pytest.fixture
def one_simulation():
    """For test modules that open environments themselves (``pytestmark = usefixtures(...)``):
    starts each test with this process's libsumo free and fails a test that leaves it taken
    (the next test could not reset otherwise)."""
    leaked = _bridge._active
    if leaked is not None and leaked.running:  # left over from another module: not ours to judge
        leaked.close()
    yield
    leaked = _bridge._active
    if leaked is not None and leaked.running:
        leaked.close()
        pytest.fail("the test left a sumo_bev environment open (libsumo runs one simulation per process)")


@pytest.fixture
def one_torch_thread():
    """torch on one thread for the test (beside SUMO and on a small CPU more threads only spin)."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def steps_across_episodes(env, action, n: int, seed: int = 0):
    """Step `n` times, resetting (seeds seed+1, seed+2, ...) whenever an episode ends.

    Yields (obs, reward, terminated, truncated, info, resets so far). For tests about
    traffic, which must not depend on the ego surviving; the caller bounds the resets.
    """
    resets = 0
    for _ in range(n):
        out = env.step(action)
        yield (*out, resets)
        if out[2] or out[3]:
            resets += 1
            env.reset(seed=seed + resets)


def park_vehicle(env, vid: str, centre_xy, yaw: float, length: float = 4.5, type_id: str = "bg_normal",
                 edge_hint: str = ""):
    """Add a background vehicle to the running simulation and hold it still at a centre pose.

    Uses libsumo directly: vehicle.add on the ego's route, speed 0, then moveToXY (front
    bumper, SUMO angle) with keepRoute=2 so SUMO puts it on whatever lane is there,
    junction-internal lanes included. It enters the simulation at the next step.
    """
    v = env.bridge.libsumo.vehicle
    rid = f"r_{vid}"
    env.bridge.libsumo.route.add(rid, list(env.route_edges))
    v.add(vid, rid, typeID=type_id, depart="now", departLane="0", departPos="1", departSpeed="0")
    v.setSpeed(vid, 0.0)
    v.setLaneChangeMode(vid, 0)
    front = front_from_centre(np.asarray(centre_xy, dtype=float), float(yaw), length)
    v.moveToXY(vid, edge_hint, -1, float(front[0]), float(front[1]), sumo_angle_from_yaw(float(yaw)), 2)


def ego_frame(env, xy):
    """(forward, left) metres of world point xy relative to the ego centre and heading."""
    d = np.asarray(xy, dtype=float) - env.ego.pose[:2]
    c, s = math.cos(env.ego.yaw), math.sin(env.ego.yaw)
    return float(d @ [c, s]), float(d @ [-s, c])


def ahead_of_ego(env, metres: float):
    """World point `metres` straight ahead of the ego centre."""
    c, s = math.cos(env.ego.yaw), math.sin(env.ego.yaw)
    return env.ego.pose[:2] + metres * np.array([c, s])


def stop_line_s(env):
    """Route distance (m) of the stop line at the end of the ego's first route edge."""
    nm = env.nm
    for i, edge in enumerate(nm.stop_edge):
        if edge == env.route_edges[0]:
            d, s, _ = env.route.project(0.5 * (nm.stop_a[i] + nm.stop_b[i]))
            if d < 4.0:
                return s
    raise AssertionError("no stop line on the route")


def lane_point(env, lane_id: str, frac: float):
    """World point and yaw at fraction `frac` of a lane's length (internal lanes included)."""
    pl = Polyline(env.nm.lanes[lane_id].shape)
    return pl.point_at(frac * pl.length)


def blobs(mask):
    """Connected components of a boolean image: list of (centroid (col, row) continuous, stats)."""
    import cv2

    n, _, stats, cent = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    return [(cent[i] + 0.5, stats[i]) for i in range(1, n)]


def process_alive(pid: int) -> bool:
    """Whether process ``pid`` runs (a zombie counts as dead)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    with open(f"/proc/{pid}/stat") as f:
        return f.read().split(")")[-1].split()[0] != "Z"


def tiny_profile(**changes):
    """A pipeline profile of every stage at test size (one dataset, VAE, agent, reference and agent row); ``changes``
    replace fields."""
    from evaluation.pipeline import Profile

    base = dict(
        name="tiny", frames=30, vae_profile="cpu", vae_max_steps=4, table_methods=["ours"], scenarios=["intersection5"],
        seeds=[0], rl_steps=120, curriculum=[{"vehicles": 0, "steps": 0}], num_envs=1, jobs=2, workers=1,
        eval_vehicles=[10], eval_runs=1, eval_episodes=1, generalise=False, record=0, references=["rule"],
        dataset={"scenarios": ["intersection5"], "episodes_per_shard": 1, "vehicles": 20, "episode_s": 8.0,
                 "warmup_s": 5.0, "frame_every": 4},
        vae_overrides={"channels": 8, "batch_size": 8},
        rl_overrides={"learning_starts": 50, "batch_size": 16, "buffer_size": 1000, "progress": False,
                      "env": {"sim": {"warmup_s": 3, "episode_length_s": 10}, "decision_s": 0.1}},
        eval_env={"sim": {"warmup_s": 3, "episode_length_s": 10}})
    return Profile(**{**base, **changes})
