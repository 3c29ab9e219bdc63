"""The simulator sections: raw libsumo vs the BEV environment, where the environment's time goes, the dataset builder.

    python -m benchmarks --json [--scenarios a,b] [--vehicles 10,50,100] [--steps N] [--only results|dataset]

Sections (``--only NAME`` runs one; the JSON object has one key per section beside "meta"):

results  for each scenario x vehicle count:
         raw_steps_per_s  libsumo alone, started with exactly the env's SUMO options
                          (SumoBridge.sumo_args), the same background-traffic top-up and
                          warm-up, then per step: top-up + SumoBridge.step() + every
                          vehicle's pose (SumoBridge.vehicle_ids/others) -- the limit;
         env_steps_per_s  sumo_bev.make(scenario, vehicles=n, seed=0).step() with the BEV
                          observation, driven by the demo's scripted driver (its own time
                          and reset time are not counted);
         env_over_raw     the ratio (the project's target: >= 0.5 at 100 vehicles on
                          intersection5 with the 64x64 BEV);
         ms_per_step      the env's step split by timing its parts from outside
                          (instance-attribute wrappers, no module is changed):
                          sumo_step = bridge.step; queries = bridge.vehicle_ids/others/
                          tls_states/place_ego + traffic.top_up; raster = renderer.render;
                          events = events.detect; other = the rest of env.step.
                          ms_detail splits queries further.

dataset  dataset builder frames/s with 1 and 2 worker processes.
"""
from __future__ import annotations

import statistics
import time

import numpy as np

from .core import PartTimer, _blocks, _round, log, section

# parts of the env step: detail key -> summary key
DETAIL = {"sumo_step": "sumo_step", "vehicle_ids": "queries", "others": "queries", "tls_states": "queries",
          "place_ego": "queries", "top_up": "queries", "raster": "raster", "events": "events"}
SUMMARY = ("sumo_step", "queries", "raster", "events", "other")


def measure_raw(scenario: str, vehicles: int, steps: int, n_blocks: int, seed: int = 0, control: str = "full") -> dict:
    """libsumo alone with the env's options (those of `control`: the sublane model for 'full' only) and
    traffic: top-up + step + all poses per step."""
    from sumo_bev.bridge import SumoBridge
    from sumo_bev.config import EnvConfig, merge
    from sumo_bev.netmap import NetMap
    from sumo_bev.scenario import load
    from sumo_bev.traffic import start_traffic

    sc = load(scenario)
    cfg = merge(EnvConfig(), {"traffic": {"vehicles": vehicles}, "control": control})
    nm = NetMap.load(sc.net_file)
    bridge = SumoBridge(sc, cfg)
    try:
        bridge.start(seed)
        warmup_s = sc.spec.episode.warmup_s if cfg.sim.warmup_s is None else cfg.sim.warmup_s
        traffic = start_traffic(bridge, nm, sc.spec.traffic, cfg.traffic, np.random.default_rng(seed), warmup_s,
                                cfg.sim.step_length)
        ids = bridge.vehicle_ids()
        rates, counts = [], []
        pc = time.perf_counter
        for nb in _blocks(steps, n_blocks):
            t0 = pc()
            for _ in range(nb):
                traffic.top_up(ids)
                bridge.step()
                ids = bridge.vehicle_ids()
                _, boxes = bridge.others(ids)
            dt = pc() - t0
            rates.append(nb / dt)
            counts.append(len(ids))
    finally:
        bridge.close()
    rate = statistics.median(rates)
    return {"raw_steps_per_s": rate, "raw_ms_per_step": 1000.0 / rate, "raw_block_rates": rates,
            "raw_vehicles_end_of_block": counts}


def measure_env(scenario: str, vehicles: int, steps: int, n_blocks: int, seed: int = 0, policy: str = "scripted",
                warm_steps: int = 20) -> dict:
    """env.step() rate with the BEV observation and its split into parts (timed from outside).

    One env step = one SUMO step here (decision_s = step_length), so env and raw rates compare
    step for step; control 'full' (sublane model on, as in measure_raw's default).
    """
    from sumo_bev import make
    from sumo_bev.drivers import RuleDriver

    env = make(scenario, vehicles=vehicles, seed=seed, decision_s=0.1)
    timer = PartTimer()
    pc = time.perf_counter
    try:
        b, r = env.bridge, env.renderer
        for name, key in (("step", "sumo_step"), ("vehicle_ids", "vehicle_ids"), ("others", "others"),
                          ("tls_states", "tls_states"), ("place_ego", "place_ego")):
            timer.wrap(b, name, key)
        timer.wrap(r, "render", "raster")
        driver = None
        coast = int(np.argmin([abs(a) + abs(s if s == s else 0.0) for a, s in env.actions]))  # (0, 0) action
        resets = 0

        def reset():
            nonlocal driver, resets
            snap = timer.snapshot()  # reset time is not counted
            _, info = env.reset()
            timer.restore(snap)
            timer.wrap(env.events, "detect", "events")  # new objects every episode
            timer.wrap(env.traffic, "top_up", "top_up")
            if driver is None:
                driver = RuleDriver()
            driver.attach(env)
            resets += 1
            return info

        def act(info):
            return driver.act(env) if policy == "scripted" else coast

        info = reset()
        done = False
        for _ in range(warm_steps):  # untimed: first steps after construction
            info_ = env.step(act(info))
            info, done = info_[4], info_[2] or info_[3]
            if done:
                info, done = reset(), False
        rates, parts, counts = [], [], []
        for nb in _blocks(steps, n_blocks):
            timer.acc.clear()
            t_step, n_veh = 0.0, 0
            for _ in range(nb):
                if done:
                    info, done = reset(), False
                a = act(info)
                t0 = pc()
                _, _, term, trunc, info = env.step(a)
                t_step += pc() - t0
                done = term or trunc
                n_veh += info["vehicles"]
            rates.append(nb / t_step)
            counts.append(n_veh / nb)
            ms = {k: 0.0 for k in SUMMARY}
            detail = {k: 1000.0 * timer.acc.get(k, 0.0) / nb for k in DETAIL}
            for k, v in detail.items():
                ms[DETAIL[k]] += v
            ms["other"] = 1000.0 * t_step / nb - sum(ms[k] for k in SUMMARY if k != "other")
            parts.append((ms, detail))
        bev = (env.cfg.bev.height, env.cfg.bev.width)
        control = env.cfg.control
    finally:
        env.close()
    rate = statistics.median(rates)
    return {"env_steps_per_s": rate, "env_ms_per_step": 1000.0 / rate,
            "ms_per_step": {k: statistics.median(p[0][k] for p in parts) for k in SUMMARY},
            "ms_detail": {k: statistics.median(p[1][k] for p in parts) for k in DETAIL},
            "env_block_rates": rates, "env_vehicles_mean": statistics.fmean(counts), "env_resets": resets - 1,
            "bev": list(bev), "control": control, "policy": policy}


def _results_table(rows: list[dict]) -> str:
    head = (f"{'scenario':<14}{'veh':>5}{'raw st/s':>10}{'env st/s':>10}{'env/raw':>9}  "
            + "".join(f"{k:>10}" for k in SUMMARY) + "   (ms per env step)")
    lines = [head, "-" * len(head)]
    for r in rows:
        ms = r["ms_per_step"]
        lines.append(f"{r['scenario']:<14}{r['vehicles']:>5}{r['raw_steps_per_s']:>10.0f}{r['env_steps_per_s']:>10.0f}"
                     f"{r['env_over_raw']:>9.2f}  " + "".join(f"{ms[k]:>10.3f}" for k in SUMMARY))
    return "\n".join(lines)


@section("results", table=_results_table)
def results(args) -> list[dict]:
    """Raw libsumo vs env steps/s and the env's per-part cost, per scenario x vehicles."""
    configs = [(s, n) for s in args.scenarios for n in args.vehicles]
    out = []
    for k, (s, n) in enumerate(configs, 1):
        t0 = time.perf_counter()
        raw = measure_raw(s, n, args.steps, args.blocks, args.seed)
        env = measure_env(s, n, args.steps, args.blocks, args.seed, args.policy)
        row = {"scenario": s, "vehicles": n, "raw_steps_per_s": raw["raw_steps_per_s"],
               "env_steps_per_s": env["env_steps_per_s"],
               "env_over_raw": env["env_steps_per_s"] / raw["raw_steps_per_s"],
               "ms_per_step": env["ms_per_step"], "ms_detail": env["ms_detail"],
               "raw_ms_per_step": raw["raw_ms_per_step"], "env_ms_per_step": env["env_ms_per_step"],
               "env_vehicles_mean": env["env_vehicles_mean"], "env_resets": env["env_resets"],
               "raw_block_rates": raw["raw_block_rates"], "env_block_rates": env["env_block_rates"]}
        out.append(_round(row))
        ms = env["ms_per_step"]
        log(f"[{k}/{len(configs)}] {s} x {n}: raw {row['raw_steps_per_s']:.0f}/s, env {row['env_steps_per_s']:.0f}/s "
            f"(x{row['env_over_raw']:.2f}); ms/step " + " ".join(f"{p}={ms[p]:.3f}" for p in SUMMARY)
            + f"; {time.perf_counter() - t0:.1f} s")
    return out


@section("dataset")
def dataset_section(args) -> dict:
    """Dataset builder frames/s with 1 and 2 worker processes (default DatasetConfig, whole shards)."""
    import shutil
    import tempfile

    from sumo_bev.dataset import DatasetConfig, build

    out = {}
    for workers in (1, 2):
        tmp = tempfile.mkdtemp(prefix="sumo-bev-bench-ds-")
        try:
            cfg = DatasetConfig(episodes_per_shard=2)
            t0 = time.perf_counter()
            man = build(tmp, cfg, workers=workers, progress=False, max_shards=2 * workers)
            dt = time.perf_counter() - t0
            out[f"frames_per_s_{workers}_worker{'s' if workers > 1 else ''}"] = round(man["frames"] / dt, 1)
            out[f"frames_{workers}"] = man["frames"]
            log(f"dataset: {workers} worker(s): {man['frames']} frames in {dt:.1f} s")
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
    out["note"] = "wall time of whole builds (process start, SUMO warm-up, rendering, HDF5 writes), 2 shards per worker"
    return out


