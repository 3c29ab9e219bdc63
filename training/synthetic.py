"""Synthetic datasets in the builder's on-disk format ("sumo-bev-dataset/1"), without SUMO.

For tests and benchmarks: random but structured frames (a straight multi-lane road, an
optional crossing road with a signal, an ego in its lane at the BEV's ego reference, other
vehicles moving along the lanes with motion history, plan/pred footprints of the next 2 s,
RGB composed with ``sumo_bev.channels.to_rgb``). Shards and manifest are written by
``sumo_bev.dataset_format``, the module the dataset builder writes with.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from sumo_bev import channels as ch
from sumo_bev.dataset_format import image_shapes, new_manifest, shard_name, write_manifest, write_shard


def _box(img, r0, r1, c0, c1, value=255):
    h, w = img.shape
    r0, r1 = max(0, int(round(r0))), min(h, int(round(r1)))
    c0, c1 = max(0, int(round(c0))), min(w, int(round(c1)))
    if r1 > r0 and c1 > c0:
        np.maximum(img[r0:r1, c0:c1], value, out=img[r0:r1, c0:c1])


def synthetic_episode(rng: np.random.Generator, frames: int, height: int = 64, width: int = 64) -> dict:
    """One episode of ``frames`` consecutive frames as a dict of arrays in the dataset layout."""
    s = height / 64.0                                   # pixels scale with the raster size
    lane_w = 4.5 * s
    n_lanes = int(rng.integers(2, 5))
    ego_lane = int(rng.integers(0, n_lanes))
    ego_col = width / 2.0
    ego_row = height * 0.75
    left = ego_col - (ego_lane + 0.5) * lane_w          # road's left edge so the ego lane is centred
    road_c0, road_c1 = left, left + n_lanes * lane_w
    has_junction = bool(rng.random() < 0.6)
    j_row0 = float(rng.uniform(-height, height * 0.3))  # crossing road's top row at t = 0
    j_w = float(rng.integers(2, 4)) * lane_w
    v_ego = float(rng.uniform(0.2, 1.3)) * s            # px per frame
    phase0 = int(rng.integers(0, 90))
    n_veh = int(rng.integers(2, 8))
    veh_lane = rng.integers(0, n_lanes, n_veh)
    veh_row0 = rng.uniform(-height * 0.5, height * 1.2, n_veh)
    veh_v = rng.uniform(0.0, 1.5, n_veh) * s
    car_l, car_w = 5.8 * s, 2.3 * s
    hist = [3, 6, 9, 12, 15]
    fut = 20                                            # frames in 2 s at 0.1 s
    out = {k: [] for k in ("bev", "rgb", "route", "plan", "pred")}
    speeds, vehicles = [], []

    def veh_rows(t):
        r = veh_row0 - (veh_v - v_ego) * t             # ego frame: world moves down by v_ego
        span = height * 1.7
        return (r + height * 0.5) % span - height * 0.5

    for t in range(frames):
        bev = np.zeros((11, height, width), np.uint8)
        road, lines, centres, route = bev[ch.INDEX["road"]], bev[ch.INDEX["lane_lines"]], bev[ch.INDEX["lane_centres"]], bev[ch.INDEX["route"]]
        _box(road, 0, height, road_c0, road_c1)
        jr = j_row0 + v_ego * t
        if has_junction:
            _box(road, jr, jr + j_w, 0, width)
        for k in range(n_lanes + 1):
            c = road_c0 + k * lane_w
            for r in range(0, height, max(2, int(4 * s))):
                if not (has_junction and jr <= r < jr + j_w):
                    _box(lines, r, r + max(1, int(2 * s)), c - 0.5, c + 0.5, 230)
        for k in range(n_lanes):
            c = road_c0 + (k + 0.5) * lane_w
            _box(centres, 0, height, c - 0.5, c + 0.5, 160)
        _box(route, 0, height, ego_col - lane_w / 2, ego_col + lane_w / 2)
        if has_junction:
            ph = (phase0 + t) % 90
            name = "tl_green" if ph < 40 else ("tl_yellow" if ph < 50 else "tl_red")
            _box(bev[ch.INDEX[name]], jr + j_w, jr + j_w + max(1, s), road_c0, road_c1)
        # ego and its history (moves up in world = stays put; past positions lie behind)
        _box(bev[ch.INDEX["ego"]], ego_row - car_l / 2, ego_row + car_l / 2, ego_col - car_w / 2, ego_col + car_w / 2)
        for i, d in enumerate(hist):
            val = int(200 - 30 * i)
            off = v_ego * d
            _box(bev[ch.INDEX["ego_history"]], ego_row - car_l / 2 + off, ego_row + car_l / 2 + off,
                 ego_col - car_w / 2, ego_col + car_w / 2, val)
        rows = veh_rows(t)
        cols = road_c0 + (veh_lane + 0.5) * lane_w
        for r, c in zip(rows, cols):
            _box(bev[ch.INDEX["vehicles"]], r - car_l / 2, r + car_l / 2, c - car_w / 2, c + car_w / 2)
        for i, d in enumerate(hist):
            val = int(200 - 30 * i)
            for r, c in zip(veh_rows(t - d), cols):
                _box(bev[ch.INDEX["vehicles_history"]], r - car_l / 2, r + car_l / 2, c - car_w / 2, c + car_w / 2, val)
        plan = np.zeros((height, width), np.uint8)
        pred = np.zeros((height, width), np.uint8)
        # future footprints in the *current* ego frame: ego moves up by v_ego per frame
        _box(plan, ego_row - car_l / 2 - v_ego * fut, ego_row + car_l / 2, ego_col - car_w / 2, ego_col + car_w / 2)
        for r, c, v in zip(rows, cols, veh_v):
            _box(pred, r - car_l / 2 - v * fut, r + car_l / 2, c - car_w / 2, c + car_w / 2)
        out["bev"].append(bev)
        out["rgb"].append(np.ascontiguousarray(ch.to_rgb(bev).transpose(2, 0, 1)))
        out["route"].append(route.copy())
        out["plan"].append(plan)
        out["pred"].append(pred)
        speeds.append(v_ego * 0.78125 / s / 0.1)
        vehicles.append(n_veh)
    shapes = image_shapes(height, width)
    res = {k: np.stack(v) if v else np.zeros((0, *shapes[k]), np.uint8) for k, v in out.items()}
    res["speed"] = np.asarray(speeds, np.float32)
    res["vehicles"] = np.asarray(vehicles, np.int16)
    return res


def write_synthetic_dataset(path, episodes: int = 8, frames_per_episode: int | list[int] = 48, shards: int = 2,
                            height: int = 64, width: int = 64, seed: int = 0, chunk: int = 64,
                            channel_spec: dict | None = None, scenario: str = "synthetic") -> Path:
    """Write a dataset directory (manifest.json + shard-XXXXX.h5) and return its path.

    ``episodes`` are spread over ``shards`` files in order; each episode has
    ``frames_per_episode`` frames, or ``frames_per_episode[e]`` for a list (0 allowed: an
    episode whose ego never entered); a shard's frames are stored episode by episode.
    ``channel_spec`` overrides the spec written (to test mismatch errors).
    """
    root = Path(path)
    root.mkdir(parents=True, exist_ok=True)
    per_shard = np.array_split(np.arange(episodes), max(1, shards))
    lengths = [frames_per_episode] * episodes if isinstance(frames_per_episode, int) else list(frames_per_episode)
    if len(lengths) != episodes:
        raise ValueError(f"frames_per_episode lists {len(lengths)} episodes, expected {episodes}")
    man = new_manifest({"synthetic": True, "seed": seed, "bev": {"height": height, "width": width}}, channel_spec)
    for si, eps in enumerate(per_shard):
        if len(eps) == 0:
            continue
        data = {k: [] for k in ("bev", "rgb", "route", "plan", "pred", "speed", "vehicles", "episode", "step", "seed")}
        meta = []
        for e in eps:
            ep_seed = int(np.random.SeedSequence([seed, int(e)]).generate_state(1)[0])
            n = int(lengths[e])
            d = synthetic_episode(np.random.default_rng(ep_seed), n, height, width)
            for k in ("bev", "rgb", "route", "plan", "pred", "speed", "vehicles"):
                data[k].append(d[k])
            data["episode"].append(np.full(n, int(e), np.int64))
            data["step"].append((np.arange(n) * 2).astype(np.int32))
            data["seed"].append(np.full(n, ep_seed, np.int64))
            meta.append({"episode": int(e), "seed": ep_seed, "frames": n})
        arrays = {k: np.concatenate(v) for k, v in data.items()}
        arrays["pose"] = np.zeros((len(arrays["episode"]), 3), np.float32)
        man["shards"].append(write_shard(root / shard_name(si), arrays, height=height, width=width, index=si,
                                         scenario=scenario, episodes=meta, channel_spec=channel_spec, chunk=chunk))
    write_manifest(root, man)
    return root
