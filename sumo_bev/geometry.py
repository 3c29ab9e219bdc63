"""Plane geometry shared by the bridge, the rasteriser and the event detectors, and
:class:`Boxes`, the oriented vehicle boxes they pass between them.

Conventions (used everywhere in sumo_bev):
- World frame: SUMO's network coordinates, x east, y north, metres.
- Yaw: radians, counter-clockwise from +x (east). SUMO's angle is degrees clockwise from
  north; :func:`yaw_from_sumo_angle` / :func:`sumo_angle_from_yaw` convert.
- A vehicle pose is its *centre* (x, y, yaw). SUMO reports the centre of the front bumper;
  :func:`centre_from_front` converts once, right after a query.
- Ego frame: origin at the ego centre, x forward, y left, metres.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


def yaw_from_sumo_angle(angle_deg):
    """SUMO angle (degrees clockwise from north) -> yaw (radians CCW from east)."""
    return np.radians(90.0 - np.asarray(angle_deg, dtype=np.float64))


def sumo_angle_from_yaw(yaw):
    """Yaw (radians CCW from east) -> SUMO angle in degrees clockwise from north, [0, 360)."""
    return float((90.0 - math.degrees(yaw)) % 360.0)


def centre_from_front(front_xy, yaw, length):
    """Centre of a vehicle from its front-bumper point (arrays broadcast: (N,2), (N,), (N,))."""
    front_xy = np.asarray(front_xy, dtype=np.float64)
    half = 0.5 * np.asarray(length, dtype=np.float64)
    return front_xy - np.stack([np.cos(yaw) * half, np.sin(yaw) * half], axis=-1)


def front_from_centre(centre_xy, yaw, length):
    """Front-bumper point from a vehicle's centre (inverse of :func:`centre_from_front`)."""
    centre_xy = np.asarray(centre_xy, dtype=np.float64)
    half = 0.5 * np.asarray(length, dtype=np.float64)
    return centre_xy + np.stack([np.cos(yaw) * half, np.sin(yaw) * half], axis=-1)


def wrap_angle(a):
    """Wrap radians to (-pi, pi]."""
    return (np.asarray(a) + np.pi) % (2.0 * np.pi) - np.pi


_SX = np.array([1.0, 1.0, -1.0, -1.0])
_SY = np.array([1.0, -1.0, -1.0, 1.0])


def box_corners(poses, length, width):
    """Corners of oriented boxes, world frame.

    poses: (N,3) centre x, y, yaw; length, width: (N,) or scalars, metres.
    Returns (N,4,2): front-left, front-right, rear-right, rear-left.
    """
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
    c, s = np.cos(poses[:, 2:3]), np.sin(poses[:, 2:3])
    fx = (0.5 * np.asarray(length, dtype=np.float64)).reshape(-1, 1) * _SX  # forward offsets (N,4)
    ly = (0.5 * np.asarray(width, dtype=np.float64)).reshape(-1, 1) * _SY   # left offsets (N,4)
    out = np.empty((len(poses), 4, 2))
    out[:, :, 0] = poses[:, 0:1] + fx * c - ly * s
    out[:, :, 1] = poses[:, 1:2] + fx * s + ly * c
    return out


@dataclass
class Boxes:
    """Oriented boxes at one time: centres (N,3) x, y, yaw (world frame) and sizes (N,) in metres."""

    poses: np.ndarray
    length: np.ndarray
    width: np.ndarray

    @staticmethod
    def empty() -> "Boxes":
        return Boxes(np.zeros((0, 3)), np.zeros(0), np.zeros(0))

    def __len__(self):
        return len(self.poses)

    def shrunk_corners(self, shrink: float) -> np.ndarray:
        """(N,4,2) world corners of the boxes made `shrink` m shorter and narrower (cached per value)."""
        cache = self.__dict__.setdefault("_corners", {})
        c = cache.get(shrink)
        if c is None:
            c = cache[shrink] = box_corners(self.poses, np.maximum(self.length - shrink, 0.5 * shrink),
                                            np.maximum(self.width - shrink, 0.5 * shrink))
        return c


def obb_overlap(ego_pose, ego_length, ego_width, poses, lengths, widths):
    """Separating-axis test of one oriented box against N others.

    Returns a bool array (N,): True where the boxes overlap (touching counts).
    """
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
    if len(poses) == 0:
        return np.zeros(0, dtype=bool)
    ego = box_corners(np.asarray(ego_pose, dtype=np.float64)[None], ego_length, ego_width)[0]  # (4,2)
    others = box_corners(poses, lengths, widths)  # (N,4,2)
    ey = float(ego_pose[2])
    c, s = np.cos(poses[:, 2]), np.sin(poses[:, 2])
    axes = np.empty((len(poses), 4, 2))  # ego's two axes, then each other box's two
    axes[:, 0] = (math.cos(ey), math.sin(ey))
    axes[:, 1] = (-math.sin(ey), math.cos(ey))
    axes[:, 2, 0], axes[:, 2, 1] = c, s
    axes[:, 3, 0], axes[:, 3, 1] = -s, c
    pe = axes @ ego.T  # (N, 4 axes, 4 corners)
    po = axes @ others.transpose(0, 2, 1)
    separated = (pe.max(-1) < po.min(-1)) | (po.max(-1) < pe.min(-1))
    return ~separated.any(axis=1)


def segments_intersect(p0, p1, a, b):
    """Whether segment p0->p1 crosses each segment a[i]->b[i] (proper or touching).

    p0, p1: (2,); a, b: (M,2). Returns bool (M,).
    """
    p0 = np.asarray(p0, dtype=np.float64)
    p1 = np.asarray(p1, dtype=np.float64)
    d = p1 - p0
    e = b - a
    denom = d[0] * e[:, 1] - d[1] * e[:, 0]
    diff = a - p0
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (diff[:, 0] * e[:, 1] - diff[:, 1] * e[:, 0]) / denom
        u = (diff[:, 0] * d[1] - diff[:, 1] * d[0]) / denom
    ok = np.abs(denom) > 1e-12
    return ok & (t >= 0.0) & (t <= 1.0) & (u >= 0.0) & (u <= 1.0)


def offset_polyline(points, offset):
    """Polyline shifted sideways by `offset` metres (positive = left of travel direction).

    Uses the mitre of neighbouring segment normals at inner vertices.
    """
    pts = np.asarray(points, dtype=np.float64)
    if len(pts) < 2:
        return pts.copy()
    seg = np.diff(pts, axis=0)
    seg_len = np.linalg.norm(seg, axis=1, keepdims=True)
    seg_len[seg_len < 1e-9] = 1e-9
    nrm = np.stack([-seg[:, 1], seg[:, 0]], axis=1) / seg_len  # left normals
    vn = np.empty_like(pts)
    vn[0], vn[-1] = nrm[0], nrm[-1]
    if len(pts) > 2:
        m = nrm[:-1] + nrm[1:]
        mlen = np.linalg.norm(m, axis=1, keepdims=True)
        mlen[mlen < 1e-9] = 1e-9
        m = m / mlen
        cos_half = np.sum(m * nrm[1:], axis=1, keepdims=True).clip(0.3, 1.0)  # cap the mitre
        vn[1:-1] = m / cos_half
    return pts + offset * vn


class Polyline:
    """A path in the world frame with arc length, for projection queries (metres)."""

    def __init__(self, points):
        pts = np.asarray(points, dtype=np.float64)
        keep = np.ones(len(pts), dtype=bool)
        keep[1:] = np.linalg.norm(np.diff(pts, axis=0), axis=1) > 1e-6
        self.points = pts[keep]
        if len(self.points) < 2:
            raise ValueError("a polyline needs at least two distinct points")
        self.seg_start = self.points[:-1]
        self.seg_vec = np.diff(self.points, axis=0)
        self.seg_len = np.linalg.norm(self.seg_vec, axis=1)
        self.cum = np.concatenate([[0.0], np.cumsum(self.seg_len)])
        self.length = float(self.cum[-1])

    def project(self, xy, hint: int | None = None, window: int = 12):
        """(distance to the path, arc length of the closest point, segment index) of a point.

        With `hint` (a segment index from a previous call) only segments hint-window ..
        hint+window are searched, unless the point is farther than 5 m from all of them.
        """
        p = np.asarray(xy, dtype=np.float64).reshape(2)
        if hint is not None and len(self.seg_len) > 2 * window:
            a = max(0, hint - window)
            d, s, i = self._project(p, a, min(len(self.seg_len), hint + window + 1))
            if d <= 5.0:
                return d, s, i
        return self._project(p, 0, len(self.seg_len))

    def _project(self, p, a: int, b: int):
        st, vec, ln = self.seg_start[a:b], self.seg_vec[a:b], self.seg_len[a:b]
        rel = p - st
        t = np.clip((rel[:, 0] * vec[:, 0] + rel[:, 1] * vec[:, 1]) / (ln * ln), 0.0, 1.0)
        dx = st[:, 0] + t * vec[:, 0] - p[0]
        dy = st[:, 1] + t * vec[:, 1] - p[1]
        d2 = dx * dx + dy * dy
        i = int(np.argmin(d2))
        return math.sqrt(d2[i]), float(self.cum[a + i] + t[i] * ln[i]), a + i

    def project_many(self, pts: np.ndarray, s_lo: float, s_hi: float):
        """(distance to the line, arc length) of points (N, 2) in metres, searching the segments between arc lengths s_lo..s_hi."""
        a = max(0, int(np.searchsorted(self.cum, s_lo, side="right")) - 1)
        b = min(len(self.seg_len), int(np.searchsorted(self.cum, s_hi, side="left")) + 1)
        st, vec, ln = self.seg_start[a:b], self.seg_vec[a:b], self.seg_len[a:b]
        rel = pts[:, None, :] - st[None]
        t = np.clip((rel * vec[None]).sum(-1) / (ln * ln)[None], 0.0, 1.0)
        near = st[None] + t[..., None] * vec[None]
        d2 = ((near - pts[:, None, :]) ** 2).sum(-1)
        i = np.argmin(d2, axis=1)
        rows = np.arange(len(pts))
        return np.sqrt(d2[rows, i]), self.cum[a + i] + t[rows, i] * ln[i]

    def point_at(self, s):
        """World point and heading (yaw) at arc length s (clamped to the path)."""
        s = min(max(float(s), 0.0), self.length)
        i = int(np.searchsorted(self.cum, s, side="right") - 1)
        i = min(max(i, 0), len(self.seg_len) - 1)
        t = (s - self.cum[i]) / self.seg_len[i]
        p = self.seg_start[i] + t * self.seg_vec[i]
        return p, math.atan2(self.seg_vec[i, 1], self.seg_vec[i, 0])
