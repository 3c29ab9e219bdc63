"""Ground-truth events of the ego, computed in Python (not from SUMO's reports).

- collision: oriented-bounding-box (separating-axis) test of the ego against every
  vehicle near it, on lanes and inside junctions alike;
- red-light crossing: the ego's front-bumper movement segment in a step crosses a
  signal-controlled stop line while the link toward its next route edge is red;
- route distance and progress: the ego centre's distance to, and arc length along, the
  route centre line;
- goal: progress past the goal point while within `goal_tolerance_m` of the route;
- off-road: the ego centre is outside the drivable area (lanes and junctions);
- leader gap (:func:`leader_gap`): bumper gap to the nearest vehicle in the route corridor ahead.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .geometry import Boxes, Polyline, obb_overlap, segments_intersect
from .netmap import NetMap
from .raster import StaticMap


@dataclass
class Events:
    collision: bool = False
    collided_with: list[str] = field(default_factory=list)
    red_light: bool = False
    red_light_tls: list[str] = field(default_factory=list)
    yellow_light_tls: list[str] = field(default_factory=list)
    """Signals whose stop line the ego crossed on yellow (no penalty; counted for the outcome tables)."""
    route_distance: float = 0.0
    off_route: bool = False
    progress: float = 0.0
    goal_reached: bool = False
    off_road: bool = False

    def as_dict(self) -> dict:
        return {"collision": self.collision, "collided_with": list(self.collided_with), "red_light": self.red_light,
                "red_light_tls": list(self.red_light_tls),
                "yellow_light_tls": list(self.yellow_light_tls), "route_distance": self.route_distance,
                "off_route": self.off_route, "progress": self.progress, "goal_reached": self.goal_reached,
                "off_road": self.off_road}


def leader_gap(route: Polyline, s_ego: float, ego_length: float, others: Boxes, corridor_m: float = 1.9,
               look_ahead_m: float = 40.0) -> float:
    """Metres from the ego's front bumper to the rear of the nearest vehicle ahead whose centre lies
    within ``corridor_m`` of the route centre line (arc lengths along the route; inf if none within
    ``look_ahead_m``). s_ego: the ego centre's arc length on the route."""
    if len(others) == 0:
        return float("inf")
    p, _ = route.point_at(s_ego)
    pos = others.poses[:, :2]
    near = np.nonzero(np.hypot(pos[:, 0] - p[0], pos[:, 1] - p[1]) < look_ahead_m + 10.0)[0]
    if len(near) == 0:
        return float("inf")
    d, s = route.project_many(pos[near], s_ego - 5.0, s_ego + look_ahead_m + 5.0)
    ahead = (d < corridor_m) & (s > s_ego)
    if not ahead.any():
        return float("inf")
    gaps = s[ahead] - 0.5 * others.length[near[ahead]] - (s_ego + 0.5 * ego_length)
    gap = float(gaps.min())
    return gap if gap <= look_ahead_m else float("inf")


def collisions(ego_pose, ego_length: float, ego_width: float, others: Boxes, ids: list[str]) -> list[str]:
    """Ids of vehicles whose boxes overlap the ego's box."""
    if len(others) == 0:
        return []
    # the two separating axes of the ego's own box, for all vehicles at once (exact rejection);
    # only boxes that overlap on both go through the full four-axis test
    c, s = np.cos(ego_pose[2]), np.sin(ego_pose[2])
    dx, dy = others.poses[:, 0] - ego_pose[0], others.poses[:, 1] - ego_pose[1]
    fwd, lat = np.abs(dx * c + dy * s), np.abs(-dx * s + dy * c)
    rel = others.poses[:, 2] - ego_pose[2]
    cr, sr = np.abs(np.cos(rel)), np.abs(np.sin(rel))
    half_l, half_w = 0.5 * others.length, 0.5 * others.width
    cand = np.nonzero((fwd <= 0.5 * ego_length + cr * half_l + sr * half_w)
                      & (lat <= 0.5 * ego_width + sr * half_l + cr * half_w))[0]
    if len(cand) == 0:
        return []
    hit = obb_overlap(ego_pose, ego_length, ego_width, others.poses[cand], others.length[cand], others.width[cand])
    return [ids[i] for i in cand[hit]]


def red_crossings(nm: NetMap, front_before, front_after, tls_states: dict[str, str], next_edge_of,
                  yellow: list | None = None) -> list[str]:
    """Signals whose red stop line the front bumper crossed moving forward from `front_before` to `front_after`.

    next_edge_of(edge_id) gives the route edge after `edge_id` (None if not on the route);
    the state of the links toward it decides: the crossing is red when all of them are red.
    yellow: if given, the signals crossed on yellow (every link toward the next edge red or yellow,
    at least one yellow) are appended to it.
    """
    if len(nm.stop_lanes) == 0:
        return []
    p0, p1 = np.asarray(front_before, dtype=np.float64), np.asarray(front_after, dtype=np.float64)
    move = p1 - p0
    if not np.any(move):
        return []
    reach = float(np.hypot(*move)) + 8.0  # only stop lines near the movement can be crossed
    cand = np.nonzero((np.abs(nm.stop_a[:, 0] - p1[0]) < reach) & (np.abs(nm.stop_a[:, 1] - p1[1]) < reach))[0]
    if len(cand) == 0:
        return []
    hit = segments_intersect(p0, p1, nm.stop_a[cand], nm.stop_b[cand])
    hit &= (nm.stop_dir[cand] @ move) > 0  # moving into the junction, not out of it
    out = []
    for i in cand[hit]:
        links = nm.links_toward(int(i), next_edge_of(nm.stop_edge[i]))
        states = [tls_states.get(ln.tls, "") for ln in links]
        chars = [s[ln.index] for s, ln in zip(states, links) if ln.index < len(s)]
        if chars and all(c in "rR" for c in chars):
            out.append(links[0].tls)
        elif yellow is not None and chars and all(c in "rRyY" for c in chars):
            yellow.append(links[0].tls)
    return out


class EventDetector:
    """Per-episode event detection for one ego on one route."""

    def __init__(self, nm: NetMap, static: StaticMap, route: Polyline, route_edges: list[str], goal_s: float,
                 goal_tolerance_m: float, off_route_distance: float):
        self.nm = nm
        self.static = static
        self.route = route
        self._next = {e: (route_edges[i + 1] if i + 1 < len(route_edges) else None) for i, e in enumerate(route_edges)}
        self.goal_s = goal_s
        self.goal_tol = goal_tolerance_m
        self.off_route_distance = off_route_distance
        self._seg: int | None = None  # route segment of the last projection (search hint)

    def next_edge(self, edge: str):
        return self._next.get(edge)

    def detect(self, ego_pose, ego_length, ego_width, front_before, front_after, others: Boxes, other_ids: list[str],
               tls_states_before: dict[str, str]) -> Events:
        ev = Events()
        ev.collided_with = collisions(ego_pose, ego_length, ego_width, others, other_ids)
        ev.collision = bool(ev.collided_with)
        ev.red_light_tls = red_crossings(self.nm, front_before, front_after, tls_states_before, self.next_edge,
                                         ev.yellow_light_tls)
        ev.red_light = bool(ev.red_light_tls)
        d, s, self._seg = self.route.project(ego_pose[:2], self._seg)
        ev.route_distance, ev.progress = d, s
        ev.off_route = d > self.off_route_distance
        ev.goal_reached = s >= self.goal_s and d <= self.goal_tol
        ev.off_road = not self.static.on_road(float(ego_pose[0]), float(ego_pose[1]))
        return ev
