"""Record one short episode driven by the privileged rule driver (sumo_bev.drivers.RuleDriver).

    python -m sumo_bev.demo --scenario intersection5 --vehicles 100 --out runs/demo

Writes under ``--out``:

- ``episode.gif``  every step: the 11 BEV channels tiled and labelled, beside the larger
  colour view from ``env.render()``;
- ``channels.png`` one step's 11 channels and their RGB composite, labelled (matplotlib);
- ``episode.csv``  per step: action, reward, every reward term, speed, pose and events;
- ``config.yaml``  the environment's resolved configuration.

The driver reads the simulation (vehicles, signals, the route): it accelerates up to
9.5 m/s while it could still stop for the vehicle ahead, for crossing traffic and for a red
or yellow stop line, else coasts or brakes; each frame shows why. With ``--control full``
it also steers, by snapping a pure-pursuit command to the nearest discrete steering level.
"""
from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

from .atomic import replacing
from .channels import CHANNELS, to_rgb
from .csvio import write_csv_atomic
from .drivers import RuleDriver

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
    p.add_argument("--steps", type=int, default=200, help="env steps (decisions, 0.5 s each by default) to record after the warm-up")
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
        driver = RuleDriver()
        driver.attach(env)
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
                action = driver.act(env)
                reason = driver.reason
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
                             duration=int(round(1000 * env.decision_s)), loop=0, bits=8)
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
        write_csv_atomic(csv_path, list(rows[0]), rows)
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
