"""Affordances read from the BEV observation itself: three distances ahead of the ego, in metres.

The frozen VAE's 20-number mean keeps where the queue is, but not to the metre: the agents rolled
into stopped cars from 1-4 pixels away (docs/results/agents, section 7). These distances are
computed from the same uint8 BEV the encoder sees (not from the simulation), with the renderer's
geometry (:class:`sumo_bev.config.BEVConfig`: ego centre at ``ahead_m`` from the top row and
``side_m`` from the left column, heading up, ``metres_per_pixel``):

* ``free``: from the ego's front bumper to the nearest pixel ahead that is on the route
  (``route`` channel > 1/2) and occupied by another vehicle now (``vehicles`` > 1/2);
* ``trail``: the same for the other vehicles' last ``history_s`` (``vehicles_history`` > 0):
  equal to ``free`` behind a car that stands, shorter behind one that drives away;
* ``stop``: to the nearest route pixel ahead that shows red or yellow and not green (``tl_red``
  or ``tl_yellow`` > 1/2, ``tl_green`` <= 1/2). None when a green route pixel is nearer (the
  ego's own link is green; red links that cross the route inside the junction come after its
  green path) and none while the ego itself stands on such a pixel (it is past the stop line
  and must clear the junction).

"Ahead" = in front of the front bumper (forward coordinate >= ego length / 2); the distance is
Euclidean in the ego frame from the bumper's centre. Each enters the state as exp(-d / scale)
(1 at contact, 0 when nothing is in view): 4 m for ``free`` and ``trail``, where a 0.5 s decision
decides between a stop and a crash, and 15 m for ``stop``, the braking distance from ~8 m/s.
"""
from __future__ import annotations

import math

import torch

from sumo_bev import channels
from sumo_bev.config import BEVConfig

NAMES = ("free", "trail", "stop")
SCALES_M = {"free": 4.0, "trail": 4.0, "stop": 15.0}
"""Metres over which each affordance falls from 1 to 1/e."""
_C = channels.INDEX


class BEVAffordances:
    """(B, 11, H, W) float BEV in [0, 1] -> (B, 3) affordances exp(-d / scale) of (free, trail, stop)."""

    def __init__(self, bev: BEVConfig, ego_length_m: float, device="cpu"):
        m = bev.metres_per_pixel
        rows = torch.arange(bev.height, dtype=torch.float32)
        cols = torch.arange(bev.width, dtype=torch.float32)
        fwd = bev.ahead_m - (rows[:, None] + 0.5) * m  # forward coordinate of each pixel centre, metres
        left = bev.side_m - (cols[None, :] + 0.5) * m
        front = ego_length_m / 2.0
        d = torch.sqrt((fwd - front).clamp(min=0.0) ** 2 + left ** 2)
        self.distance = torch.where(fwd >= front, d, torch.full_like(d, math.inf)).to(device)
        """(H, W) metres from the front bumper's centre; inf behind it."""
        self.scales = torch.tensor([SCALES_M[n] for n in NAMES], device=device)
        self.geometry = {"height": bev.height, "width": bev.width, "ahead_m": bev.ahead_m, "side_m": bev.side_m,
                         "metres_per_pixel": m, "ego_length_m": ego_length_m}

    @property
    def dim(self) -> int:
        return len(NAMES)

    def distances(self, x: torch.Tensor) -> torch.Tensor:
        """Metres (B, 3) to the nearest free / trail / stop pixel ahead; inf when there is none."""
        if tuple(x.shape[-2:]) != tuple(self.distance.shape):
            raise ValueError(f"BEV of {tuple(x.shape[-2:])} pixels, but the affordances were set up for "
                             f"{tuple(self.distance.shape)} ({self.geometry})")
        route = x[:, _C["route"]] > 0.5
        cars = route & (x[:, _C["vehicles"]] > 0.5)
        trail = route & ((x[:, _C["vehicles_history"]] > 0.0) | (x[:, _C["vehicles"]] > 0.5))
        closed = ((x[:, _C["tl_red"]] > 0.5) | (x[:, _C["tl_yellow"]] > 0.5)) & (x[:, _C["tl_green"]] <= 0.5)
        on_closed = (closed & (x[:, _C["ego"]] > 0.5)).flatten(1).any(dim=1)
        green = route & (x[:, _C["tl_green"]] > 0.5)
        inf = torch.tensor(math.inf, device=x.device)
        d = torch.stack([torch.where(mask, self.distance, inf).flatten(1).amin(dim=1)
                         for mask in (cars, trail, route & closed, green)], dim=1)
        d[:, 2] = torch.where(on_closed | (d[:, 3] <= d[:, 2]), inf, d[:, 2])
        return d[:, :3]

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        return torch.exp(-self.distances(x) / self.scales)
