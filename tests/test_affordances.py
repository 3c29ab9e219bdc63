"""BEV affordances (training/affordances.py): distances read from the raster, checked on a hand-drawn
BEV and against the simulation's ground truth."""
from __future__ import annotations

import math

import numpy as np
import torch
from conftest import S_BRAKE, ahead_of_ego, park_vehicle, stop_line_s

from sumo_bev import channels
from sumo_bev.config import BEVConfig
from training.affordances import BEVAffordances

C = channels.INDEX
BEV = BEVConfig()  # 64 x 64, 0.78125 m per pixel, ego centre at row 48, column 32
M = BEV.metres_per_pixel


def _row(fwd_m: float) -> int:
    """Pixel row whose centre is nearest `fwd_m` metres ahead of the ego centre."""
    return int(round(BEV.ahead_m / M - fwd_m / M - 0.5))


def _bev() -> np.ndarray:
    x = np.zeros((len(channels.CHANNELS), BEV.height, BEV.width), np.uint8)
    x[C["route"], :, 30:34] = 255  # straight route ahead, a lane wide
    x[C["ego"], _row(2.0):_row(-2.0) + 1, 31:33] = 255
    return x


def _distances(x):
    return BEVAffordances(BEV, 4.5).distances(torch.as_tensor(x[None]).float() / 255)[0].numpy()


def test_distances_on_a_hand_drawn_bev():
    x = _bev()
    assert np.isinf(_distances(x)).all()  # nothing ahead
    x[C["vehicles"], _row(16.0):_row(12.0) + 1, 30:34] = 255  # a car whose rear is 12 m ahead of the ego centre
    x[C["vehicles_history"], _row(12.0):_row(8.0) + 1, 30:34] = 120  # it was nearer a moment ago
    x[C["vehicles"], _row(6.0), 40:44] = 255  # a car beside the route does not count
    free, trail, stop = _distances(x)
    assert abs(free - (12.0 - 2.25)) <= M and abs(trail - (8.0 - 2.25)) <= M and math.isinf(stop)
    x[C["tl_red"], _row(25.0):_row(20.0) + 1, :] = 255  # a red link across the route, 20 m ahead
    assert abs(_distances(x)[2] - (20.0 - 2.25)) <= M
    y = x.copy()
    y[C["tl_green"], _row(19.0):_row(15.0) + 1, 30:34] = 255  # the ego's own link is green, nearer than the red
    assert math.isinf(_distances(y)[2])
    y = x.copy()
    y[C["tl_red"], _row(1.0):_row(-1.0) + 1, 30:34] = 255  # the ego stands on a red link: past the line
    assert math.isinf(_distances(y)[2])
    aff = BEVAffordances(BEV, 4.5)
    s = aff(torch.as_tensor(x[None]).float() / 255)[0].numpy()
    np.testing.assert_allclose(s, np.exp(-_distances(x) / np.array([4.0, 4.0, 15.0])), rtol=1e-5)


def test_distances_match_the_simulation(make_env):
    env = make_env("intersection5", vehicles=0, control="speed",
                   sim={"episode_length_s": 25.0, "warmup_s": 1.0, "random_signal_offset": False})
    env.reset(seed=4)
    tl = env.bridge.libsumo.trafficlight
    tl.setPhase("C", 3)
    tl.setPhaseDuration("C", 60.0)  # red for the ego
    park_vehicle(env, "parked", ahead_of_ego(env, 12.0), env.ego.yaw)
    obs, *_ = env.step(S_BRAKE)
    free, trail, stop = _distances(obs)
    _, s, _ = env.route.project(env.ego.pose[:2])
    to_line = stop_line_s(env) - (s + env.cfg.ego.length_m / 2)
    assert to_line < 35.0, "the stop line must be in view for this test"
    assert abs(free - (12.0 - 4.5)) < 1.2 and trail <= free
    assert abs(stop - to_line) < 1.5
    tl.setRedYellowGreenState("C", "G" * len(tl.getRedYellowGreenState("C")))
    obs, *_ = env.step(S_BRAKE)
    assert math.isinf(_distances(obs)[2])  # green: no stop
