"""Reference drivers that read the simulation's ground truth: the ceiling rows of every table.

* :class:`RuleDriver` (``rule``): a privileged rule-based driver. Each decision it reads,
  from the running env (not from the BEV): the ego's pose and speed, the route centre line,
  every other vehicle's pose, size and speed (SUMO), the state of the signal links toward the
  ego's next route edge and where their stop lines lie on the route. It then picks the
  strongest acceleration action that is still safe over the next decision:

  - obstacles are vehicles whose centre lies in the route corridor ahead (closer than
    ``corridor_m`` to the route centre line), vehicles whose constant-velocity prediction
    enters that corridor ahead of the ego within ``horizon_s`` at about the time the ego
    gets there (a crossing conflict: the ego yields), and the stop line when its link is
    red or yellow and the ego can still stop before it;
  - an action is safe when, after holding it for one decision, the ego could still brake
    (at the env's brake action) to the obstacle's own stopping point with ``min_gap_m``
    to spare; it prefers throttle (up to ``cruise_speed``), then coasting, then braking.

  Steering: with control 'speed' or 'accel' the env's route tracker steers and ``act`` returns
  the index of the chosen level in ``env.actions`` (under 'accel' the action to send is that
  level's command, ``env.actions[i, 0]``); with 'full' the driver takes the steering level
  closest to the same pure-pursuit command.
* ``autopilot``: SUMO's own driver model drives the ego along the env's route
  (:meth:`sumo_bev.env.SumoBEVEnv.drive_by_sumo`); the env's detector judges it like any
  policy.

Both need the env itself (``attach(env)`` once per episode, after ``reset``).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .ego import longitudinal_accel, pure_pursuit
from .geometry import wrap_angle


@dataclass
class RuleConfig:
    """Parameters of the rule driver (metres, seconds, m/s)."""

    cruise_speed: float = 9.5
    """Speed it accelerates up to (just below the reward's 10 m/s target)."""
    corridor_m: float = 1.9
    """Half width of the route corridor: a vehicle centre closer than this to the route is in the ego's path."""
    min_gap_m: float = 3.0
    """Bumper gap kept to an obstacle after braking."""
    horizon_s: float = 4.0
    """How far ahead other vehicles' constant-velocity paths are checked for crossing the corridor."""
    conflict_window_s: float = 2.0
    """A crossing counts as a conflict when the ego (at full throttle) would reach the crossing point
    from this many seconds before the other vehicle until the other vehicle has cleared it."""
    look_ahead_m: float = 80.0
    """Route distance ahead in which obstacles and stop lines are considered."""


class RuleDriver:
    """Privileged rule-based driver (see module docstring); ``act(env)`` returns an action index."""

    def __init__(self, cfg: RuleConfig | None = None):
        self.cfg = cfg or RuleConfig()
        self.env = None
        self.reason = ""
        """Why the last action was chosen: 'accelerate', 'cruise', 'coast', or the obstacle it keeps a stopping distance to."""

    def attach(self, env):
        """Start of an episode: remember the env and the stop lines on its route (arc length, stop index)."""
        self.env = env
        nm, route = env.nm, env.route
        self.stops = []
        for i, edge in enumerate(nm.stop_edge):
            if edge not in env.route_edges:
                continue
            mid = 0.5 * (nm.stop_a[i] + nm.stop_b[i])
            d, s, _ = route.project(mid)
            if d < 4.0:
                self.stops.append((float(s), i))
        self.stops.sort()
        # where the route enters each junction: the end of every normal lane it uses but the last
        self.entries = sorted(float(route.project(nm.lanes[ln].shape[-1])[1]) for ln in env.route_lanes[:-1])
        self.accel = env.actions[:, 0]
        e = env.cfg.ego
        acc = np.array([longitudinal_accel(e, float(a), 1.0) for a in self.accel])  # m/s^2 while moving
        self.acc_of = acc
        self.brake = -float(acc.min())  # the env's strongest deceleration, m/s^2

    # ---- obstacles ------------------------------------------------------------------
    def obstacles(self):
        """(gap to the obstacle's rear in metres from the ego's front bumper, obstacle speed along the route m/s,
        kind) of everything the ego must be able to stop for."""
        env, c = self.env, self.cfg
        ego, route = env.ego, env.route
        half_l = 0.5 * env.cfg.ego.length_m
        _, s_e, _ = route.project(ego.pose[:2], env.events._seg)
        s_front = s_e + half_l
        out = []
        # signal: the next stop line ahead whose link toward the next route edge shows red or yellow
        for s_stop, i in self.stops:
            if s_stop < s_front - 0.5:
                continue
            links = env.nm.links_toward(i, env.events.next_edge(env.nm.stop_edge[i]))
            chars = [env.tls.get(ln.tls, "")[ln.index:ln.index + 1] for ln in links]
            if chars and all(ch and ch in "rRyYu" for ch in chars):
                gap = s_stop - s_front
                yellow = any(ch in "yYu" for ch in chars)
                if not (yellow and ego.speed ** 2 / (2 * self.brake) > gap):  # on yellow, go if it can't stop
                    out.append((gap, 0.0, "yellow light" if yellow else "red light"))
            break
        boxes, ids = env.others, env.other_ids
        if not len(boxes):
            return out
        pos = boxes.poses[:, :2]
        near = np.nonzero(np.hypot(pos[:, 0] - ego.x, pos[:, 1] - ego.y) < c.look_ahead_m + 20.0)[0]
        if not len(near):
            return out
        v = env.bridge.libsumo.vehicle
        speed = np.array([v.getSpeed(ids[k]) for k in near])
        yaw = boxes.poses[near, 2]
        d, s = route.project_many(pos[near], s_e - 15.0, s_e + c.look_ahead_m)
        in_corr = d < c.corridor_m
        # vehicles in the path ahead
        for k in np.nonzero(in_corr & (s > s_e))[0]:
            _, head = route.point_at(s[k])
            v_along = max(0.0, speed[k] * np.cos(yaw[k] - head))
            out.append((s[k] - s_front - 0.5 * boxes.length[near[k]], v_along, "vehicle ahead"))
        # crossing conflicts: vehicles outside the corridor now (not followers) whose path enters it ahead.
        # The ego yields before the junction; once inside one (or unable to stop before it) it clears it.
        entry = next((s_j for s_j in self.entries if s_j >= s_front - 0.5), None)
        in_junction = v.getLaneID("ego").startswith(":")
        gap_entry = None if entry is None else entry - s_front - 0.5
        committed = in_junction or (gap_entry is not None and ego.speed ** 2 / (2 * self.brake) > gap_entry + 0.5)
        cand = np.nonzero(~in_corr & (speed > 0.5))[0] if not committed else []
        if len(cand):
            ts = np.arange(0.25, c.horizon_s + 1e-9, 0.25)
            dirs = np.stack([np.cos(yaw[cand]), np.sin(yaw[cand])], -1)
            fut = pos[near[cand]][:, None, :] + (speed[cand][:, None, None] * ts[None, :, None]) * dirs[:, None, :]
            n_c, n_t = fut.shape[:2]
            df, sf = route.project_many(fut.reshape(-1, 2), s_e - 15.0, s_e + c.look_ahead_m)
            df, sf = df.reshape(n_c, n_t), sf.reshape(n_c, n_t)
            enters = (df < c.corridor_m + 0.5) & (sf > s_front - 1.0)
            a_go = max(float(self.acc_of.max()), 0.1)
            for j in np.nonzero(enters.any(axis=1))[0]:
                t_idx = int(np.argmax(enters[j]))
                s_c, t_o = float(sf[j, t_idx]), float(ts[t_idx])
                _, head = route.point_at(s_c)
                if abs(float(wrap_angle(yaw[cand[j]] - head))) < np.radians(30):
                    continue  # moving with the ego (the next lane, a merge behind): not a crossing
                dist = max(0.0, s_c - s_front)
                t_e = (-ego.speed + np.sqrt(ego.speed ** 2 + 2 * a_go * dist)) / a_go  # ego at full throttle
                t_clear = (boxes.length[near[cand[j]]] + 2 * c.corridor_m) / max(speed[cand[j]], 1.0) + 1.0
                if t_o - c.conflict_window_s < t_e < t_o + t_clear:  # both near the point at the same time
                    before_junction = gap_entry is not None and s_c >= entry - 1.0
                    out.append((gap_entry if before_junction else s_c - s_front - 2.0, 0.0, "crossing traffic"))
        return out

    # ---- decision -------------------------------------------------------------------
    def act(self, env=None) -> int:
        env = env or self.env
        c, dt = self.cfg, env.decision_s
        v = env.ego.speed
        obstacles = self.obstacles()
        b = self.brake

        def binding(a: float):
            """The first obstacle the ego could no longer stop for after holding acceleration `a`, else None."""
            v1 = min(max(v + a * dt, 0.0), env.cfg.ego.max_speed)
            travel = 0.5 * (v + v1) * dt
            for gap, vo, kind in obstacles:
                if gap - travel - c.min_gap_m < (v1 * v1 - vo * vo) / (2 * b):
                    return kind
            return None

        order = np.argsort(-self.acc_of)  # strongest throttle first
        choice, self.reason = None, "accelerate"
        for k in order:
            a = self.acc_of[k]
            if a > 0 and v >= c.cruise_speed:
                continue
            kind = binding(a)
            if kind is None or a <= -b + 1e-9:
                choice = int(k)
                if a <= 0:
                    self.reason = kind or binding(float(self.acc_of.max())) or ("cruise" if v >= c.cruise_speed else "coast")
                break
        accel_cmd = self.accel[choice]
        if env.cfg.control != "full":
            return choice
        steer = pure_pursuit(env.cfg.ego, env.ego, env.route, env.events._seg)
        rows = np.nonzero(np.isclose(env.actions[:, 0], accel_cmd))[0]
        return int(rows[np.argmin(np.abs(env.actions[rows, 1] - steer))])
