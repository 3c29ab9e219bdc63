"""Record one short episode with a simple scripted driver.

    python -m sumo_bev.demo --scenario intersection5 --vehicles 100 --out runs/demo

Writes under ``--out``:

- ``episode.gif``  every step: the 11 BEV channels tiled and labelled, beside the larger
  colour view from ``env.render()``;
- ``channels.png`` one step's 11 channels and their RGB composite, labelled (matplotlib);
- ``episode.csv``  per step: action, reward, every reward term, speed, pose and events;
- ``config.yaml``  the environment's resolved configuration.

The driver (:class:`ScriptedDriver`) is deliberately simple: it wants ~9 m/s, keeps a
stopping distance to the nearest vehicle on its route ahead, and stops at the stop line
ahead when the ego's link there is red, or yellow while it can still stop. With
``--control full`` it also steers, by snapping a pure-pursuit command to the nearest
discrete steering level.
"""
from __future__ import annotations

import argparse
import csv
import math
import sys
import time
from pathlib import Path

import numpy as np

from .atomic import replacing
from .channels import CHANNELS, to_rgb

# ------------------------------------------------------------------------------------
# The scripted driver
# ------------------------------------------------------------------------------------


class ScriptedDriver:
    """Speed keeping, car following and signal stopping along the ego's route.

    Uses only what the environment exposes each step: ``env.others`` / ``env.other_ids``
    (vehicles now), ``info['ego_pose']`` / ``info['speed']``, ``env.tls`` (signal
    states), and, set at reset, ``env.route`` / ``env.events`` / ``env.nm``.
    """

    def __init__(self, env, cruise_speed: float = 9.0, comfort_decel: float = 2.0, min_gap_m: float = 3.0,
                 headway_s: float = 0.8, lookahead_m: float = 60.0):
        self.env = env
        self.cruise = float(cruise_speed)
        self.decel = float(comfort_decel)
        self.min_gap = float(min_gap_m)
        self.headway = float(headway_s)
        self.lookahead = float(lookahead_m)
        e = env.cfg.ego
        acc = np.asarray(e.accel_levels, dtype=np.float64)
        self.i_brake, self.i_coast, self.i_accel = int(np.argmin(acc)), int(np.argmin(np.abs(acc))), int(np.argmax(acc))
        self.steer_levels = np.asarray(e.steer_levels, dtype=np.float64)
        self.max_brake = e.max_brake * max(0.0, -float(acc.min()))  # m/s^2 at the strongest brake action
        self.reset()

    def reset(self):
        """Call after env.reset(): finds the signal stop lines on the new route."""
        env = self.env
        nm, route = env.nm, env.route
        self._prev: dict[str, np.ndarray] = {}
        self.stops = []  # (arc length along the route, stop index)
        route_edges = set(env.route_edges)
        for i, edge in enumerate(nm.stop_edge):
            if edge not in route_edges:
                continue
            mid = 0.5 * (nm.stop_a[i] + nm.stop_b[i])
            d, s, _ = route.project(mid)
            if d < 1.0:  # the route runs through this stop line (the lane it uses)
                self.stops.append((s, i))
        self.stops.sort()

    # -- helpers --------------------------------------------------------------------
    def _signal_says_stop(self, stop_index: int) -> tuple[bool, str]:
        """(must stop, 'red'|'yellow'|'green'|'none') for the ego's links at a stop line."""
        env, nm = self.env, self.env.nm
        links = nm.links_toward(stop_index, env.events.next_edge(nm.stop_edge[stop_index]))
        chars = []
        for ln in links:
            state = env.tls.get(ln.tls, "")
            if ln.index < len(state):
                chars.append(state[ln.index])
        if not chars:
            return False, "none"
        if any(c in "Gg" for c in chars):
            return False, "green"
        if all(c in "rR" for c in chars):
            return True, "red"
        return True, "yellow"

    def _leader(self, ego_xy, ego_s: float):
        """(gap in metres bumper to bumper, leader speed) of the nearest vehicle on the route ahead, or None."""
        env = self.env
        boxes, ids = env.others, env.other_ids
        # speeds of the others from their displacement since the previous step (ids match across steps)
        prev, cur = self._prev, {}
        if len(boxes) == 0:
            self._prev = cur
            return None
        P = boxes.poses
        near = np.nonzero((P[:, 0] - ego_xy[0]) ** 2 + (P[:, 1] - ego_xy[1]) ** 2 < self.lookahead ** 2)[0]
        for k in near:
            cur[ids[k]] = P[k, :2]
        self._prev = cur
        if len(near) == 0:
            return None
        route = env.route
        a, v, L = route.seg_start, route.seg_vec, route.seg_len
        p = P[near, :2]
        t = np.einsum("nmk,mk->nm", p[:, None, :] - a[None], v) / (L ** 2)
        t = np.clip(t, 0.0, 1.0)
        closest = a[None] + t[..., None] * v[None]
        d2 = np.sum((closest - p[:, None, :]) ** 2, axis=-1)
        j = np.argmin(d2, axis=1)
        d = np.sqrt(d2[np.arange(len(near)), j])
        s = route.cum[j] + t[np.arange(len(near)), j] * L[j]
        e = env.cfg.ego
        corridor = 0.5 * e.width_m + 0.5 * boxes.width[near] + 0.3
        ahead = (d < corridor) & (s > ego_s)
        if not np.any(ahead):
            return None
        gaps = s - ego_s - 0.5 * (e.length_m + boxes.length[near])
        gaps[~ahead] = np.inf
        k = int(np.argmin(gaps))
        vid = ids[near[k]]
        speed = 0.0
        if vid in prev:
            speed = float(np.linalg.norm(cur[vid] - prev[vid])) / env.dt
        return float(gaps[k]), speed

    def _blocked(self, info, v: float) -> bool:
        """Whether a vehicle overlaps the box just in front of the ego (a few metres, growing with speed)."""
        boxes = self.env.others
        if len(boxes) == 0:
            return False
        e = self.env.cfg.ego
        x, y, yaw = (float(q) for q in info["ego_pose"])
        dx, dy = boxes.poses[:, 0] - x, boxes.poses[:, 1] - y
        c, s = math.cos(yaw), math.sin(yaw)
        fwd, left = dx * c + dy * s, -dx * s + dy * c
        reach = 0.5 * e.length_m + 0.5 * boxes.length + 1.5 + 0.5 * v
        return bool(np.any((fwd > 0) & (fwd < reach) & (np.abs(left) < 0.5 * (e.width_m + boxes.width) + 0.4)))

    def _steer_index(self, info) -> int:
        from .ego import EgoState, pure_pursuit

        x, y, yaw = (float(v) for v in info["ego_pose"])
        cmd = pure_pursuit(self.env.cfg.ego, EgoState(x, y, yaw, float(info["speed"])), self.env.route)
        return int(np.argmin(np.abs(self.steer_levels - cmd)))

    # -- policy ---------------------------------------------------------------------
    def act(self, info) -> tuple[int, str]:
        """(action index, reason) for the observation that came with `info`."""
        env = self.env
        ego_xy = np.asarray(info["ego_pose"][:2], dtype=np.float64)
        v = float(info["speed"])
        _, ego_s, _ = env.route.project(ego_xy)
        front_s = ego_s + 0.5 * env.cfg.ego.length_m
        v_des, reason = self.cruise, "cruise"
        # signal ahead
        for s_stop, i in self.stops:
            ds = s_stop - front_s
            if ds < -0.5:
                continue  # already past this one
            if ds > self.lookahead:
                break
            stop, colour = self._signal_says_stop(i)
            can_stop = v * v / (2.0 * self.max_brake) < ds - 0.5
            if stop and (colour == "red" or can_stop):
                v_sig = math.sqrt(2.0 * self.decel * max(0.0, ds - 1.0))
                if v_sig < v_des:
                    v_des, reason = v_sig, colour
            break  # only the first stop line ahead matters
        # vehicle ahead
        lead = self._leader(ego_xy, ego_s)
        if lead is not None:
            gap, v_lead = lead
            room = gap - self.min_gap - self.headway * v
            v_car = math.sqrt(max(0.0, v_lead * v_lead + 2.0 * self.decel * room)) if room > 0 else 0.0
            if gap < self.min_gap:
                v_car = 0.0
            if v_car < v_des:
                v_des, reason = v_car, "follow"
        # anything right in front of the bumper, on the route or not (merging, crossing)
        if self._blocked(info, v):
            v_des, reason = 0.0, "blocked"
        if v > v_des + 0.15:
            a = self.i_brake
        elif v < v_des - 0.45:
            a = self.i_accel
        else:
            a = self.i_coast
        if env.cfg.control == "full":
            a = a * len(self.steer_levels) + self._steer_index(info)
        return a, reason


# ------------------------------------------------------------------------------------
# Pictures
# ------------------------------------------------------------------------------------

_GRID_COLS = 4


def _label(img: np.ndarray, text: str, org, scale: float = 0.42, colour=(255, 255, 255)):
    import cv2

    cv2.putText(img, text, org, cv2.FONT_HERSHEY_SIMPLEX, scale, colour, 1, cv2.LINE_AA)


def channel_grid(obs: np.ndarray, scale: int = 2) -> np.ndarray:
    """(H', W', 3) uint8: the 11 channels, nearest-neighbour scaled by `scale`, tiled and
    labelled, plus the observation's RGB composite in the twelfth tile."""
    C, H, W = obs.shape
    th, tw, band, pad = H * scale, W * scale, 16, 4
    tiles = [(name, np.repeat(obs[i][..., None], 3, axis=2)) for i, name in enumerate(CHANNELS)]
    tiles.append(("rgb (composite)", to_rgb(obs)))
    rows = math.ceil(len(tiles) / _GRID_COLS)
    out = np.full((pad + rows * (band + th + pad), pad + _GRID_COLS * (tw + pad), 3), 30, np.uint8)
    for k, (name, img) in enumerate(tiles):
        r, c = divmod(k, _GRID_COLS)
        y0, x0 = pad + r * (band + th + pad), pad + c * (tw + pad)
        big = img.repeat(scale, axis=0).repeat(scale, axis=1)
        out[y0 + band:y0 + band + th, x0:x0 + tw] = big
        _label(out, f"{k}: {name}" if k < len(CHANNELS) else name, (x0 + 2, y0 + band - 4))
    return out


def compose_frame(obs: np.ndarray, view: np.ndarray, lines: list[str], scale: int = 2) -> np.ndarray:
    """One GIF frame: channel grid on the left, the render() view (with text lines above) on the right."""
    grid = channel_grid(obs, scale)
    line_h = 17
    header = np.full((8 + line_h * len(lines), view.shape[1], 3), 30, np.uint8)
    for i, t in enumerate(lines):
        _label(header, t, (4, 4 + line_h * (i + 1) - 4), 0.45)
    right = np.concatenate([header, view], axis=0)
    h = max(grid.shape[0], right.shape[0])

    def pad(img):
        return np.pad(img, ((0, h - img.shape[0]), (0, 0), (0, 0)), constant_values=30)

    return np.concatenate([pad(grid), np.full((h, 6, 3), 30, np.uint8), pad(right)], axis=1)


def channels_png(obs: np.ndarray, path: Path, title: str):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = len(CHANNELS) + 1
    rows = math.ceil(n / _GRID_COLS)
    fig, axes = plt.subplots(rows, _GRID_COLS, figsize=(3.0 * _GRID_COLS, 3.2 * rows))
    for k, ax in enumerate(axes.flat):
        ax.set_xticks([])
        ax.set_yticks([])
        if k < len(CHANNELS):
            ax.imshow(obs[k], cmap="gray", vmin=0, vmax=255, interpolation="nearest")
            ax.set_title(f"{k}: {CHANNELS[k]}", fontsize=11)
        elif k == len(CHANNELS):
            ax.imshow(to_rgb(obs), interpolation="nearest")
            ax.set_title("RGB composite (to_rgb)", fontsize=11)
        else:
            ax.axis("off")
    fig.suptitle(title, fontsize=12)
    fig.tight_layout()
    with replacing(path) as tmp:
        fig.savefig(tmp, format="png", dpi=100)
    plt.close(fig)


def _interest(obs: np.ndarray) -> tuple:
    """Sort key for the frame shown in channels.png: most channels with content, then most signal
    and vehicle pixels."""
    nonempty = int(np.sum(obs.reshape(len(CHANNELS), -1).max(axis=1) > 0))
    tl = int(np.count_nonzero(obs[8:11]))
    veh = int(np.count_nonzero(obs[4]))
    return nonempty, min(tl, 1), veh


# ------------------------------------------------------------------------------------
# CLI
# ------------------------------------------------------------------------------------


class _HelpFormatter(argparse.ArgumentDefaultsHelpFormatter, argparse.RawDescriptionHelpFormatter):
    pass


def parse_args(argv=None):
    p = argparse.ArgumentParser(prog="python -m sumo_bev.demo", description=__doc__, formatter_class=_HelpFormatter)
    p.add_argument("--scenario", default="intersection5", help="shipped scenario name or path to a scenario YAML")
    p.add_argument("--vehicles", type=int, default=100, help="background vehicles kept in the network")
    p.add_argument("--out", default="runs/demo", help="output folder")
    p.add_argument("--steps", type=int, default=200, help="steps to record after the warm-up (0.1 s each)")
    p.add_argument("--seed", type=int, default=0, help="episode seed")
    p.add_argument("--control", choices=("full", "speed"), default="speed",
                   help="'speed': the driver picks accelerations and the env's tracker steers; "
                        "'full': the driver also steers (discrete levels)")
    p.add_argument("--scale", type=int, default=2, help="nearest-neighbour scale of the channel tiles in the GIF")
    a = p.parse_args(argv)
    if a.steps < 1:
        p.error("--steps must be >= 1")
    if a.vehicles < 0:
        p.error("--vehicles must be >= 0")
    if a.scale < 1:
        p.error("--scale must be >= 1")
    return a


def main(argv=None) -> int:
    args = parse_args(argv)
    from tqdm import tqdm

    import imageio.v3 as iio

    from . import make
    from .config import write_yaml

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    env = make(args.scenario, vehicles=args.vehicles, control=args.control, seed=args.seed, render_mode="rgb_array")
    try:
        print(f"[demo] {env.scenario.name}: {args.vehicles} vehicles, control={args.control}, seed={args.seed}; "
              f"warming up {env.warmup_s:.0f} s of traffic ...", file=sys.stderr, flush=True)
        obs, info = env.reset(seed=args.seed)
        driver = ScriptedDriver(env)
        observations, rows = [], []
        n_frames = 0
        gif = out / "episode.gif"
        term_keys = None
        total = 0.0
        end = "step limit"
        bar = tqdm(range(args.steps), desc="demo", unit="step", file=sys.stderr, mininterval=0.5)
        # frames are quantised to 8-bit palettes as they are made (the writer keeps them until it closes)
        with replacing(gif) as gif_tmp, iio.imopen(gif_tmp, "w", extension=".gif") as writer:
            for _ in bar:
                action, reason = driver.act(info)
                obs, reward, terminated, truncated, info = env.step(action)
                total += reward
                terms = info["reward_terms"]
                if term_keys is None:
                    term_keys = list(terms)
                ev = info["events"]
                pose = info["ego_pose"]
                rows.append({"step": info["step"], "time_s": round(info["time_s"], 3), "action": action, "driver": reason,
                             "reward": reward, **{f"r_{k}": terms.get(k, 0.0) for k in term_keys},
                             "speed": info["speed"], "accel": info["accel"], "steer": info["steer"],
                             "lateral_accel": info["lateral_accel"], "x": pose[0], "y": pose[1], "yaw": pose[2],
                             "vehicles": info["vehicles"], "collision": int(ev["collision"]),
                             "collided_with": ";".join(ev["collided_with"]), "red_light": int(ev["red_light"]),
                             "red_light_tls": ";".join(ev["red_light_tls"]), "route_distance": ev["route_distance"],
                             "off_route": int(ev["off_route"]), "progress": ev["progress"],
                             "goal_reached": int(ev["goal_reached"]), "off_road": int(ev["off_road"]),
                             "ego_removed_by_sumo": int(info.get("ego_removed_by_sumo", False)),
                             "terminated": int(terminated), "truncated": int(truncated)})
                observations.append(obs)
                lines = [f"{env.scenario.name}  {args.vehicles} veh  control={args.control}  seed={args.seed}",
                         f"step {info['step']:4d}  t={info['time_s']:5.1f} s  v={info['speed']:4.1f} m/s  driver: {reason}",
                         f"reward {reward:+7.2f}  return {total:+8.1f}  red lights {info['episode_stats']['red_lights']}"]
                writer.write(compose_frame(obs, env.render(), lines, args.scale), is_batch=False,
                             duration=int(round(1000 * env.dt)), loop=0, bits=8)
                n_frames += 1
                bar.set_postfix(v=f"{info['speed']:.1f}", R=f"{total:.0f}", drv=reason, refresh=False)
                if terminated or truncated:
                    end = ("collision" if ev["collision"] else "goal reached" if ev["goal_reached"] else
                           "off road" if ev["off_road"] else "terminated") if terminated else "truncated"
                    break
        bar.close()
        # the other outputs
        best = max(range(len(observations)), key=lambda k: (_interest(observations[k]), k))
        png = out / "channels.png"
        channels_png(observations[best], png, f"{env.scenario.name}, {args.vehicles} vehicles, step {rows[best]['step']} "
                                              f"(t = {rows[best]['time_s']:.1f} s), {env.cfg.bev.height}x{env.cfg.bev.width} BEV")
        csv_path = out / "episode.csv"
        with replacing(csv_path) as tmp:
            with open(tmp, "w", newline="") as f:
                w = csv.DictWriter(f, fieldnames=list(rows[0]))
                w.writeheader()
                w.writerows(rows)
        cfg_path = out / "config.yaml"
        write_yaml(env.cfg, cfg_path)  # atomic (temp + rename)
        stats = info["episode_stats"]
    finally:
        env.close()
    dt = time.perf_counter() - t_start
    print(f"[demo] {len(rows)} steps, ended by {end}; return {total:.1f}, red lights {stats['red_lights']}, "
          f"collisions {stats['collisions']}; {dt:.1f} s in all")
    print(f"  gif      {gif}  ({n_frames} frames)")
    print(f"  channels {png}  (step {rows[best]['step']})")
    print(f"  csv      {csv_path}")
    print(f"  config   {cfg_path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
