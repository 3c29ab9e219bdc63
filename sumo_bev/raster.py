"""Ego-centred BEV rasteriser (channels and extents: README, *Observation*), in the style of CARLA-Roach's renderer.

The static layers (road, lane lines, lane centres) are pre-rendered once per network in
world coordinates at half the BEV pixel size; each frame warps the ego's window out of
that image with one ``cv2.warpAffine`` and draws the dynamic layers (route, vehicles,
histories, signals) with vectorised corner maths, one ``cv2.fillPoly`` call per time frame.

Pixel convention: pixel (row r, column c) covers [c, c+1) x [r, r+1) in continuous image
coordinates. The ego centre sits at column ``side_m / mpp`` and row ``ahead_m / mpp``
(32, 48 for the 64x64 default: the top-left corner of pixel (48, 32)); the ego heads up
(towards row 0) and its left is towards column 0.
"""
from __future__ import annotations

import math
from functools import lru_cache

import cv2
import numpy as np

from .channels import CHANNELS, INDEX, TL_CHANNEL
from .config import BEVConfig
from .geometry import Boxes, box_corners
from .netmap import DEFAULT_VCLASS, NetMap
from .region import static_window

SHIFT = 4  # sub-pixel bits for cv2 drawing
SCALE = float(1 << SHIFT)
MAX_STATIC_PIXELS = 60_000_000
"""Largest static map (pixels) a network may need; beyond it the BEV must be coarser."""
STATIC_MARGIN_M = 5.0
"""Metres of static map beyond the farthest point of the BEV window (its radius) around the net."""
STATIC_LINE_PX = 2
"""Lane line and lane centre thickness in static-map pixels (half a BEV pixel each: one BEV pixel)."""
CULL_MARGIN_M = 8.0
"""Metres beyond the window radius within which a vehicle centre may still reach into the window."""
ROUTE_THICKNESS_M = 3.2
"""Width of the drawn route, metres (about a lane)."""
SIGNAL_THICKNESS_M = 1.0
"""Width of a drawn signal path, metres (at least one pixel); stop lines get one pixel more."""
HISTORY_FADE_MIN = 96
"""Intensity of the oldest history frame; the newest is 255."""
SIGNAL_CACHE_SIZE = 1024
"""Signal-state combinations whose drawing lists are cached before the cache is cleared."""


class StaticMap:
    """Road, lane lines and lane centres of the lanes `vclass` may use, rendered once in world coordinates.

    Covers the net grown by `margin_m`, or only the ego's `reach` when the net is large (see region.py).

    Image (Hs, Ws, 3) uint8; pixel (v, u) covers world x in [x0 + u*mpp, x0 + (u+1)*mpp),
    y in (y1 - (v+1)*mpp, y1 - v*mpp] (north up).
    """

    def __init__(self, nm: NetMap, mpp: float, margin_m: float, vclass: str = DEFAULT_VCLASS, reach=None):
        self.x0, self.y1, w, h = static_window(nm.bounds, mpp, margin_m, reach)
        if w * h > MAX_STATIC_PIXELS:
            raise ValueError(f"network {nm.net_file.name}: a {w}x{h} static map of the area the ego can reach at "
                             f"{mpp:.3f} m/px is too large; use a coarser BEV (fewer pixels per metre) or shorter routes")
        self.mpp = mpp
        self.image = np.zeros((h, w, 3), dtype=np.uint8)
        road = np.zeros((h, w), np.uint8)
        lines = np.zeros((h, w), np.uint8)
        centres = np.zeros((h, w), np.uint8)
        for quad in nm.lane_polygons(vclass=vclass):
            cv2.fillConvexPoly(road, self._px(quad), 255, cv2.LINE_AA, SHIFT)
        for poly in nm.junction_polygons(vclass):
            cv2.fillPoly(road, [self._px(poly)], 255, cv2.LINE_AA, SHIFT)
        cv2.polylines(lines, [self._px(p) for p in nm.lane_boundaries(vclass)], False, 255, STATIC_LINE_PX, cv2.LINE_AA, SHIFT)
        cv2.polylines(centres, [self._px(p) for p in nm.lane_centres(vclass)], False, 255, STATIC_LINE_PX, cv2.LINE_AA, SHIFT)
        self.image[..., 0], self.image[..., 1], self.image[..., 2] = road, lines, centres
        self.road = road

    def _px(self, pts) -> np.ndarray:
        pts = np.asarray(pts, dtype=np.float64)
        u = (pts[:, 0] - self.x0) / self.mpp - 0.5
        v = (self.y1 - pts[:, 1]) / self.mpp - 0.5
        return np.round(np.stack([u, v], -1) * SCALE).astype(np.int32)

    def world_to_continuous(self) -> np.ndarray:
        """3x3 affine: world (x, y, 1) -> continuous static-image coordinates (u, v, 1)."""
        return np.array([[1 / self.mpp, 0, -self.x0 / self.mpp], [0, -1 / self.mpp, self.y1 / self.mpp], [0, 0, 1]])

    def on_road(self, x: float, y: float) -> bool:
        """Whether world point (x, y) lies on the drivable area (lanes or junctions)."""
        u = int((x - self.x0) / self.mpp)
        v = int((self.y1 - y) / self.mpp)
        h, w = self.road.shape
        return 0 <= u < w and 0 <= v < h and self.road[v, u] >= 128


@lru_cache(maxsize=8)
def static_map(net_file: str, mpp: float, margin_m: float, vclass: str = DEFAULT_VCLASS, reach=None) -> StaticMap:
    return StaticMap(NetMap.load(net_file), mpp, margin_m, vclass, reach)


class BEVRenderer:
    """Renders (11, H, W) uint8 BEV tensors around the ego for one network."""

    def __init__(self, cfg: BEVConfig, nm: NetMap, vclass: str = DEFAULT_VCLASS, reach=None):
        """vclass: the ego's vehicle class (its lanes are drawn); reach: world box the ego can go to (region.py)."""
        self.cfg = cfg
        self.nm = nm
        self.H, self.W = cfg.height, cfg.width
        self.mpp = cfg.metres_per_pixel
        radius = math.hypot(max(cfg.ahead_m, cfg.behind_m), cfg.side_m)
        self.cull_radius = radius + CULL_MARGIN_M  # metres: a vehicle centre farther cannot touch the window
        self.static = static_map(str(nm.net_file), self.mpp / 2.0, radius + STATIC_MARGIN_M, vclass, reach)
        self._w2s = self.static.world_to_continuous()
        # signal links: path through the junction and stop line, flattened for one transform per frame
        stop_of_lane = {ln: i for i, ln in enumerate(nm.stop_lanes)}
        pieces, self._tl_path_sl, self._tl_stop_sl, n = [], [], [], 0
        links = [ln for ln in nm.tls_links if nm.lanes[ln.from_lane].allows(vclass)]   # signals for the ego's class
        for link in links:
            k = stop_of_lane[link.from_lane]
            for part, slices in ((link.path, self._tl_path_sl), (np.stack([nm.stop_a[k], nm.stop_b[k]]), self._tl_stop_sl)):
                pieces.append(part)
                slices.append(slice(n, n + len(part)))
                n += len(part)
        self._tl_pts = np.concatenate(pieces) if pieces else np.zeros((0, 2))
        self._tl_cache: dict = {}
        self._tl_index = {tls: [] for tls in nm.tls_ids}
        for k, link in enumerate(links):
            self._tl_index[link.tls].append((k, link.index))
        self.tl_thickness = max(1, int(round(SIGNAL_THICKNESS_M / self.mpp)))
        self.route_thickness_m = ROUTE_THICKNESS_M
        self._ego_cache: dict = {}

    # ---- transforms -------------------------------------------------------------
    def world_to_pixel(self, ego_pose) -> np.ndarray:
        """2x3 affine: world (x, y) -> continuous BEV pixel coordinates (col, row)."""
        ex, ey, yaw = float(ego_pose[0]), float(ego_pose[1]), float(ego_pose[2])
        c, s, m = math.cos(yaw), math.sin(yaw), self.mpp
        return np.array([[s / m, -c / m, self.cfg.side_m / m + (-s * ex + c * ey) / m],
                         [-c / m, -s / m, self.cfg.ahead_m / m + (c * ex + s * ey) / m]])

    def pixel_to_world(self, ego_pose) -> np.ndarray:
        """3x3 affine: continuous BEV pixel (col, row, 1) -> world (x, y, 1); inverse of world_to_pixel."""
        ex, ey, yaw = float(ego_pose[0]), float(ego_pose[1]), float(ego_pose[2])
        c, s, m = math.cos(yaw), math.sin(yaw), self.mpp
        # x_fwd = ahead - row*m, y_left = side - col*m; world = ego + x_fwd*(c, s) + y_left*(-s, c)
        a, sd = self.cfg.ahead_m, self.cfg.side_m
        return np.array([[s * m, -c * m, ex + a * c - sd * s],
                         [-c * m, -s * m, ey + a * s + sd * c],
                         [0.0, 0.0, 1.0]])

    def pixel_of(self, ego_pose, xy) -> np.ndarray:
        """Continuous (col, row) of world points (N,2) in the BEV of `ego_pose`."""
        A = self.world_to_pixel(ego_pose)
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        return xy @ A[:, :2].T + A[:, 2]

    def _draw_pts(self, A, pts) -> np.ndarray:
        """World points (..., 2) -> int32 cv2 coordinates (pixel centres, SHIFT bits)."""
        pts = np.asarray(pts)
        p = pts.reshape(-1, 2) @ (A[:, :2].T * SCALE) + (A[:, 2] - 0.5) * SCALE
        return np.rint(p, out=p).astype(np.int32).reshape(pts.shape)

    def _boxes(self, img, A, boxes: Boxes, value: int):
        self._box_groups(A, [(img, value, boxes)], None)

    def _box_groups(self, A, groups, centre):
        """Draw groups of boxes [(image, value, Boxes)], in order, one fillPoly per group.

        Corners of all groups are computed and transformed in one go; boxes farther than
        the cull radius from `centre` (world xy; None = no culling) are skipped.
        """
        groups = [g for g in groups if len(g[2])]
        if not groups:
            return
        # fillPoly lights every pixel an edge touches: shrink by one pixel (half each side) so the
        # drawn area matches the box's true area. World corners are cached on the Boxes, so
        # history frames cost only their transform.
        shrink = self.mpp
        corners = np.concatenate([g[2].shrunk_corners(shrink) for g in groups])
        owner = np.repeat(np.arange(len(groups)), [len(g[2]) for g in groups])
        if centre is not None:  # square cull around the centre on one corner of each box
            R = self.cull_radius
            keep = (np.abs(corners[:, 0, 0] - centre[0]) < R) & (np.abs(corners[:, 0, 1] - centre[1]) < R)
            corners, owner = corners[keep], owner[keep]
            if len(owner) == 0:
                return
        pts = self._draw_pts(A, corners)
        # keep only boxes that reach into the window (the square cull above keeps ~4x too many)
        lo, hi_x, hi_y = -SCALE, (self.W + 1) * SCALE, (self.H + 1) * SCALE
        x, y = pts[:, :, 0], pts[:, :, 1]
        vis = (x.max(1) >= lo) & (x.min(1) <= hi_x) & (y.max(1) >= lo) & (y.min(1) <= hi_y)
        if not vis.all():
            pts, owner = pts[vis], owner[vis]
        bounds = np.searchsorted(owner, np.arange(len(groups) + 1))
        for k, (img, value, _) in enumerate(groups):
            if bounds[k + 1] > bounds[k]:
                cv2.fillPoly(img, pts[bounds[k]:bounds[k + 1]], int(value), cv2.LINE_8, SHIFT)

    # ---- frame --------------------------------------------------------------------
    def render(self, ego_pose, ego_size, others: Boxes, others_history: list[Boxes], ego_history: np.ndarray,
               route_xy: np.ndarray | None, tls_states: dict[str, str], out: np.ndarray | None = None) -> np.ndarray:
        """The (11, H, W) uint8 BEV.

        ego_pose: (3,) world centre pose; ego_size: (length, width) m; others: vehicles now;
        others_history: vehicles at past times, oldest first, excluding now (one entry per
        history frame to draw); ego_history: (K,3) ego poses or K one-box Boxes, oldest first,
        excluding now;
        route_xy: (M,2) route centre line; tls_states: signal id -> state string.
        """
        H, W = self.H, self.W
        if out is None:
            out = np.zeros((len(CHANNELS), H, W), dtype=np.uint8)
        else:
            out[3:] = 0
        A = self.world_to_pixel(ego_pose)
        # static: dst pixel index -> continuous (+0.5) -> world -> static continuous -> static index (-0.5)
        M = self._w2s @ self.pixel_to_world(ego_pose)
        M[:2, 2] += M[:2, 0] * 0.5 + M[:2, 1] * 0.5 - 0.5
        warped = cv2.warpAffine(self.static.image, M[:2], (W, H), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                                borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        out[0:3] = warped.transpose(2, 0, 1)
        xy = ego_pose[:2]
        # route
        if route_xy is not None and len(route_xy) >= 2:
            th = max(1, int(round(self.route_thickness_m / self.mpp)))
            cv2.polylines(out[INDEX["route"]], [self._draw_pts(A, route_xy)], False, 255, th, cv2.LINE_8, SHIFT)
        # other vehicles before and now, the ego before (the ego now is constant in its own frame)
        L, Wd = float(ego_size[0]), float(ego_size[1])
        hist_img, eh_img = out[INDEX["vehicles_history"]], out[INDEX["ego_history"]]
        n_hist, K = len(others_history), len(ego_history)
        groups = [(hist_img, history_level(k, n_hist), past) for k, past in enumerate(others_history)]
        groups.append((out[INDEX["vehicles"]], 255, others))
        if K and isinstance(ego_history[0], Boxes):  # already boxes (their corners cached across frames)
            groups += [(eh_img, history_level(k, K), b) for k, b in enumerate(ego_history)]
        elif K:
            eh = Boxes(np.asarray(ego_history, dtype=np.float64).reshape(-1, 3), np.full(K, L), np.full(K, Wd))
            corners = eh.shrunk_corners(self.mpp)
            for k in range(K):
                b = Boxes(eh.poses[k:k + 1], eh.length[k:k + 1], eh.width[k:k + 1])
                b.__dict__["_corners"] = {self.mpp: corners[k:k + 1]}
                groups.append((eh_img, history_level(k, K), b))
        self._box_groups(A, groups, xy)
        key = (L, Wd)
        if key not in self._ego_cache:
            img = np.zeros((H, W), np.uint8)
            self._boxes(img, self.world_to_pixel((0.0, 0.0, 0.0)), Boxes(np.zeros((1, 3)), np.array([L]), np.array([Wd])), 255)
            self._ego_cache[key] = img
        out[INDEX["ego"]] = self._ego_cache[key]
        # signals: every controlled link, in its state's channel (cv2 clips what is off-window)
        if len(self._tl_pts) and tls_states:
            lists = self._tl_lists(tls_states)
            if lists:
                pts = self._draw_pts(A, self._tl_pts)
                for ch, (paths, stops) in lists.items():
                    img = out[INDEX[ch]]
                    cv2.polylines(img, [pts[sl] for sl in paths], False, 255, self.tl_thickness, cv2.LINE_8, SHIFT)
                    cv2.polylines(img, [pts[sl] for sl in stops], False, 255, self.tl_thickness + 1, cv2.LINE_8, SHIFT)
        return out

    def _tl_lists(self, tls_states: dict[str, str]) -> dict:
        """Channel -> (path slices, stop-line slices) of the links in that colour; cached per signal state."""
        key = tuple(tls_states.get(t) for t in self._tl_index)
        hit = self._tl_cache.get(key)
        if hit is not None:
            return hit
        lists: dict = {}
        for tls, links in self._tl_index.items():
            state = tls_states.get(tls)
            if state is None:
                continue
            for k, idx in links:
                ch = TL_CHANNEL.get(state[idx]) if idx < len(state) else None
                if ch is not None:
                    paths, stops = lists.setdefault(ch, ([], []))
                    paths.append(self._tl_path_sl[k])
                    stops.append(self._tl_stop_sl[k])
        if len(self._tl_cache) > SIGNAL_CACHE_SIZE:
            self._tl_cache.clear()
        self._tl_cache[key] = lists
        return lists

    def footprints(self, ego_pose, frames: list[Boxes]) -> np.ndarray:
        """(H, W) uint8 mask (0/255) of the boxes of every frame, in the frame of `ego_pose`.

        Used for the plan mask (the ego's future poses) and the pred mask (other vehicles'
        future poses); one fillPoly call per frame so overlapping boxes never cancel.
        """
        img = np.zeros((self.H, self.W), np.uint8)
        self._box_groups(self.world_to_pixel(ego_pose), [(img, 255, f) for f in frames], np.asarray(ego_pose[:2]))
        return img


def history_level(k: int, n: int) -> int:
    """Intensity of history frame k of n (oldest first): HISTORY_FADE_MIN for the oldest up to 255 for the newest."""
    if n <= 1:
        return 255
    return int(round(HISTORY_FADE_MIN + (255 - HISTORY_FADE_MIN) * k / (n - 1)))
