"""How a BEV dataset is built: :class:`DatasetConfig` (validated like every config) and the episode seeds."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..config import BEVConfig, EnvConfig, SimConfig, TrafficConfig, checker
from ..dataset_format import COMPRESSIONS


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
    """Background vehicles of every episode."""
    aggressive: float = 0.2
    """Share of aggressive background drivers (they run red lights), in [0, 1]."""
    ignore_foe_prob: float = 0.5
    """Probability that an aggressive driver ignores a foe vehicle at a junction (SUMO's jmIgnoreFoeProb)."""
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
    """Base seed: episode j of shard i always has the seed ``episode_seed(seed, i, j)``."""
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

