"""Plane geometry (separating-axis box test, segments, polylines, SUMO pose conventions)
and the ego's kinematic model and action table, on hand-made inputs."""
from __future__ import annotations

import math

import numpy as np
import pytest

from sumo_bev import geometry as g
from sumo_bev.config import EgoConfig
from sumo_bev.ego import EgoState, action_table, pure_pursuit, step_bicycle


def overlap1(a, b):
    """obb_overlap of two boxes given as (x, y, yaw, length, width)."""
    return bool(g.obb_overlap(a[:3], a[3], a[4], np.array([b[:3]]), np.array([b[3]]), np.array([b[4]]))[0])


# ---- obb_overlap ------------------------------------------------------------------------

def test_obb_identical_and_contained_boxes_overlap():
    assert overlap1((0, 0, 0, 4, 2), (0, 0, 0, 4, 2))
    assert overlap1((0, 0, 0.3, 4, 2), (0.2, 0.1, 1.0, 1, 0.5))  # small box inside the big one
    assert overlap1((0.2, 0.1, 1.0, 1, 0.5), (0, 0, 0.3, 4, 2))


def test_obb_axis_aligned_separated_touching_and_overlapping():
    ego = (0, 0, 0, 4, 2)  # x in [-2, 2], y in [-1, 1]
    assert overlap1(ego, (4.5, 0, 0, 4, 2)) is False  # 0.5 m gap ahead
    assert overlap1(ego, (3.9, 0, 0, 4, 2)) is True  # 0.1 m overlap
    assert overlap1(ego, (4.0, 0, 0, 4, 2)) is True  # bumpers touch: touching counts
    assert overlap1(ego, (0, 2.0, 0, 4, 2)) is True  # sides touch
    assert overlap1(ego, (0, 2.01, 0, 4, 2)) is False
    assert overlap1(ego, (4.01, 2.01, 0, 4, 2)) is False  # diagonal neighbour


def test_obb_rotated_corner_touching_a_side():
    ego = (0, 0, 0, 4, 2)
    r = math.sqrt(2.0)  # a 2x2 square turned 45 degrees reaches r from its centre along x
    assert overlap1(ego, (2 + r - 1e-6, 0, math.pi / 4, 2, 2)) is True
    assert overlap1(ego, (2 + r + 1e-6, 0, math.pi / 4, 2, 2)) is False
    # the same with the rotated box as the ego (axes of both boxes must be tried)
    assert overlap1((2 + r - 1e-6, 0, math.pi / 4, 2, 2), ego) is True
    assert overlap1((2 + r + 1e-6, 0, math.pi / 4, 2, 2), ego) is False


def test_obb_separated_only_along_a_rotated_axis():
    """Axis-aligned bounding boxes overlap, but a diagonal axis separates the boxes."""
    diamond = (0, 0, math.pi / 4, 2, 2)
    square = (1.8, 1.8, 0, 2, 2)
    assert overlap1(diamond, square) is False  # separated along the diamond's own axis
    assert overlap1(square, diamond) is False  # ... found when the square is the ego too
    assert overlap1(diamond, (1.6, 1.6, 0, 2, 2)) is True


def test_obb_yaw_of_pi_is_the_same_box():
    assert overlap1((0, 0, math.pi, 4, 2), (4.5, 0, 0, 4, 2)) is False
    assert overlap1((0, 0, math.pi, 4, 2), (3.9, 0, -math.pi, 4, 2)) is True


def test_obb_vectorised_and_empty():
    poses = np.array([[4.5, 0, 0], [3.9, 0, 0], [0, 5, 1.0], [0, 0, 2.0]])
    out = g.obb_overlap((0, 0, 0), 4, 2, poses, np.full(4, 4.0), np.full(4, 2.0))
    assert out.dtype == bool and out.tolist() == [False, True, False, True]
    assert g.obb_overlap((0, 0, 0), 4, 2, np.zeros((0, 3)), np.zeros(0), np.zeros(0)).shape == (0,)


def _polygons_intersect(p, q):
    """Reference test for convex polygons: an edge pair crosses or one contains a corner of the other."""
    def inside(pt, poly):
        s = []
        for i in range(4):
            e, d = poly[(i + 1) % 4] - poly[i], pt - poly[i]
            s.append(e[0] * d[1] - e[1] * d[0])
        return all(x >= 0 for x in s) or all(x <= 0 for x in s)

    for i in range(4):
        hit = g.segments_intersect(p[i], p[(i + 1) % 4], q, np.roll(q, -1, axis=0))
        if hit.any():
            return True
    return inside(p[0], q) or inside(q[0], p)


def test_obb_agrees_with_a_polygon_reference_on_random_boxes():
    rng = np.random.default_rng(0)
    n = 400
    poses = np.column_stack([rng.uniform(-6, 6, n), rng.uniform(-6, 6, n), rng.uniform(-np.pi, np.pi, n)])
    lengths, widths = rng.uniform(1, 6, n), rng.uniform(0.5, 3, n)
    ego = (0.3, -0.2, 0.7)
    got = g.obb_overlap(ego, 4.5, 1.8, poses, lengths, widths)
    ego_c = g.box_corners(np.array([ego]), 4.5, 1.8)[0]
    others = g.box_corners(poses, lengths, widths)
    want = np.array([_polygons_intersect(ego_c, others[i]) for i in range(n)])
    assert 50 < want.sum() < n - 50  # both outcomes well represented
    assert np.array_equal(got, want)


def test_box_corners_order_and_size():
    c = g.box_corners(np.array([[1.0, 2.0, math.pi / 2]]), 4.0, 2.0)[0]  # heading north
    # front-left, front-right, rear-right, rear-left
    assert np.allclose(c, [[0.0, 4.0], [2.0, 4.0], [2.0, 0.0], [0.0, 0.0]])


# ---- conventions --------------------------------------------------------------------------

@pytest.mark.parametrize("angle,yaw", [(0.0, math.pi / 2), (90.0, 0.0), (180.0, -math.pi / 2), (270.0, -math.pi)])
def test_sumo_angle_and_yaw(angle, yaw):
    assert math.isclose(float(g.wrap_angle(g.yaw_from_sumo_angle(angle) - yaw)), 0.0, abs_tol=1e-12)
    assert math.isclose(g.sumo_angle_from_yaw(yaw), angle % 360.0, abs_tol=1e-9)


def test_front_and_centre_are_inverse():
    rng = np.random.default_rng(1)
    xy, yaw, length = rng.normal(size=(5, 2)) * 50, rng.uniform(-3, 3, 5), rng.uniform(3, 6, 5)
    front = g.front_from_centre(xy, yaw, length)
    assert np.allclose(np.linalg.norm(front - xy, axis=1), length / 2)
    assert np.allclose(g.centre_from_front(front, yaw, length), xy)
    # the front is ahead: heading east, the front has the larger x
    assert g.front_from_centre(np.array([0.0, 0.0]), 0.0, 4.0)[0] == pytest.approx(2.0)


def test_segments_intersect():
    a = np.array([[0.0, -1.0], [5.0, -1.0], [0.0, 1.0], [0.5, 2.0]])
    b = np.array([[0.0, 1.0], [5.0, 1.0], [2.0, 1.0], [0.5, 0.01]])
    got = g.segments_intersect(np.array([-1.0, 0.0]), np.array([1.0, 0.0]), a, b)
    # crosses the vertical one; misses the one ahead; parallel above; stops just short
    assert got.tolist() == [True, False, False, False]
    # touching an end point counts
    assert g.segments_intersect(np.array([0.0, 0.0]), np.array([1.0, 0.0]), np.array([[1.0, -1.0]]), np.array([[1.0, 1.0]]))[0]


def test_polyline_project_and_point_at():
    pl = g.Polyline([[0, 0], [10, 0], [10, 10], [10, 10]])  # duplicate point dropped
    assert pl.length == pytest.approx(20.0) and len(pl.points) == 3
    d, s, i = pl.project(np.array([5.0, 2.0]))
    assert (d, s, i) == (pytest.approx(2.0), pytest.approx(5.0), 0)
    d, s, i = pl.project(np.array([12.0, 4.0]))
    assert (d, s, i) == (pytest.approx(2.0), pytest.approx(14.0), 1)
    p, yaw = pl.point_at(15.0)
    assert np.allclose(p, [10, 5]) and yaw == pytest.approx(math.pi / 2)
    p, _ = pl.point_at(99.0)
    assert np.allclose(p, [10, 10])
    with pytest.raises(ValueError):
        g.Polyline([[1, 1], [1, 1]])


def test_offset_polyline_is_left_of_travel():
    out = g.offset_polyline(np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]]), 1.0)
    assert np.allclose(out[0], [0, 1]) and np.allclose(out[-1], [9, 10])
    assert np.allclose(out[1], [9, 1])  # mitre of the inner corner


# ---- ego kinematics -----------------------------------------------------------------------

def test_action_table_layout():
    cfg = EgoConfig()
    full = action_table(cfg, "full")
    assert full.shape == (9, 2)
    assert full[4].tolist() == [0.0, 0.0]
    assert full[1].tolist() == [-0.3, 0.0] and full[7].tolist() == [0.3, 0.0]
    assert full[3].tolist() == [0.0, -0.15] and full[5].tolist() == [0.0, 0.15]
    speed = action_table(cfg, "speed")
    assert speed.shape == (3, 2) and speed[:, 0].tolist() == [-0.3, 0.0, 0.3] and np.isnan(speed[:, 1]).all()
    with pytest.raises(ValueError, match="control"):
        action_table(cfg, "steer")


def test_bicycle_straight_accel_and_brake():
    cfg = EgoConfig()
    s = EgoState(0.0, 0.0, math.pi / 2, 10.0)
    n = step_bicycle(cfg, s, 0.3, 0.0, 0.1)
    assert n.speed == pytest.approx(10.0 + 0.9 * 0.1)
    assert n.accel == pytest.approx(0.9)
    assert n.x == pytest.approx(0.0, abs=1e-12) and n.y == pytest.approx(0.1 * (10 + 10.09) / 2)
    assert n.lateral_accel == 0.0 and n.yaw == pytest.approx(math.pi / 2)
    b = step_bicycle(cfg, s, -0.3, 0.0, 0.1)
    assert b.speed == pytest.approx(10.0 - 2.4 * 0.1)
    # braking never reverses; coasting at standstill stays still
    z = EgoState(0.0, 0.0, 0.0, 0.1)
    for _ in range(5):
        z = step_bicycle(cfg, z, -1.0, 0.0, 0.1)
    assert z.speed == 0.0 and z.x >= 0.0
    assert step_bicycle(cfg, EgoState(0, 0, 0, 0.0), 0.0, 0.0, 0.1).speed == 0.0
    # hard speed cap
    fast = EgoState(0, 0, 0, cfg.max_speed)
    assert step_bicycle(cfg, fast, 1.0, 0.0, 0.1).speed == cfg.max_speed


def test_bicycle_turns_left_on_positive_steer_with_the_model_yaw_rate():
    cfg = EgoConfig()
    s = EgoState(0.0, 0.0, 0.0, 8.0)
    n = step_bicycle(cfg, s, 0.0, 0.15, 0.1)
    delta = 0.15 * math.radians(cfg.max_steer_deg)
    beta = math.atan(0.5 * math.tan(delta))
    v = 0.5 * (8.0 + n.speed)
    rate = v * math.cos(beta) * math.tan(delta) / cfg.wheelbase_m
    assert n.yaw == pytest.approx(rate * 0.1)
    assert n.y > 0 and n.lateral_accel == pytest.approx(v * rate)
    r = step_bicycle(cfg, s, 0.0, -0.15, 0.1)
    assert r.yaw == pytest.approx(-n.yaw) and r.y == pytest.approx(-n.y)


def test_pure_pursuit_steers_towards_the_path():
    cfg = EgoConfig()
    path = g.Polyline([[0, 0], [100, 0]])
    assert pure_pursuit(cfg, EgoState(10.0, 0.0, 0.0, 5.0), path) == pytest.approx(0.0, abs=1e-9)
    assert pure_pursuit(cfg, EgoState(10.0, -1.0, 0.0, 5.0), path) > 0  # right of the path: steer left
    assert pure_pursuit(cfg, EgoState(10.0, 1.0, 0.0, 5.0), path) < 0
    assert -1.0 <= pure_pursuit(cfg, EgoState(10.0, 30.0, math.pi, 5.0), path) <= 1.0
