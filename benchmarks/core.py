"""The benchmark harness: a registry of sections, timers, machine facts and the CLI of ``python -m benchmarks``.

A section is ``fn(args) -> JSON-able`` decorated with ``@section("name")`` (optionally ``table=fn(value) -> str``
for the text output). Rates are medians over ``--blocks`` equal blocks of the timed steps (the machine is noisy);
progress goes to stderr; with ``--json`` only the JSON object goes to stdout.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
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


def _round(x, nd=3):
    if isinstance(x, float):
        return round(x, nd)
    if isinstance(x, dict):
        return {k: _round(v, nd) for k, v in x.items()}
    if isinstance(x, list):
        return [_round(v, nd) for v in x]
    return x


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

    from sumo_bev.config import EnvConfig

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


def parse_args(argv=None, prog: str = "python -m benchmarks", description: str = ""):
    p = argparse.ArgumentParser(prog=prog, description=description, formatter_class=_HelpFormatter,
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
    p.add_argument("--data", default=None, metavar="DIR",
                   help="BEV dataset of the vae section (default: a small synthetic one, written to a temporary folder)")
    a = p.parse_args(argv)
    if a.steps < 1:
        p.error("--steps must be >= 1")
    if a.blocks < 1:
        p.error("--blocks must be >= 1")
    if any(n < 0 for n in a.vehicles):
        p.error("--vehicles must be >= 0")
    from sumo_bev.scenario import ScenarioError, load

    for s in a.scenarios:
        try:
            load(s)
        except (ScenarioError, Exception) as e:  # noqa: BLE001 - report any failure to load as a usage error
            p.error(f"--scenarios: {s}: {e}")
    return a


def main(argv=None, prog: str = "python -m benchmarks", description: str = "") -> int:
    """Run the registered sections (``--only NAME``: one); ``python -m benchmarks`` registers them all first."""
    args = parse_args(argv, prog, description)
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

