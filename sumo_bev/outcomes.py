"""Why an episode ended: one outcome cause per episode, read from the simulation when it ends.

:func:`outcome_cause` is called once, by the env, at the step that ends an episode (nothing here runs
per step; the env keeps only the time of the ego's last movement). The cause is
``info['outcome_cause']`` of that step and the ``cause`` column of an evaluation's ``episodes.csv``.
All distances are metres, speeds m/s, angles between headings; "ahead", "behind" and "beside" are in
the ego's frame at the moment of contact (x forward, y left, from the ego's centre to the other's).

Success and off-road
    ``success`` (goal reached), ``off_road`` (the episode ended off the drivable area).

Crashes (the first vehicle the ego's box overlaps, :func:`sumo_bev.events.collisions`)
    ``crash_queue_red``
        the ego runs into a car ahead (same heading within ``SAME_HEADING_DEG``, centre ahead and within
        half the ego's width of its axis) that is standing or slower than the ego, and that car waits in a
        queue at a red light: following SUMO's leaders from it, every car moves below ``QUEUE_SPEED`` with
        bumper gaps of at most ``QUEUE_GAP_M``, and the first of them is within ``QUEUE_GAP_M`` of a stop
        line whose signal is red or yellow for it (``vehicle.getNextTLS``);
    ``crash_rear_end``
        the same impact into a standing or slower car ahead, not at a red-light queue;
    ``crash_red_runner``
        an angled impact (headings differ by ``SAME_HEADING_DEG`` or more) with a red-light runner: the
        other is an aggressive driver (``bg_aggressive``, the only type SUMO lets drive on red) inside a
        junction on a signalised link that is red at the moment of the crash;
    ``crash_crossing``
        any other angled impact (a crossing or merging conflict);
    ``crash_side``
        same heading, the other beside the ego (its centre more than half the ego's width off the ego's
        axis), or ahead but faster than the ego (it cut in);
    ``crash_from_behind``
        same heading, the other behind the ego (it ran into the ego).

Timeouts (the time limit, no other ending), by what the ego did in the last ``STAND_S`` seconds
    ``timeout_free``
        standing (below ``STAND_SPEED`` for the last ``STAND_S`` s) with nothing ahead: no vehicle in the
        route corridor (:func:`sumo_bev.events.leader_gap`) and no red or yellow stop line within
        ``AHEAD_M`` — the road and the light let it go;
    ``timeout_queue``
        standing with a vehicle in the route corridor within ``AHEAD_M`` ahead (waiting in a queue);
    ``timeout_red``
        standing with no vehicle ahead but a red or yellow stop line within ``AHEAD_M`` (waiting at the
        light);
    ``timeout_slow``
        moving (at or above ``STAND_SPEED`` at some time in the last ``STAND_S`` s) but too slowly to
        reach the goal in time.

``ego_removed``: SUMO dropped the ego (the episode is truncated early). ``""``: not recorded
(episodes written before this column existed).

Red-light passes are counted per phase beside the cause (an episode goes on after one):
``episode_stats['red_lights']`` (stop line crossed on red, costs the red-light penalty) and
``episode_stats['yellow_lights']`` (crossed on yellow, no penalty).
"""
from __future__ import annotations

import math

import numpy as np

from .events import leader_gap

SAME_HEADING_DEG = 30.0
QUEUE_GAP_M = 10.0
QUEUE_SPEED = 2.0
STAND_SPEED = 0.5
STAND_S = 5.0
AHEAD_M = 20.0
RED = "rR"
RED_OR_YELLOW = "rRyY"

CRASH_CAUSES = ("crash_queue_red", "crash_rear_end", "crash_red_runner", "crash_crossing", "crash_side",
                "crash_from_behind")
TIMEOUT_CAUSES = ("timeout_free", "timeout_queue", "timeout_red", "timeout_slow")
CAUSES = ("success", *CRASH_CAUSES, "off_road", *TIMEOUT_CAUSES, "ego_removed")
"""Every cause, in the order of the tables."""


def outcome_cause(env, ev, terminated: bool, ego_removed: bool) -> str:
    """The cause of the episode `env` just ended (`ev`: the events of its last SUMO step)."""
    if ev.goal_reached:
        return "success"
    if ev.collision:
        return crash_kind(env, ev.collided_with[0])
    if ev.off_road and terminated:
        return "off_road"
    if ego_removed:
        return "ego_removed"
    return timeout_kind(env, ev.progress)


def _rel(env, other: str):
    """(forward, left) of the other's centre in the ego frame, heading difference (rad), or None if it is gone."""
    try:
        k = env.other_ids.index(other)
    except ValueError:
        return None
    ox, oy, oyaw = env.others.poses[k]
    e = env.ego
    c, s = math.cos(e.yaw), math.sin(e.yaw)
    dx, dy = ox - e.x, oy - e.y
    return c * dx + s * dy, -s * dx + c * dy, float(np.angle(np.exp(1j * (oyaw - e.yaw))))


def crash_kind(env, other: str) -> str:
    """The kind of the ego's collision with vehicle `other` (see the module docstring)."""
    rel = _rel(env, other)
    if rel is None:
        return "crash_crossing"
    fwd, lat, dyaw = rel
    v = env.bridge.libsumo.vehicle
    try:
        other_speed = float(v.getSpeed(other))
    except Exception:
        other_speed = 0.0
    if abs(dyaw) >= math.radians(SAME_HEADING_DEG):
        return "crash_red_runner" if runs_red(env, other) else "crash_crossing"
    if abs(lat) > 0.5 * env.cfg.ego.width_m:
        return "crash_side"
    if fwd < 0:
        return "crash_from_behind"
    if other_speed > env.ego.speed + 0.1:
        return "crash_side"  # ahead and faster: it came in from the side
    return "crash_queue_red" if in_red_queue(env, other) else "crash_rear_end"


def in_red_queue(env, vid: str, max_cars: int = 40) -> bool:
    """Whether `vid` waits in a queue at a red or yellow light (SUMO's leaders and next signals; module docstring)."""
    v = env.bridge.libsumo.vehicle
    cur, seen = vid, set()
    for _ in range(max_cars):
        seen.add(cur)
        try:
            if float(v.getSpeed(cur)) >= QUEUE_SPEED:
                return False
            tls = v.getNextTLS(cur)
            if tls and tls[0][2] <= QUEUE_GAP_M and tls[0][3] in RED_OR_YELLOW:
                return True
            lead = v.getLeader(cur, QUEUE_GAP_M)
        except Exception:
            return False
        if not lead or not lead[0] or lead[0] in seen or lead[0] == "ego" or lead[1] > QUEUE_GAP_M:
            return False
        cur = lead[0]
    return False


def _internal_links(nm) -> dict:
    """Internal lane id -> the signalised link whose path through the junction it is on (cached on the NetMap)."""
    cached = getattr(nm, "_outcome_internal_links", None)
    if cached is None:
        cached = {}
        for link in nm.tls_links:
            lane, guard = link.via_lane, 0
            while lane and lane.startswith(":") and guard < 8:
                cached.setdefault(lane, link)
                outs = nm._net.getLane(lane).getOutgoing()
                if not outs:
                    break
                lane, guard = outs[0].getViaLaneID() or outs[0].getToLane().getID(), guard + 1
        nm._outcome_internal_links = cached
    return cached


def runs_red(env, vid: str) -> bool:
    """Whether `vid` is an aggressive driver inside a junction on a signalised link that is red now."""
    v = env.bridge.libsumo.vehicle
    try:
        if v.getTypeID(vid) != "bg_aggressive":
            return False
        lane = v.getLaneID(vid)
    except Exception:
        return False
    link = _internal_links(env.nm).get(lane)
    if link is None:
        return False
    state = env.tls.get(link.tls, "")
    return link.index < len(state) and state[link.index] in RED


def red_stop_ahead(env, s_ego: float, within: float = AHEAD_M) -> float:
    """Metres from the ego's front bumper to the nearest stop line ahead on its route whose links toward the next
    route edge are red or yellow (inf if none within `within`)."""
    nm, route = env.nm, env.route
    front = s_ego + 0.5 * env.cfg.ego.length_m
    best = math.inf
    for i, edge in enumerate(nm.stop_edge):
        if edge not in env.route_edges:
            continue
        d, s, _ = route.project(0.5 * (nm.stop_a[i] + nm.stop_b[i]))
        if d > 4.0 or not -1.0 <= s - front <= within:
            continue
        links = nm.links_toward(i, env.events.next_edge(edge))
        chars = [env.tls.get(ln.tls, "")[ln.index:ln.index + 1] for ln in links]
        if chars and all(c and c in RED_OR_YELLOW for c in chars):
            best = min(best, max(s - front, 0.0))
    return best


def timeout_kind(env, s_ego: float) -> str:
    """The kind of a timeout (see the module docstring)."""
    if env.standing_s() < STAND_S:
        return "timeout_slow"
    if leader_gap(env.route, s_ego, env.cfg.ego.length_m, env.others, look_ahead_m=AHEAD_M) <= AHEAD_M:
        return "timeout_queue"
    if red_stop_ahead(env, s_ego) <= AHEAD_M:
        return "timeout_red"
    return "timeout_free"
