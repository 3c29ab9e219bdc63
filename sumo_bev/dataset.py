"""BEV dataset builder: SUMO-driven ego ("autopilot"), self-supervised 2 s plan / prediction labels.

Each episode runs SUMO with background traffic, lets SUMO's own driver model drive the ego
on a random route through the scenario junction, and records every vehicle's pose each
step. Once the next `future_s` seconds are known, every `frame_every`-th step becomes a
frame: the 11-channel BEV, its RGB composite, the route mask, the plan mask (the ego's
actual next 2 s) and the pred mask (the actual next 2 s of the other vehicles present in
the frame), all in that frame's ego frame, plus metadata.

Storage: the format ``sumo-bev-dataset/1`` of :mod:`sumo_bev.dataset_format` (HDF5 shards and
``manifest.json``). Each shard is written by one worker, holds whole episodes, and is published
by an atomic rename; the manifest (rewritten atomically) lists only complete shards. A build
killed at any point leaves a valid dataset; re-running the same command resumes without
duplicating frames (shard i always holds the same episodes). Scenarios are identified by name
and a hash of their sources, so a resume may spell them differently (name, relative or
absolute path).

CLI::

    python -m sumo_bev.dataset build OUT [--frames N] [--workers W] [--executor local|ray] [--config C.yaml]
    python -m sumo_bev.dataset inspect PATH [--png FILE]
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import channels
from .atomic import replacing
from .config import (BEVConfig, ConfigError, EnvConfig, SimConfig, TrafficConfig, checker, from_dict, load_yaml, to_dict,
                     write_yaml)
from .dataset_format import (COMPRESSIONS, FORMAT, MANIFEST, DatasetError, check_dataset, load_manifest,  # noqa: F401
                             new_manifest, open_shard, read_rows, read_shard_entry, shard_name, verify_shard, write_manifest,
                             write_shard)
from .geometry import Boxes
from .traffic import NORMAL_DRIVER

@dataclass
class DatasetConfig:
    """How a dataset is built. Every field but `frames` must match to resume a build."""

    scenarios: list[str] = field(default_factory=lambda: ["roundabout", "intersection5"])
    """Scenario names or YAML paths; shard i uses scenarios[i % len]. intersection4 is held out."""
    frames: int = 20000
    """Target number of frames; whole shards are added until it is reached (paper: ~200k)."""
    episodes_per_shard: int = 4
    """Whole episodes per shard: a killed build loses at most one shard per worker."""
    vehicles: int = 100
    aggressive: float = 0.2
    ignore_foe_prob: float = 0.5
    frame_every: int = 2
    """Steps between recorded frames (k)."""
    future_s: float = 2.0
    """Horizon of the plan / pred labels, seconds."""
    future_stride: int = 2
    """Steps between future boxes drawn into the plan / pred masks."""
    episode_s: float = 40.0
    """Longest ego drive per episode, seconds (it ends earlier when the ego leaves the net)."""
    warmup_s: float = 20.0
    """Traffic time before the ego departs, seconds."""
    lateral_resolution: float = 0.0
    """SUMO sublane resolution; 0 (off) is fine here because SUMO drives the ego itself."""
    seed: int = 0
    bev: BEVConfig = field(default_factory=BEVConfig)
    compression: str = "lzf"
    """h5py compression filter: 'lzf' (fast), 'gzip' or 'none'."""

    def validate(self, where=""):
        need = checker(where)
        need(len(self.scenarios) > 0, "scenarios", "needs at least one scenario")
        need(self.frames > 0, "frames", "must be > 0")
        need(self.episodes_per_shard > 0, "episodes_per_shard", "must be > 0")
        need(self.vehicles >= 0, "vehicles", "must be >= 0")
        need(0 <= self.aggressive <= 1, "aggressive", "must be in [0, 1]")
        need(self.frame_every >= 1, "frame_every", "must be >= 1")
        need(self.future_s > 0 and self.future_stride >= 1, "future_s/future_stride", "must be positive")
        need(self.episode_s > self.future_s, "episode_s", "must exceed future_s")
        need(self.compression in COMPRESSIONS, "compression", f"must be one of {', '.join(COMPRESSIONS)}")

    def env_config(self) -> EnvConfig:
        return EnvConfig(bev=self.bev, traffic=TrafficConfig(vehicles=self.vehicles, aggressive=self.aggressive,
                                                             ignore_foe_prob=self.ignore_foe_prob),
                         sim=SimConfig(lateral_resolution=self.lateral_resolution, warmup_s=self.warmup_s))


EGO_INSERT_WAIT_STEPS = 600
"""SUMO steps the builder waits for the ego to enter a full network before giving the episode up (0 frames)."""


def episode_seed(base: int, shard: int, j: int) -> int:
    return int(np.random.SeedSequence([base, shard, j]).generate_state(1, dtype=np.uint32)[0]) & 0x7FFFFFFF


# --------------------------------------------------------------------------------------
# One episode: simulate, record, make frames
# --------------------------------------------------------------------------------------


@dataclass
class Recording:
    """What one episode recorded, step by step (world frame)."""

    scenario: str
    seed: int
    route_edges: list[str]
    ego: list[np.ndarray] = field(default_factory=list)      # (3,) centre poses
    speed: list[float] = field(default_factory=list)
    others: list[Boxes] = field(default_factory=list)
    ids: list[np.ndarray] = field(default_factory=list)      # integer codes of the ids of `others`
    tls: list[dict] = field(default_factory=list)
    vehicles: list[int] = field(default_factory=list)


class EpisodeRunner:
    """Runs autopilot episodes of one scenario in this process's libsumo."""

    def __init__(self, scenario, cfg: DatasetConfig):
        from .bridge import SumoBridge
        from .netmap import NetMap
        from .raster import BEVRenderer
        from .scenario import load
        from .traffic import check_capacity

        self.cfg = cfg
        self.scenario = load(scenario)
        self.nm = NetMap.load(self.scenario.net_file)
        check_capacity(self.nm, cfg.vehicles, "vehicles")
        self.env_cfg = cfg.env_config()
        self.bridge = SumoBridge(self.scenario, self.env_cfg)
        self.renderer = BEVRenderer(cfg.bev, self.nm)
        self.dt = self.env_cfg.sim.step_length
        self.hist_steps = int(round(cfg.bev.history_s / self.dt))
        self.ages = cfg.bev.history_ages(self.dt)
        self.future_steps = int(round(cfg.future_s / self.dt))

    def record(self, seed: int) -> Recording:
        from .bridge import EGO_ID
        from .geometry import centre_from_front, yaw_from_sumo_angle
        from .traffic import NORMAL, start_traffic

        cfg, b = self.cfg, self.bridge
        rng = np.random.default_rng(seed)
        b.start(seed)
        traffic = start_traffic(b, self.nm, self.scenario.spec.traffic, self.env_cfg.traffic, rng, cfg.warmup_s, self.dt)
        route = traffic.route_edges[int(rng.integers(len(traffic.route_edges)))]
        b.libsumo.route.add("ego_route", route)
        b.libsumo.vehicle.add(EGO_ID, "ego_route", typeID=NORMAL, depart="now", departLane="best",
                            departPos="random_free", departSpeed="max")
        rec = Recording(self.scenario.name, seed, list(route))
        codes: dict[str, int] = {}
        v = b.libsumo.vehicle
        max_steps = int(round(cfg.episode_s / self.dt))
        waited = 0
        while len(rec.ego) < max_steps:
            traffic.top_up(b.vehicle_ids())
            b.step()
            ids = b.vehicle_ids()
            if EGO_ID not in ids:
                if rec.ego or waited > EGO_INSERT_WAIT_STEPS:  # arrived (or never got in: a 0-frame episode)
                    break
                waited += 1
                continue
            length = v.getLength(EGO_ID)
            yaw = float(yaw_from_sumo_angle(v.getAngle(EGO_ID)))
            c = centre_from_front(np.array(v.getPosition(EGO_ID)), yaw, length)
            oids, boxes = b.others(ids)
            rec.ego.append(np.array([c[0], c[1], yaw]))
            rec.speed.append(v.getSpeed(EGO_ID))
            rec.others.append(boxes)
            rec.ids.append(np.array([codes.setdefault(i, len(codes)) for i in oids], dtype=np.int64))
            rec.tls.append(b.tls_states() if self.nm.tls_ids else {})
            rec.vehicles.append(traffic.count(ids))
        return rec

    def frames(self, rec: Recording):
        """Yield (t, bev, rgb, route, plan, pred) for every labelled step of a recording."""
        T, F, H = len(rec.ego), self.future_steps, self.hist_steps
        if T < H + F + 1:
            return
        route_xy = self.nm.route_centreline(rec.route_edges)[0].points
        L, W = NORMAL_DRIVER["length"], NORMAL_DRIVER["width"]  # the ego is a bg_normal vehicle here
        r = self.renderer
        fut = list(range(self.cfg.future_stride, F + 1, self.cfg.future_stride))
        for t in range(H, T - F, self.cfg.frame_every):
            ego = rec.ego[t]
            others_hist = [rec.others[t - a] for a in self.ages]
            ego_hist = np.array([rec.ego[t - a] for a in self.ages]).reshape(-1, 3)
            bev = r.render(ego, (L, W), rec.others[t], others_hist, ego_hist, route_xy, rec.tls[t])
            plan = r.footprints(ego, [Boxes(rec.ego[t + j][None], np.array([L]), np.array([W])) for j in fut])
            present = np.zeros(int(max((rec.ids[t + j].max(initial=-1) for j in fut), default=-1)) + 1, bool)
            present[rec.ids[t][rec.ids[t] < len(present)]] = True
            future = []
            for j in fut:
                keep = present[rec.ids[t + j]]
                bx = rec.others[t + j]
                future.append(Boxes(bx.poses[keep], bx.length[keep], bx.width[keep]))
            pred = r.footprints(ego, future)
            rgb = channels.to_rgb(bev).transpose(2, 0, 1)
            yield t, bev, rgb, bev[channels.INDEX["route"]].copy(), plan, pred

    def close(self):
        self.bridge.close()


# --------------------------------------------------------------------------------------
# Shards
# --------------------------------------------------------------------------------------


def shard_scenario(cfg: DatasetConfig, i: int) -> str:
    return cfg.scenarios[i % len(cfg.scenarios)]


_RUNNERS: dict = {}


def build_shard(cfg_dict: dict, index: int, out_dir: str) -> dict:
    """Simulate and write shard `index` (runs in a worker); returns its manifest entry."""
    cfg = from_dict(DatasetConfig, cfg_dict)
    scen = shard_scenario(cfg, index)
    runner = _RUNNERS.get(scen)
    if runner is None:
        close_runners()
        runner = _RUNNERS[scen] = EpisodeRunner(scen, cfg)
    cols = {k: [] for k in ("bev", "rgb", "route", "plan", "pred", "episode", "step", "seed", "vehicles", "speed", "pose")}
    episodes = []
    for j in range(cfg.episodes_per_shard):
        seed = episode_seed(cfg.seed, index, j)
        gid = index * cfg.episodes_per_shard + j
        rec = runner.record(seed)
        n = 0
        for t, bev, rgb, route, plan, pred in runner.frames(rec):
            for k, val in (("bev", bev), ("rgb", rgb), ("route", route), ("plan", plan), ("pred", pred)):
                cols[k].append(val)
            cols["episode"].append(gid)
            cols["step"].append(t)
            cols["seed"].append(seed)
            cols["vehicles"].append(rec.vehicles[t])
            cols["speed"].append(rec.speed[t])
            cols["pose"].append(rec.ego[t])
            n += 1
        episodes.append({"episode": gid, "seed": seed, "frames": n})
    return write_shard(Path(out_dir) / shard_name(index), cols, height=cfg.bev.height, width=cfg.bev.width,
                       index=index, scenario=runner.scenario.name, episodes=episodes, compression=cfg.compression)


# --------------------------------------------------------------------------------------
# Build
# --------------------------------------------------------------------------------------


def _comparable(cfg_dict: dict) -> dict:
    """The config fields a resume must match: all but the frame target and the scenarios' spelling."""
    return {k: v for k, v in cfg_dict.items() if k not in ("frames", "scenarios")}


def _scenarios(cfg: DatasetConfig) -> tuple[list[str], list[dict]]:
    """(spellings the workers load: shipped names or absolute YAML paths, identities), checked before anything is written."""
    from .scenario import available, identity, resolve

    from .netmap import NetMap
    from .scenario import load
    from .traffic import check_capacity

    names = available()
    spelled = [s if s in names else str(resolve(s)) for s in cfg.scenarios]
    for s in spelled:
        check_capacity(NetMap.load(load(s).net_file), cfg.vehicles, "vehicles")
    return spelled, [identity(s) for s in spelled]


def build(out_dir, cfg: DatasetConfig, workers: int | None = None, executor: str = "local", address: str | None = None,
          progress: bool = True, max_shards: int | None = None) -> dict:
    """Build (or resume) the dataset in `out_dir` until it holds at least `cfg.frames` frames.

    workers: processes (None = CPU cores). max_shards: build exactly that many new shards instead,
    whatever the frame target (tests, partial runs). Every input is checked before anything is written.
    """
    out = Path(out_dir)
    if workers is not None and int(workers) < 1:
        raise DatasetError(f"workers must be >= 1 (or left out for one per CPU core), got {workers}")
    if executor not in ("local", "ray"):
        raise DatasetError(f"executor must be 'local' or 'ray', got {executor!r}")
    if out.exists() and not out.is_dir():
        raise DatasetError(f"{out}: the output path exists and is not a directory")
    spelled, ids = _scenarios(cfg)
    cfg = from_dict(DatasetConfig, {**to_dict(cfg), "scenarios": spelled})
    cfg_dict = to_dict(cfg)
    mp = out / MANIFEST
    if mp.is_file():
        man = load_manifest(out)
        old = man.get("config") if isinstance(man.get("config"), dict) else {}
        diff = [k for k in _comparable(cfg_dict) if _comparable(old).get(k) != cfg_dict[k]]
        old_ids = man.get("scenario_ids")
        if old_ids is None:  # written before scenario identities: compare the spelling
            old_ids = ids if old.get("scenarios") == spelled else None
        if old_ids != ids:
            diff.insert(0, "scenarios")
        if diff:
            raise DatasetError(f"{mp}: the dataset was built with a different config (fields: {', '.join(diff)}); "
                               f"use another output directory or the same settings")
    else:
        man = new_manifest(cfg_dict)
    man["config"], man["scenario_ids"] = cfg_dict, ids
    done = {s["index"] for s in man["shards"]}
    out.mkdir(parents=True, exist_ok=True)
    # adopt complete shard files written after the last manifest update (e.g. killed parent)
    for p in sorted(out.glob("shard-*.h5")):
        try:
            idx = int(p.stem.split("-")[1])
        except (IndexError, ValueError):
            continue
        if idx not in done:
            entry = read_shard_entry(p)
            if entry is not None:
                man["shards"].append(entry)
                done.add(idx)
    for p in out.glob(".shard-*.tmp.h5"):  # partial writes of killed workers
        p.unlink(missing_ok=True)
    write_manifest(out, man)
    write_yaml(cfg, out / "config.yaml")
    if man["frames"] >= cfg.frames and max_shards is None:
        return man

    workers = max(1, int(workers or os.cpu_count() or 1))
    # estimate frames per shard from what is built, else from the episode length
    per_shard = (man["frames"] / len(man["shards"])) if man["shards"] else \
        cfg.episodes_per_shard * max(1.0, (cfg.episode_s * 0.7 - cfg.future_s - cfg.bev.history_s) / (0.1 * cfg.frame_every))

    def pending():
        i = 0
        while True:
            if i not in done:
                yield i
            i += 1

    todo = pending()
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=cfg.frames, initial=min(man["frames"], cfg.frames), unit="frame", desc=f"dataset {out.name}",
                   dynamic_ncols=True)
    t0, built0, new = time.time(), man["frames"], 0

    def on_done(entry):
        nonlocal new, per_shard
        man["shards"].append(entry)
        done.add(entry["index"])
        write_manifest(out, man)
        new += 1
        per_shard = man["frames"] / len(man["shards"])
        if bar is not None:
            bar.update(min(entry["frames"], max(0, cfg.frames - bar.n)))
            bar.set_postfix(fps=f"{(man['frames'] - built0) / max(time.time() - t0, 1e-9):.0f}")

    def enough(in_flight: int) -> bool:
        if max_shards is not None:
            return new + in_flight >= max_shards
        return man["frames"] + in_flight * per_shard >= cfg.frames

    try:
        if executor == "local":
            _run_local(cfg_dict, out, workers, todo, enough, on_done)
        else:
            _run_ray(cfg_dict, out, workers, todo, enough, on_done, address)
    finally:
        if bar is not None:
            bar.close()
    return man


def _shard_fn():
    """build_shard imported by module name, so workers unpickle it by reference even under `python -m`."""
    from sumo_bev.dataset import build_shard as fn

    return fn


def close_runners():
    """Close the episode runners (and so the libsumo simulation) this process holds."""
    for r in _RUNNERS.values():
        r.close()
    _RUNNERS.clear()


def _run_local(cfg_dict, out, workers, todo, enough, on_done):
    build_shard = _shard_fn()
    if workers == 1:  # in this process: free libsumo afterwards for whoever runs next
        try:
            while not enough(0):
                on_done(build_shard(cfg_dict, next(todo), str(out)))
        finally:
            close_runners()
        return
    import multiprocessing as mp
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
    from concurrent.futures.process import BrokenProcessPool

    from .procs import exit_with_parent

    with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn"), initializer=exit_with_parent,
                             initargs=(os.getpid(),)) as ex:
        running = set()
        while True:
            while len(running) < workers and not enough(len(running)):
                running.add(ex.submit(build_shard, cfg_dict, next(todo), str(out)))
            if not running:
                break
            finished, running = wait(running, return_when=FIRST_COMPLETED)
            for fut in finished:
                try:
                    on_done(fut.result())
                except BrokenProcessPool:
                    raise DatasetError(f"{out}: a worker process died while building a shard (killed, or out of "
                                       f"memory?); run the same command again to resume") from None


def _run_ray(cfg_dict, out, workers, todo, enough, on_done, address):
    try:
        import ray
    except ImportError:
        raise DatasetError("executor 'ray' needs Ray: pip install 'sumo-bev[ray]'") from None
    started = False
    if not ray.is_initialized():
        if address:
            ray.init(address=address, log_to_driver=False)
        else:
            ray.init(num_cpus=workers, log_to_driver=False, include_dashboard=False)
        started = True
    try:
        remote = ray.remote(num_cpus=1)(_shard_fn())
        running = []
        while True:
            while len(running) < workers and not enough(len(running)):
                running.append(remote.remote(cfg_dict, next(todo), str(out.resolve())))
            if not running:
                break
            ready, running = ray.wait(running, num_returns=1)
            for r in ready:
                on_done(ray.get(r))
    finally:
        if started:
            ray.shutdown()


# --------------------------------------------------------------------------------------
# Inspect
# --------------------------------------------------------------------------------------


def inspect(path, png: str | None = None, samples: int = 8, seed: int = 0) -> dict:
    """Counts and per-channel statistics of a dataset; writes a PNG grid of random samples.

    Checks what the training reader checks (``dataset_format.check_dataset``) and reads every
    frame, so a damaged chunk is reported here (DatasetError naming the shard) and not in training.
    """
    root = Path(path)
    man, checked = check_dataset(root)
    rng = np.random.default_rng(seed)
    n_ch = len(channels.CHANNELS)
    sums = np.zeros(n_ch)
    nonzero = np.zeros(n_ch)
    mask_cover = {"plan": 0.0, "pred": 0.0, "route": 0.0}
    frames, scen_counts, speed = 0, {}, []
    picks = []
    for entry, shard in zip(man["shards"], checked):
        n = shard.frames
        if n == 0:
            continue
        with open_shard(shard.path) as f:
            verify_shard(f, shard.path)
            idx = np.sort(rng.choice(n, size=min(n, 64), replace=False))
            bev = read_rows(f, shard.path, "bev", idx)
            sums += bev.reshape(len(idx), n_ch, -1).mean(axis=(0, 2)) * len(idx)
            nonzero += (bev > 0).reshape(len(idx), n_ch, -1).mean(axis=(0, 2)) * len(idx)
            for k in mask_cover:
                mask_cover[k] += float((read_rows(f, shard.path, k, idx) > 0).mean()) * len(idx)
            frames += len(idx)
            scen_counts[entry["scenario"]] = scen_counts.get(entry["scenario"], 0) + n
            speed.append(read_rows(f, shard.path, "speed"))
            picks.extend((entry, int(i)) for i in idx[:samples])
    stats = {
        "frames": int(man["frames"]), "shards": len(man["shards"]),
        "episodes": int(sum(len(s["episodes"]) for s in man["shards"])),
        "episodes_without_frames": int(sum(e["frames"] == 0 for s in man["shards"] for e in s["episodes"])),
        "frames_by_scenario": scen_counts,
        "channel_mean": {c: float(sums[i] / max(frames, 1)) for i, c in enumerate(channels.CHANNELS)},
        "channel_nonzero_share": {c: float(nonzero[i] / max(frames, 1)) for i, c in enumerate(channels.CHANNELS)},
        "mask_cover_share": {k: v / max(frames, 1) for k, v in mask_cover.items()},
        "ego_speed_mean": float(np.concatenate(speed).mean()) if speed else 0.0,
    }
    if png and picks:
        rng.shuffle(picks)
        _sample_grid(root, picks[:samples], png)
        stats["png"] = str(png)
    return stats


def _sample_grid(root: Path, picks, png):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(channels.CHANNELS) + ["rgb", "plan", "pred"]
    fig, axes = plt.subplots(len(picks), len(names), figsize=(len(names) * 1.3, len(picks) * 1.4), squeeze=False)
    for r, (entry, i) in enumerate(picks):
        with open_shard(root / entry["file"]) as f:
            bev, rgb, plan, pred = (read_rows(f, root / entry["file"], k, i) for k in ("bev", "rgb", "plan", "pred"))
            step = int(f["step"][i])
        imgs = list(bev) + [rgb.transpose(1, 2, 0), plan, pred]
        for c, (name, img) in enumerate(zip(names, imgs)):
            ax = axes[r, c]
            ax.imshow(img, cmap=None if img.ndim == 3 else "gray", vmin=0, vmax=255)
            ax.set_xticks([]), ax.set_yticks([])
            if r == 0:
                ax.set_title(name, fontsize=7)
            if c == 0:
                ax.set_ylabel(f"{entry['scenario'][:6]}\nep{entry['episodes'][0]['episode']} t{step}", fontsize=6)
    fig.tight_layout()
    with replacing(png) as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)


# --------------------------------------------------------------------------------------
# CLI
# --------------------------------------------------------------------------------------


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m sumo_bev.dataset", description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    b = sub.add_parser("build", help="build or resume a dataset")
    b.add_argument("out", help="output directory")
    b.add_argument("--config", help="DatasetConfig YAML (fields of sumo_bev.dataset.DatasetConfig)")
    b.add_argument("--frames", type=int, help="target frames (default 20000; paper scale 200000)")
    b.add_argument("--scenarios", help="comma-separated scenario names or YAML paths (default roundabout,intersection5)")
    b.add_argument("--vehicles", type=int)
    b.add_argument("--aggressive", type=float)
    b.add_argument("--seed", type=int)
    b.add_argument("--workers", type=int, default=None, help="worker processes (default: CPU cores)")
    b.add_argument("--executor", choices=["local", "ray"], default="local")
    b.add_argument("--address", default=None, help="Ray cluster address (with --executor ray)")
    b.add_argument("--max-shards", type=int, default=None, help=argparse.SUPPRESS)
    i = sub.add_parser("inspect", help="counts, channel statistics and a PNG of samples")
    i.add_argument("path")
    i.add_argument("--png", default=None, help="PNG path (default PATH/samples.png)")
    a = ap.parse_args(argv)
    from .bridge import SimulationError
    from .scenario import ScenarioError

    try:
        if a.cmd == "build":
            data = load_yaml(a.config) if a.config else {}
            for k in ("frames", "vehicles", "aggressive", "seed"):
                if getattr(a, k) is not None:
                    data[k] = getattr(a, k)
            if a.scenarios:
                data["scenarios"] = [s for s in a.scenarios.split(",") if s]
            cfg = from_dict(DatasetConfig, data)
            t = time.time()
            man = build(a.out, cfg, a.workers, a.executor, a.address, max_shards=a.max_shards)
            print(f"{a.out}: {man['frames']} frames in {len(man['shards'])} shards ({time.time() - t:.0f} s this run)")
        else:
            png = a.png or str(Path(a.path) / "samples.png")
            print(json.dumps(inspect(a.path, png), indent=1))
    except (DatasetError, ConfigError, ScenarioError, SimulationError, OSError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
