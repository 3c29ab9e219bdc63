"""The BEV rasteriser: where the ego and other vehicles land in the image (64, 128 and 256
px with the same extents), the signal channels, histories, and the RGB composite; both on
hand-made boxes with BEVRenderer directly and in the running simulation."""
from __future__ import annotations

import math

import numpy as np
import pytest

from conftest import BRAKE, COAST, ahead_of_ego, blobs, park_vehicle
from sumo_bev import scenario
from sumo_bev.channels import CHANNELS, INDEX, PALETTE, check_spec, spec, to_rgb
from sumo_bev.config import BEVConfig
from sumo_bev.geometry import Boxes, Polyline
from sumo_bev.netmap import NetMap
from sumo_bev.raster import BEVRenderer

pytestmark = pytest.mark.usefixtures("one_simulation")

SIZES = [64, 128, 256]
L, W = 4.5, 1.8


@pytest.fixture(scope="module")
def nm5():
    return NetMap.load(scenario.load("intersection5").net_file)


def _renderer(nm, px, **kw):
    return BEVRenderer(BEVConfig(height=px, width=px, **kw), nm)


def _render(r, ego, others=None, hist=None, ego_hist=None, route=None, tls=None):
    return r.render(np.asarray(ego, dtype=float), (L, W), others if others is not None else Boxes.empty(),
                    hist or [], np.zeros((0, 3)) if ego_hist is None else ego_hist, route, tls or {})


def _box(pose, length=L, width=W):
    return Boxes(np.array([pose], dtype=float), np.array([length]), np.array([width]))


def _extent(mask):
    rows, cols = np.nonzero(mask)
    return rows.max() - rows.min() + 1, cols.max() - cols.min() + 1


def _check_box(mask, centre_cr, length_px, width_px, tol=0.6):
    """One blob, centred at (col, row) within tol px, spanning about length_px rows x width_px cols."""
    (c, stats), = blobs(mask > 0)
    assert abs(c[0] - centre_cr[0]) <= tol and abs(c[1] - centre_cr[1]) <= tol, (c, centre_cr)
    h, w = stats[3], stats[2]
    assert math.floor(length_px) <= h <= math.ceil(length_px) + 1, (h, length_px)
    assert math.floor(width_px) <= w <= math.ceil(width_px) + 1, (w, width_px)


@pytest.mark.parametrize("px", SIZES)
def test_ego_sits_at_the_documented_pixel(nm5, px):
    r = _renderer(nm5, px)
    mpp = 50.0 / px
    assert r.mpp == pytest.approx(mpp)
    for ego in ([-3.0, 50.0, -1.6], [120.0, -200.0, 0.3], [0.0, 0.0, 2.5]):
        out = _render(r, ego)
        assert out.shape == (len(CHANNELS), px, px) and out.dtype == np.uint8
        _check_box(out[INDEX["ego"]], (25.0 / mpp, 37.5 / mpp), L / mpp, W / mpp)
        assert set(np.unique(out[INDEX["ego"]])) == {0, 255}
    # the ego's rows are around row ahead_m/mpp: it heads up, more of the image is ahead
    rows = np.nonzero(out[INDEX["ego"]])[0]
    assert rows.min() > px * 0.5 and rows.max() < px * 0.9


@pytest.mark.parametrize("px", SIZES)
def test_vehicle_at_known_offsets_lands_at_the_right_pixel(nm5, px):
    r = _renderer(nm5, px)
    mpp = 50.0 / px
    ex, ey, yaw = 10.0, -20.0, 0.7
    fwd, left = np.array([math.cos(yaw), math.sin(yaw)]), np.array([-math.sin(yaw), math.cos(yaw)])
    cases = [(10.0, 0.0), (0.0, 5.0), (-8.0, -6.0), (30.0, 12.0)]  # (ahead, left) metres
    for ahead, lft in cases:
        p = np.array([ex, ey]) + ahead * fwd + lft * left
        out = _render(r, (ex, ey, yaw), _box((p[0], p[1], yaw)))
        want = (25.0 / mpp - lft / mpp, 37.5 / mpp - ahead / mpp)  # left -> smaller column, ahead -> smaller row
        _check_box(out[INDEX["vehicles"]], want, L / mpp, W / mpp)
        assert np.allclose(r.pixel_of((ex, ey, yaw), p[None]), [want])
    # a vehicle turned 90 degrees lies across the image
    p = np.array([ex, ey]) + 10.0 * fwd
    out = _render(r, (ex, ey, yaw), _box((p[0], p[1], yaw + math.pi / 2)))
    _check_box(out[INDEX["vehicles"]], (25.0 / mpp, 27.5 / mpp), W / mpp, L / mpp)


def test_vehicles_outside_the_window_are_not_drawn(nm5):
    r = _renderer(nm5, 64)
    ego = (0.0, 0.0, math.pi / 2)  # heading north: ahead is +y, left is -x
    far = Boxes(np.array([[0.0, 40.0, 0.0], [0.0, -14.0, 0.0], [27.0, 0.0, 0.0], [300.0, 0.0, 0.0]]),
                np.full(4, 1.0), np.full(4, 1.0))  # beyond ahead_m, behind_m, side_m, far away
    assert not _render(r, ego, far)[INDEX["vehicles"]].any()
    near = Boxes(np.array([[0.0, 36.0, 0.0]]), np.ones(1), np.ones(1))  # just inside the top edge
    v = _render(r, ego, near)[INDEX["vehicles"]]
    assert v[:3].any() and not v[3:].any()


def test_overlapping_vehicles_leave_no_holes(nm5):
    r = _renderer(nm5, 64)
    a = Boxes(np.array([[10.0, 0.0, 0.0], [11.0, 0.0, 0.0], [10.5, 0.3, 0.2]]), np.full(3, L), np.full(3, W))
    v = _render(r, (0.0, 0.0, 0.0), a)[INDEX["vehicles"]]
    one = _render(r, (0.0, 0.0, 0.0), Boxes(a.poses[:1], a.length[:1], a.width[:1]))[INDEX["vehicles"]]
    assert np.all(v[one > 0] == 255)  # every pixel of the first box is still filled


def test_history_channels_fade_from_old_to_new(nm5):
    r = _renderer(nm5, 64)
    ego = np.array([0.0, 0.0, 0.0])
    past = [_box((-10.0 + 3.0 * k, 8.0, 0.0)) for k in range(4)]  # another car moving east, 8 m to the left
    ego_hist = np.array([[-4.0 + k, 0.0, 0.0] for k in range(4)])  # the ego moved up to here
    out = _render(r, ego, hist=past, ego_hist=ego_hist)
    vh, eh = out[INDEX["vehicles_history"]], out[INDEX["ego_history"]]
    assert not out[INDEX["vehicles"]].any()
    col = int(25.0 / r.mpp - 8.0 / r.mpp)
    vals = [vh[int(37.5 / r.mpp - x / r.mpp), col] for x in (-10.0, -7.0, -4.0, -1.0)]
    assert vals[0] == 96 and vals[-1] == 255 and vals == sorted(vals)
    rows = np.nonzero(eh)[0]
    assert rows.mean() > 37.5 / r.mpp  # the ego's past is behind it (below its row)
    assert eh[int(37.5 / r.mpp + 6.0 / r.mpp), 32] == 96  # covered by the oldest box only
    assert eh[int(37.5 / r.mpp + 0.5 / r.mpp), 32] == 255  # the newest one


def test_route_channel_follows_the_route(nm5):
    r = _renderer(nm5, 64)
    ego = np.array([0.0, 0.0, math.pi / 2])
    route = np.array([[0.0, -20.0], [0.0, 20.0], [20.0, 40.0]])
    out = _render(r, ego, route=route)[INDEX["route"]]
    assert out[48, 32] == 255 and out[30, 32] == 255  # under the ego and straight ahead
    assert out[48, 5] == 0 and out[48, 60] == 0
    # the bend: 30 m ahead the route is 10 m to the right (x = +10 with the ego heading north)
    assert out[int(37.5 / r.mpp - 30.0 / r.mpp), int(25.0 / r.mpp + 10.0 / r.mpp)] == 255
    width = np.count_nonzero(out[30])
    assert round(3.2 / r.mpp) - 1 <= width <= round(3.2 / r.mpp) + 2


# ---- signals -------------------------------------------------------------------------------

def _junction_view(nm5):
    # ego 25 m before the a0_in stop line, heading into the junction
    r = _renderer(nm5, 64, ahead_m=75.0, behind_m=25.0, side_m=50.0)
    lane = nm5.lanes["a0_in_0"]
    pl = Polyline(lane.shape)
    p, yaw = pl.point_at(pl.length - 25.0)
    return r, np.array([p[0], p[1], yaw])


def _tl_counts(out):
    return tuple(int(np.count_nonzero(out[INDEX[c]])) for c in ("tl_green", "tl_yellow", "tl_red"))


def test_signal_colours_go_to_their_channels(nm5):
    r, ego = _junction_view(nm5)
    n = len(nm5.tls_links)
    outs = {ch: _render(r, ego, tls={"C": ch * n}) for ch in "GgyYurRos"}
    g, y, red = _tl_counts(outs["G"])
    assert g > 50 and y == 0 and red == 0
    assert _tl_counts(outs["y"]) == (0, g, 0) and _tl_counts(outs["r"]) == (0, 0, g)
    for a, b, ch in (("G", "g", "tl_green"), ("G", "y", "tl_yellow"), ("G", "Y", "tl_yellow"), ("G", "u", "tl_yellow"),
                     ("G", "r", "tl_red"), ("G", "R", "tl_red")):
        assert np.array_equal(outs[a][INDEX["tl_green"]], outs[b][INDEX[ch]])  # same drawing, other channel
    assert _tl_counts(outs["o"]) == (0, 0, 0) and _tl_counts(outs["s"]) == (0, 0, 0)  # off / stop sign: no light
    assert _tl_counts(_render(r, ego, tls={})) == (0, 0, 0)


def test_each_link_is_drawn_along_its_own_path(nm5):
    r, ego = _junction_view(nm5)
    n = len(nm5.tls_links)
    for link in nm5.tls_links:
        state = "".join("G" if i == link.index else "r" for i in range(n))
        out = _render(r, ego, tls={"C": state})
        green = out[INDEX["tl_green"]]
        assert green.any()
        # every green pixel is within a couple of pixels of this link's stop line or path
        rows, cols = np.nonzero(green)
        line = Polyline(r.pixel_of(ego, link.path))
        stop = r.pixel_of(ego, np.stack([nm5.stop_a[nm5.stop_lanes.index(link.from_lane)],
                                         nm5.stop_b[nm5.stop_lanes.index(link.from_lane)]]))
        stop_d = Polyline(stop)
        far = max(min(line.project(np.array([c + 0.5, rr + 0.5]))[0], stop_d.project(np.array([c + 0.5, rr + 0.5]))[0])
                  for rr, c in zip(rows, cols))
        assert far < 2.5, (link, far)


@pytest.mark.timeout(60)
def test_signal_channels_follow_the_phase_in_the_simulation(make_env):
    """Ego waiting at its start; over 40 s of the real program the signal channels change
    exactly when SUMO's state changes; forced states light only their own channel."""
    env = make_env("intersection5", seed=2, sim={"warmup_s": 0.0},
                   bev={"ahead_m": 75.0, "behind_m": 25.0, "side_m": 50.0})
    obs, _ = env.reset()
    tl = env.bridge.libsumo.trafficlight
    prev_state, prev_counts = tl.getRedYellowGreenState("C"), _tl_counts(obs)
    changes, seen = 0, {prev_counts}
    for _ in range(400):
        obs, *_ = env.step(BRAKE)
        state, counts = tl.getRedYellowGreenState("C"), _tl_counts(obs)
        if state != prev_state:
            changes += 1
            assert counts != prev_counts, f"state {prev_state} -> {state} left the signal channels unchanged"
        else:
            assert counts == prev_counts
        seen.add(counts)
        prev_state, prev_counts = state, counts
    assert changes >= 4 and len(seen) >= 3
    n = len(prev_state)
    for ch, k in (("G", 0), ("y", 1), ("r", 2)):
        tl.setRedYellowGreenState("C", ch * n)
        env.step(BRAKE)
        obs, *_ = env.step(BRAKE)  # the observation shows the state read after the step
        counts = _tl_counts(obs)
        assert counts[k] > 0 and sum(counts) == counts[k], (ch, counts)


# ---- in the simulation ----------------------------------------------------------------------

@pytest.mark.timeout(60)
@pytest.mark.parametrize("px", SIZES)
def test_in_sim_ego_on_road_and_car_ten_metres_ahead(make_env, px):
    env = make_env("intersection5", seed=3, sim={"warmup_s": 0.0}, bev={"height": px, "width": px})
    obs, _ = env.reset()
    mpp = 50.0 / px
    assert obs.shape == (11, px, px)
    ego = obs[INDEX["ego"]] > 0
    _check_box(ego, (25.0 / mpp, 37.5 / mpp), L / mpp, W / mpp)
    assert np.all(obs[INDEX["road"]][ego] > 0), "the ego is not on road pixels at reset"
    assert np.all(obs[INDEX["route"]][ego] > 0), "the ego is not on its route at reset"
    assert obs[INDEX["lane_lines"]].any() and obs[INDEX["lane_centres"]].any()
    assert not obs[INDEX["vehicles"]].any()
    park_vehicle(env, "ahead", ahead_of_ego(env, 10.0), env.ego.yaw)
    obs, *_ = env.step(BRAKE)
    assert env.other_ids == ["ahead"]
    _check_box(obs[INDEX["vehicles"]], (25.0 / mpp, (37.5 - 10.0) / mpp), L / mpp, W / mpp)
    assert not obs[INDEX["vehicles_history"]].any()  # it has no past yet
    for _ in range(3):
        obs, *_ = env.step(BRAKE)
    assert obs[INDEX["vehicles_history"]].any()  # standing still: its past frames are under it
    assert np.all(obs[INDEX["vehicles"]][obs[INDEX["vehicles_history"]] > 0] == 255)


@pytest.mark.timeout(60)
def test_in_sim_ego_history_trails_behind_when_driving(make_env):
    env = make_env("intersection5", seed=3, sim={"warmup_s": 0.0}, ego={"initial_speed": 8.0})
    obs, _ = env.reset()
    assert not obs[INDEX["ego_history"]].any()
    for _ in range(20):
        obs, *_ = env.step(COAST)
    eh = obs[INDEX["ego_history"]]
    rows, cols = np.nonzero(eh)
    assert rows.min() >= 45 and rows.max() == 63  # 1.5 s at 8 m/s = 12 m = 15 px behind: to the bottom edge
    assert abs(cols.mean() - 31.5) < 1.0  # straight behind
    profile = [int(v) for v in eh[rows.min():, 32]]
    assert profile[0] == 255 and profile[-1] == 96  # newest frame bright, oldest dim ...
    assert profile == sorted(profile, reverse=True)  # ... fading with age
    assert len(set(profile)) == 5  # 1.5 s of history every 0.3 s


def test_rgb_composite_and_channel_spec(nm5):
    r = _renderer(nm5, 64)
    out = _render(r, (-3.0, 50.0, -1.6), _box((-3.4, 40.0, -1.6)))
    rgb = to_rgb(out)
    assert rgb.shape == (64, 64, 3) and rgb.dtype == np.uint8
    assert tuple(rgb[48, 32]) == PALETTE["ego"]
    (c, _), = blobs(out[INDEX["vehicles"]] > 0)
    assert tuple(rgb[int(c[1]), int(c[0])]) == PALETTE["vehicles"]
    batch = to_rgb(np.stack([out, out]))
    assert batch.shape == (2, 64, 64, 3) and np.array_equal(batch[1], rgb)
    assert spec()["channels"] == list(CHANNELS) and len(CHANNELS) == 11
    check_spec(spec(), "here")
    with pytest.raises(ValueError, match="ckpt.pt"):
        check_spec({"channels": list(reversed(CHANNELS))}, "ckpt.pt")
