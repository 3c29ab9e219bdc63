"""The command line of ``python -m sumo_bev.scenario``: ``list``, ``build``, ``export`` and ``new``."""
from __future__ import annotations

import argparse
import sys

from ..config import ConfigError
from . import __doc__ as SCENARIO_DOC
from . import ScenarioError, available, export, load, load_spec
from .new import new


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m sumo_bev.scenario", description=SCENARIO_DOC.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    sub.add_parser("list", help="list shipped scenarios")
    b = sub.add_parser("build", help="build (netconvert) and check a scenario")
    b.add_argument("scenario")
    e = sub.add_parser("export", help="write a .sumocfg for sumo-gui")
    e.add_argument("scenario")
    e.add_argument("dir")
    e.add_argument("--vehicles", type=int, default=100)
    e.add_argument("--aggressive", type=float, default=0.2)
    e.add_argument("--seed", type=int, default=0)
    e.add_argument("--duration", type=float, default=600.0, help="seconds of sample demand")
    n = sub.add_parser("new", help="write a scenario YAML for a junction of a SUMO net or OSM file "
                                   "(sumo_bev/scenario/new.py)")
    src = n.add_mutually_exclusive_group(required=True)
    src.add_argument("--net", help="a built SUMO net (.net.xml)")
    src.add_argument("--osm", help="an OpenStreetMap file (.osm), built with netconvert")
    n.add_argument("--out", help="scenario YAML to write (needed unless --list)")
    n.add_argument("--junction", help="junction id (default: the signalised junction with most approaches)")
    n.add_argument("--through", metavar="IN,OUT", help="the ego's approach edge and leaving edge")
    n.add_argument("--tls", choices=["keep", "fixed"], default="keep",
                   help="keep the net's signal programs, or rebuild fixed-time ones")
    n.add_argument("--crop", type=float, metavar="M", help="keep only edges within M metres of the junction (--net)")
    n.add_argument("--list", action="store_true", help="list the junctions and their approaches, write nothing")
    a = ap.parse_args(argv)
    try:
        if a.cmd == "list":
            for name, p in available().items():
                spec = load_spec(p)
                print(f"{name:16s} {spec.description}")
        elif a.cmd == "build":
            sc = load(a.scenario)
            print(sc.net_file)
        elif a.cmd == "new":
            if a.out is None and not a.list:
                raise ScenarioError("scenario new: --out PATH.yaml is needed (or --list)")
            print(new(a.out or "list.yaml", net=a.net, osm=a.osm, junction=a.junction, through=a.through,
                      tls=a.tls, crop_m=a.crop, list_only=a.list))
        elif a.cmd == "export":
            cfg = export(a.scenario, a.dir, a.vehicles, a.aggressive, a.seed, a.duration)
            print(f"wrote {cfg}\nopen it with: sumo-gui -c {cfg}")
    except (ScenarioError, ConfigError, OSError) as err:   # (new.NewScenarioError is one)
        print(f"error: {err}", file=sys.stderr)
        return 2
    return 0
