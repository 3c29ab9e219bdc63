"""python -m sumo_bev.dataset build|inspect: the dataset builder's command line."""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from ..cli import add_config_args, config_overrides
from ..config import ConfigError, from_dict, load_yaml
from ..dataset_format import DatasetError
from ..distributed import add_executor_args
from . import __doc__ as PACKAGE_DOC
from .build import build
from .config import DatasetConfig
from .inspection import inspect

BUILD_FLAGS = ["frames", "scenarios", "vehicles", "aggressive", "seed", "episodes_per_shard", "compression"]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m sumo_bev.dataset", description=PACKAGE_DOC.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    b = sub.add_parser("build", help="build or resume a dataset")
    b.add_argument("out", help="output directory")
    b.add_argument("--config", help="DatasetConfig YAML (fields of sumo_bev.dataset.DatasetConfig)")
    add_config_args(b, DatasetConfig, BUILD_FLAGS, title="dataset settings (override the --config file)")
    b.add_argument("--workers", type=int, default=None, help="worker processes (default: CPU cores)")
    add_executor_args(b, "--workers processes of this machine", "one Ray task per shard",
                      "start Ray here (--address: the old name of --ray-address)", aliases=("--address",))
    b.add_argument("--max-shards", type=int, default=None, help=argparse.SUPPRESS)
    i = sub.add_parser("inspect", help="counts, channel statistics and a PNG of samples")
    i.add_argument("path")
    i.add_argument("--png", default=None, help="PNG path (default PATH/samples.png)")
    a = ap.parse_args(argv)
    from ..bridge import SimulationError
    from ..scenario import ScenarioError

    try:
        if a.cmd == "build":
            data = load_yaml(a.config) if a.config else {}
            data.update(config_overrides(a, DatasetConfig, BUILD_FLAGS))
            cfg = from_dict(DatasetConfig, data)
            t = time.time()
            man = build(a.out, cfg, a.workers, a.executor, a.ray_address, max_shards=a.max_shards)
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
