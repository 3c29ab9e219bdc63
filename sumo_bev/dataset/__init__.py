"""The BEV dataset builder: SUMO-driven ego ("autopilot"), self-supervised 2 s plan / prediction labels.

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

Modules: :mod:`.config` (DatasetConfig), :mod:`.episodes` (one shard's episodes in one process), :mod:`.build`
(build / resume over worker processes or Ray), :mod:`.inspection` (statistics and samples), ``__main__`` (the CLI).
"""
from ..dataset_format import DatasetError, load_manifest
from .build import build
from .config import DatasetConfig, episode_seed
from .episodes import EpisodeRunner, Recording, build_shard, close_runners
from .inspection import inspect

__all__ = ["DatasetConfig", "DatasetError", "EpisodeRunner", "Recording", "build", "build_shard", "close_runners",
           "episode_seed", "inspect", "load_manifest"]
