"""The torch device a config or command line names: ``auto`` (CUDA if available, else CPU), ``cpu``, ``cuda[:N]``."""
from __future__ import annotations

import torch

from sumo_bev.config import ConfigError


def resolve_device(name, what: str = "device") -> torch.device:
    """torch.device for ``name``; ConfigError naming ``what`` (the field or flag) for an unknown
    name or CUDA requested where it is not available."""
    name = str(name)
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        dev = torch.device(name)
    except (RuntimeError, ValueError):
        raise ConfigError(f"{what}: {name!r} is not a device: use auto, cpu or cuda[:N]") from None
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise ConfigError(f"{what}: {name!r} requested but CUDA is not available (torch {torch.__version__})")
    return dev
