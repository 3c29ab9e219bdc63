"""Speed benchmark: raw libsumo vs the BEV environment, and where the environment's time goes.

    python -m sumo_bev.bench --json [--scenarios a,b] [--vehicles 10,50,100] [--steps N] [--only results]
    python -m training.bench --json [... the same options] [--only agent]    # + the training sections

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

``python -m training.bench`` (what ``make bench`` runs) adds the sections that measure the
learning code beside it (``vae``, ``agent``): this package imports nothing from ``training``.

Rates are medians over --blocks equal blocks of the timed steps (the machine is noisy).
Progress goes to stderr; with --json only the JSON object goes to stdout.

To add a section: decorate ``fn(args) -> JSON-able`` with ``@section("name")`` (and
optionally give ``table=fn(value) -> str`` for the text output).
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from collections import defaultdict
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

SCENARIOS = ("roundabout", "intersection5", "intersection4")
VEHICLES = (10, 50, 100)
TARGET = {"scenario": "intersection5", "vehicles": 100, "env_over_raw": 0.5}


def log(msg: str):
    print(f"[bench] {msg}", file=sys.stderr, flush=True)


# ------------------------------------------------------------------------------------
# Section registry
# ------------------------------------------------------------------------------------


@dataclass
class Section:
    name: str
    run: Callable[[argparse.Namespace], Any]
    table: Callable[[Any], str] | None = None
    help: str = ""


SECTIONS: dict[str, Section] = {}


def section(name: str, table: Callable[[Any], str] | None = None):
    """Register `fn(args) -> JSON-able` as benchmark section `name`."""

    def deco(fn):
        SECTIONS[name] = Section(name, fn, table, (fn.__doc__ or "").strip().split("\n")[0])
        return fn

    return deco


# ------------------------------------------------------------------------------------
# Timing helpers
# ------------------------------------------------------------------------------------


class PartTimer:
    """Accumulates wall time of wrapped bound methods, per key (seconds)."""

    def __init__(self):
        self.acc: dict[str, float] = defaultdict(float)

    def wrap(self, obj, name: str, key: str):
        """Replace obj.name (a bound method) by a timing wrapper stored on the instance."""
        orig = getattr(obj, name)
        orig = getattr(orig, "__bench_orig__", orig)  # never wrap twice
        acc, pc = self.acc, time.perf_counter

        def timed(*a, **k):
            t0 = pc()
            try:
                return orig(*a, **k)
            finally:
                acc[key] += pc() - t0

        timed.__bench_orig__ = orig
        setattr(obj, name, timed)

    def snapshot(self) -> dict[str, float]:
        return dict(self.acc)

    def restore(self, snap: dict[str, float]):
        self.acc.clear()
        self.acc.update(snap)


def _blocks(total: int, n_blocks: int) -> list[int]:
    n_blocks = max(1, min(n_blocks, total))
    base, extra = divmod(total, n_blocks)
    return [base + (1 if i < extra else 0) for i in range(n_blocks)]


# parts of the env step: detail key -> summary key
DETAIL = {"sumo_step": "sumo_step", "vehicle_ids": "queries", "others": "queries", "tls_states": "queries",
          "place_ego": "queries", "top_up": "queries", "raster": "raster", "events": "events"}
SUMMARY = ("sumo_step", "queries", "raster", "events", "other")


def measure_raw(scenario: str, vehicles: int, steps: int, n_blocks: int, seed: int = 0, control: str = "full") -> dict:
    """libsumo alone with the env's options (those of `control`: the sublane model for 'full' only) and
    traffic: top-up + step + all poses per step."""
    from .bridge import SumoBridge
    from .config import EnvConfig, merge
    from .netmap import NetMap
    from .scenario import load
    from .traffic import start_traffic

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
    from . import make
    from .drivers import RuleDriver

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


def _round(x, nd=3):
    if isinstance(x, float):
        return round(x, nd)
    if isinstance(x, dict):
        return {k: _round(v, nd) for k, v in x.items()}
    if isinstance(x, list):
        return [_round(v, nd) for v in x]
    return x


# ------------------------------------------------------------------------------------
# Sections
# ------------------------------------------------------------------------------------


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

    from .dataset import DatasetConfig, build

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


# ------------------------------------------------------------------------------------
# Meta and CLI
# ------------------------------------------------------------------------------------


def _loadavg():
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except (AttributeError, OSError):
        return None


def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def meta(args, sections: list[str], wall_s: float, loadavg_start=None) -> dict:
    import importlib.metadata as md

    import cv2

    from .config import EnvConfig

    def ver(p):
        try:
            return md.version(p)
        except md.PackageNotFoundError:
            return None

    bev = EnvConfig().bev
    try:
        affinity = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        affinity = None
    return {
        "sections": sections,
        "machine": {"platform": platform.platform(), "cpu": _cpu_model(), "cpu_count": os.cpu_count(),
                    "cpus_usable": affinity, "python": platform.python_version(),
                    "loadavg_start": loadavg_start,
                    "loadavg_end": _loadavg()},
        "sumo_version": ver("libsumo"), "numpy": np.__version__, "opencv": cv2.__version__,
        "steps": args.steps, "blocks": args.blocks, "statistic": "median over blocks", "seed": args.seed,
        "policy": args.policy, "control": EnvConfig().control,
        "bev": {"height": bev.height, "width": bev.width, "metres_per_pixel": bev.metres_per_pixel,
                "channels": 11},
        "target": dict(TARGET),
        "wall_s": round(wall_s, 1),
        "time": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }


def _csv(type_):
    def parse(s: str):
        try:
            vals = [type_(v.strip()) for v in s.split(",") if v.strip()]
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a comma-separated list, got {s!r}") from None
        if not vals:
            raise argparse.ArgumentTypeError("empty list")
        return vals

    return parse


class _HelpFormatter(argparse.ArgumentDefaultsHelpFormatter, argparse.RawDescriptionHelpFormatter):
    pass


def parse_args(argv=None, prog: str = "python -m sumo_bev.bench"):
    p = argparse.ArgumentParser(prog=prog, description=__doc__, formatter_class=_HelpFormatter,
                                epilog="registered sections: " + ", ".join(f"{s.name} ({s.help})" for s in SECTIONS.values()))
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout (progress on stderr)")
    p.add_argument("--scenarios", type=_csv(str), default=",".join(SCENARIOS), help="comma-separated scenario names")
    p.add_argument("--vehicles", type=_csv(int), default=",".join(map(str, VEHICLES)), help="comma-separated vehicle counts")
    p.add_argument("--steps", type=int, default=5000, help="timed steps per measurement (raw and env each)")
    p.add_argument("--blocks", type=int, default=5, help="the timed steps are split into this many blocks; "
                                                         "rates are the median block")
    p.add_argument("--seed", type=int, default=0, help="SUMO/traffic seed (raw) and env seed")
    p.add_argument("--policy", choices=("scripted", "constant"), default="scripted",
                   help="env actions: the rule driver (sumo_bev.drivers), or the constant (0, 0) action")
    p.add_argument("--only", choices=sorted(SECTIONS), default=None, help="run only this section")
    a = p.parse_args(argv)
    if a.steps < 1:
        p.error("--steps must be >= 1")
    if a.blocks < 1:
        p.error("--blocks must be >= 1")
    if any(n < 0 for n in a.vehicles):
        p.error("--vehicles must be >= 0")
    from .scenario import load, ScenarioError

    for s in a.scenarios:
        try:
            load(s)
        except (ScenarioError, Exception) as e:  # noqa: BLE001 - report any failure to load as a usage error
            p.error(f"--scenarios: {s}: {e}")
    return a


def main(argv=None, prog: str = "python -m sumo_bev.bench") -> int:
    """Run the registered sections (``--only NAME``: one); ``training.bench`` calls it after registering its own."""
    args = parse_args(argv, prog)
    names = [args.only] if args.only else list(SECTIONS)
    # anything written to stdout by native code (SUMO) goes to stderr; the JSON goes to the real stdout
    sys.stdout.flush()
    real_stdout = os.dup(1)
    os.dup2(2, 1)
    t0 = time.perf_counter()
    load0 = _loadavg()
    try:
        out: dict[str, Any] = {}
        for name in names:
            log(f"section {name} ...")
            out[name] = SECTIONS[name].run(args)
        out["meta"] = meta(args, names, time.perf_counter() - t0, load0)
    finally:
        sys.stdout.flush()
        os.dup2(real_stdout, 1)
        os.close(real_stdout)
    log(f"done in {out['meta']['wall_s']:.1f} s")
    if args.json:
        sys.stdout.write(json.dumps(out, indent=2) + "\n")
    else:
        for name in names:
            sec = SECTIONS[name]
            print(f"== {name}")
            print(sec.table(out[name]) if sec.table else json.dumps(out[name], indent=2))
        m = out["meta"]
        print(f"\n{m['machine']['cpu']}, {m['machine']['cpus_usable']} CPUs; SUMO {m['sumo_version']}; "
              f"{m['bev']['height']}x{m['bev']['width']} BEV; {m['steps']} steps in {m['blocks']} blocks (median); "
              f"{m['wall_s']:.0f} s")
    sys.stdout.flush()
    return 0


if __name__ == "__main__":
    sys.exit(main())
