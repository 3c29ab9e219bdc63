"""One shard in one process: autopilot episodes simulated, recorded (world frame) and cut into labelled frames.

:class:`EpisodeRunner` holds this process's libsumo simulation of one scenario; :func:`build_shard` runs the
shard's episodes with it and writes the shard (:func:`sumo_bev.dataset_format.write_shard`).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .. import channels
from ..config import from_dict
from ..dataset_format import shard_name, write_shard
from ..geometry import Boxes
from ..traffic import NORMAL_DRIVER
from .config import EGO_INSERT_WAIT_STEPS, DatasetConfig, episode_seed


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
        from ..bridge import SumoBridge
        from ..netmap import NetMap
        from ..raster import BEVRenderer
        from ..scenario import load
        from ..traffic import check_capacity

        self.cfg = cfg
        self.scenario = load(scenario)
        self.nm = NetMap.load(self.scenario.net_file)
        check_capacity(self.nm, cfg.vehicles, "vehicles")
        self.env_cfg = cfg.env_config()
        self.bridge = SumoBridge(self.scenario, self.env_cfg)
        from ..region import routes_reach
        from ..traffic import demand_routes

        tc = self.env_cfg.traffic   # the recorded ego drives background routes, so the map covers them
        reach = routes_reach(self.nm, demand_routes(self.nm, self.scenario.spec.traffic.entries,
                                                    self.scenario.spec.traffic.exits, tc.vclass), tc.vclass)
        self.renderer = BEVRenderer(cfg.bev, self.nm, tc.vclass, reach)
        self.dt = self.env_cfg.sim.step_length
        self.hist_steps = int(round(cfg.bev.history_s / self.dt))
        self.ages = cfg.bev.history_ages(self.dt)
        self.future_steps = int(round(cfg.future_s / self.dt))

    def record(self, seed: int) -> Recording:
        from ..bridge import EGO_ID
        from ..geometry import centre_from_front, yaw_from_sumo_angle
        from ..traffic import NORMAL, start_traffic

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
        route_xy = self.nm.route_centreline(rec.route_edges, vclass=self.env_cfg.traffic.vclass)[0].points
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



def close_runners():
    """Close the episode runners (and so the libsumo simulation) this process holds."""
    for r in _RUNNERS.values():
        r.close()
    _RUNNERS.clear()

