"""BEV affordances (training/affordances.py): distances read from the raster, checked on a hand-drawn
BEV and against the simulation's ground truth."""
from __future__ import annotations

import math

import numpy as np
import torch
from conftest import S_BRAKE, ahead_of_ego, park_vehicle, stop_line_s

from sumo_bev import channels
from sumo_bev.config import BEVConfig
from training.affordances import DISTANCES, BEVAffordances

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
    aff = BEVAffordances(BEV, 4.5, names=DISTANCES)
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


LEVELS = [96, 136, 176, 215, 255]  # ego history frames 1.5, 1.2, 0.9, 0.6, 0.3 s ago (the renderer's fade)


def _speed(x):
    return float(BEVAffordances(BEV, 4.5).speed(torch.as_tensor(x[None]).float() / 255)[0])


def _driven(v: float) -> np.ndarray:
    """The hand-drawn BEV of an ego that has driven straight at v m/s: its box (fwd -2..2 m) 0.3 k s ago drawn
    oldest first, each frame over the older ones, as the renderer draws them."""
    x = _bev()
    for level, age in zip(LEVELS, [1.5, 1.2, 0.9, 0.6, 0.3]):
        back = v * age
        lo, hi = _row(2.0 - back), min(_row(-2.0 - back), BEV.height - 1)
        if lo < BEV.height:
            x[C["ego_history"], lo:hi + 1, 31:33] = level
    return x


def test_speed_is_read_from_the_ego_history_on_a_hand_drawn_bev():
    assert _speed(_bev()) == 0.0                     # no history yet
    assert _speed(_driven(0.0)) == 0.0               # standing: every frame under the ego box
    for v in (1.0, 4.0, 6.0):                        # the 1.5 s-old box is in view
        assert abs(_speed(_driven(v)) - v) <= M / 1.5 + 1e-6, v
    assert abs(_speed(_driven(10.0)) - 10.0) <= M / 0.9 + 1e-6   # cut off at the bottom: the 0.9 s-old box
    aff = BEVAffordances(BEV, 4.5, names=("speed", "free"))
    s = aff(torch.as_tensor(_driven(4.0)[None]).float() / 255)[0].numpy()
    assert s.shape == (2,) and abs(s[0] - _speed(_driven(4.0)) / 10.0) < 1e-6 and s[1] == 0.0


def test_speed_matches_the_simulation(make_env):
    env = make_env("intersection5", vehicles=0, control="speed", decision_s=0.5,
                   sim={"episode_length_s": 30.0, "warmup_s": 1.0, "random_signal_offset": False})
    obs, _ = env.reset(seed=4)
    assert _speed(obs) == 0.0
    speeds, errors = [], []
    for _ in range(16):                              # throttle: 0 -> ~7 m/s
        obs, _, term, trunc, info = env.step(2)
        assert not (term or trunc)
        speeds.append(info["speed"])
        if len(speeds) >= 3:                         # the mean over the last 1.5 s (3 decisions of 0.5 s)
            errors.append(abs(_speed(obs) - np.mean(speeds[-3:])))
    assert max(errors) < 1.0 and np.median(errors) < 0.6, errors
    for _ in range(12):                              # brake to a stand (3 s), then wait 3 s
        obs, *_ = env.step(0)
    assert _speed(obs) == 0.0
