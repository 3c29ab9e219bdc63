"""The part of a network the static BEV map covers (world frame, metres).

A small net is drawn whole. A net whose whole static map would exceed
:data:`CROP_ABOVE_PIXELS` (a city extract of several km) is drawn only around where the ego
can go: the bounding box of its route centre lines (from every start spot to every goal spot) grown by
:data:`REACH_MARGIN_M` plus the BEV window radius. Beyond that box the map is empty: no
road is drawn and the ego counts as off-road there. The crop keeps the whole map's pixel
grid, so what is drawn is the same pixels either way. One static map is at most
``raster.MAX_STATIC_PIXELS`` pixels of 4 bytes (3 channels + the road mask).
"""
from __future__ import annotations

import math

import numpy as np

CROP_ABOVE_PIXELS = 60_000_000
"""Static maps up to this many pixels (raster.MAX_STATIC_PIXELS: every net that fitted before is drawn whole,
as before) cover the whole net; larger ones are cropped to the ego's reach."""
REACH_MARGIN_M = 150.0
"""Metres around the ego's routes (beyond the BEV radius) that a cropped static map still covers."""


def ego_span(nm, start, goal, vclass: str):
    """(route centre line, s of the start spot, s of the goal spot) of a start -> goal pair (s: metres along the
    line); None if the pair does not route for `vclass`."""
    edges = nm.shortest_route(start.edge, goal.edge, vclass)
    if not edges:
        return None
    line, lanes = nm.route_centreline(edges, vclass=vclass)
    s0 = line.project(nm.edge_point(lanes[0], start.pos)[0])[1]
    s1 = line.project(nm.edge_point(lanes[-1], goal.pos)[0])[1]
    return line, s0, s1


def ego_reach(nm, ego_spec, vclass: str) -> tuple[float, float, float, float] | None:
    """(xmin, ymin, xmax, ymax) of the route centre lines from every start spot to every goal spot (metres, jitter
    included); None if no pair routes."""
    pts = []
    for st in ego_spec.starts:
        for g in ego_spec.goals:
            span = ego_span(nm, st, g, vclass)
            if span is None:
                continue
            line, s0, s1 = span
            lo, hi = s0 - st.jitter, s1 + g.jitter
            inner = line.points[(line.cum > lo) & (line.cum < hi)]
            pts.append(np.vstack([line.point_at(max(lo, 0.0))[0][None], inner, line.point_at(min(hi, line.length))[0][None]]))
    return _box(pts)


def routes_reach(nm, routes: list[list[str]], vclass: str) -> tuple[float, float, float, float] | None:
    """(xmin, ymin, xmax, ymax) of the whole centre lines of edge routes (None for no routes)."""
    return _box([nm.route_centreline(edges, vclass=vclass)[0].points for edges in routes])


def _box(pts: list[np.ndarray]):
    if not pts:
        return None
    p = np.concatenate(pts)
    return float(p[:, 0].min()), float(p[:, 1].min()), float(p[:, 0].max()), float(p[:, 1].max())


def static_window(bounds, mpp: float, margin_m: float, reach=None) -> tuple[float, float, int, int]:
    """(x0, y1, width px, height px) of the static map: the net `bounds` grown by `margin_m`, cropped to
    `reach` grown by margin_m + REACH_MARGIN_M when the whole map exceeds CROP_ABOVE_PIXELS.

    x0: world x of the left edge, y1: world y of the top edge (north up), `mpp` metres per pixel;
    a crop starts a whole number of pixels from the uncropped origin.
    """
    xmin, ymin, xmax, ymax = bounds
    x0, y1 = xmin - margin_m, ymax + margin_m
    w = int(math.ceil((xmax - xmin + 2 * margin_m) / mpp))
    h = int(math.ceil((ymax - ymin + 2 * margin_m) / mpp))
    if reach is None or w * h <= CROP_ABOVE_PIXELS:
        return x0, y1, w, h
    m = margin_m + REACH_MARGIN_M
    c0 = max(0, int(math.floor((reach[0] - m - x0) / mpp)))
    c1 = min(w, int(math.ceil((reach[2] + m - x0) / mpp)))
    r0 = max(0, int(math.floor((y1 - (reach[3] + m)) / mpp)))
    r1 = min(h, int(math.ceil((y1 - (reach[1] - m)) / mpp)))
    return x0 + c0 * mpp, y1 - r0 * mpp, max(1, c1 - c0), max(1, r1 - r0)
