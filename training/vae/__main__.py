"""Train the multi-head VAE (paper §IV-B, §V-B) on a sumo-bev dataset (``python -m training.vae``).

    python -m training.vae --data data/bev --out runs/vae/full                  # cpu profile
    python -m training.vae --data data/bev --out runs/vae/rec --heads rec
    python -m training.vae --data data/bev --out runs/vae/p --profile paper --device cuda

Hyper-parameters live in :class:`training.vae.config.VAEConfig` (one docstring per field, the help
of its flag). Precedence: dataclass defaults (= the paper profile) < ``--profile`` overrides <
``--config`` YAML < ``--set FIELD=VALUE`` < the flags. The resolved configuration is written to
``OUT/config.yaml``.

What a run writes into ``OUT`` and how it resumes: :mod:`training.vae.train`.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from sumo_bev.cli import add_config_args, config_overrides
from sumo_bev.config import ConfigError, merge, parse_sets

from ..data import DatasetError
from .checkpoint import checkpoint_config, load_checkpoint
from .config import PROFILES, VAEConfig, make_config
from .train import train

FLAGS = ("data", "heads", "fraction", "device", "epochs", "max_steps", "batch_size", "lr", "channels", "latent_dim",
         "seed", "loader", "progress")
"""The VAEConfig fields with a flag of their own (any field: ``--set FIELD=VALUE``)."""


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m training.vae", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog="Any VAEConfig field can be set with --set FIELD=VALUE (YAML value). A flag's [default] is "
                                       "VAEConfig's (the paper profile); --profile cpu, the default of a new run, "
                                       "changes some (training/vae/config.py PROFILES).")
    p.add_argument("--out", help="run directory, e.g. runs/vae/NAME (resumed if it holds checkpoint.pt)")
    p.add_argument("--profile", choices=sorted(PROFILES), default=None,
                   help="cpu (reduced, default for new runs) or paper (ResNet-18 width 64, for a GPU)")
    p.add_argument("--config", help="YAML file of VAEConfig fields (applied after the profile)")
    p.add_argument("--set", action="append", metavar="FIELD=VALUE", help="override any config field")
    p.add_argument("--resume", action="store_true", help="require and continue OUT/checkpoint.pt")
    add_config_args(p, VAEConfig, FLAGS, title="settings (VAEConfig)")
    return p


def main(argv=None) -> int:
    p = build_parser()
    a = p.parse_args(argv)
    try:
        over = parse_sets(a.set)
        over.update(config_overrides(a, VAEConfig, FLAGS))
        if not a.out:
            p.error("--out is required")
        ck_path = Path(a.out) / "checkpoint.pt"
        if ck_path.is_file() and a.profile is None and a.config is None:
            # resuming without restating the settings: start from the checkpoint's configuration
            base = checkpoint_config(load_checkpoint(ck_path), ck_path)
            cfg = merge(base, over)
        else:
            cfg = make_config(a.profile, a.config, **over)
        summary = train(cfg, a.out, resume=True if a.resume else None)
    except (ConfigError, DatasetError, ValueError, OSError) as e:  # OSError: FileNotFoundError, OutputError
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(json.dumps(summary, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
