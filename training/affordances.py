"""Affordances read from the BEV observation itself: three distances ahead of the ego (metres) and its speed.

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

A fourth reading, ``speed``, is the ego's own speed in m/s read from its ``ego_history`` channel:
the distance (forward coordinate) from the rearmost pixel of the ego box now to the rearmost pixel
of its box ``history_s`` ago, over ``history_s`` -- an average over the last 1.5 s, resolved to
one pixel over 1.5 s (0.5 m/s). When that old box is cut off by the bottom edge (above ~6.8 m/s by
default), the oldest history frame still in view (told apart by its intensity) is used. It enters
the state as speed / 10 m/s. The latent mean carries the ego's speed poorly (a ridge probe: R^2
0.67 on the roundabout, 2 m/s read for a stopped ego), and a Q-function that does not know whether
the car stands cannot learn to start it.
"""
from __future__ import annotations

import math

import torch

from sumo_bev import channels
from sumo_bev.config import BEVConfig
from sumo_bev.raster import history_level

DISTANCES = ("free", "trail", "stop")
NAMES = DISTANCES + ("speed",)
"""Every affordance, in state order."""
LEGACY = DISTANCES
"""The set of policies trained before ``speed`` existed (their config has no ``affordances`` field)."""
SCALES_M = {"free": 4.0, "trail": 4.0, "stop": 15.0}
"""Metres over which each distance falls from 1 to 1/e."""
SPEED_SCALE = 10.0
"""m/s that read as 1 in the state."""
_C = channels.INDEX


def names_problem(names) -> str | None:
    """Why ``names`` is not a valid affordance set (empty, unknown or repeated names), or None."""
    if not names or not set(names) <= set(NAMES) or len(set(names)) != len(names):
        return f"needs distinct names from {list(NAMES)}, got {list(names)}"
    return None


class BEVAffordances:
    """(B, 11, H, W) float BEV in [0, 1] -> (B, len(names)) affordances: exp(-d / scale) of the distances
    (free, trail, stop) and speed / 10 m/s, in the order of ``names``."""

    def __init__(self, bev: BEVConfig, ego_length_m: float, device="cpu", names=NAMES, step_length: float = 0.1):
        """step_length: the simulation step (s), which with ``bev.history_stride`` dates the history frames."""
        problem = names_problem(names)
        if problem:
            raise ValueError(f"affordances: {problem}")
        self.names = tuple(names)
        m = bev.metres_per_pixel
        rows = torch.arange(bev.height, dtype=torch.float32)
        cols = torch.arange(bev.width, dtype=torch.float32)
        fwd = bev.ahead_m - (rows[:, None] + 0.5) * m  # forward coordinate of each pixel centre, metres
        left = bev.side_m - (cols[None, :] + 0.5) * m
        front = ego_length_m / 2.0
        d = torch.sqrt((fwd - front).clamp(min=0.0) ** 2 + left ** 2)
        self.distance = torch.where(fwd >= front, d, torch.full_like(d, math.inf)).to(device)
        """(H, W) metres from the front bumper's centre; inf behind it."""
        self.forward = fwd.to(device)
        """(H, 1) forward coordinate of each pixel row's centre, metres (ego frame)."""
        self.bottom_m = float(fwd[-1, 0])
        ages = bev.history_ages(step_length)
        self.frames = [(history_level(k, len(ages)), a * step_length) for k, a in enumerate(ages)]
        """(intensity, age in s) of each ego history frame, oldest first."""
        self.scales = torch.tensor([SCALES_M[n] for n in DISTANCES], device=device)
        self._pick = [NAMES.index(n) for n in self.names]
        self.geometry = {"height": bev.height, "width": bev.width, "ahead_m": bev.ahead_m, "side_m": bev.side_m,
                         "metres_per_pixel": m, "ego_length_m": ego_length_m, "names": list(self.names),
                         "history_frames": [[lv, round(age, 6)] for lv, age in self.frames]}

    @property
    def dim(self) -> int:
        return len(self.names)

    def _check(self, x: torch.Tensor) -> None:
        if tuple(x.shape[-2:]) != tuple(self.distance.shape):
            raise ValueError(f"BEV of {tuple(x.shape[-2:])} pixels, but the affordances were set up for "
                             f"{tuple(self.distance.shape)} ({self.geometry})")

    def distances(self, x: torch.Tensor) -> torch.Tensor:
        """Metres (B, 3) to the nearest free / trail / stop pixel ahead; inf when there is none."""
        self._check(x)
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

    def speed(self, x: torch.Tensor) -> torch.Tensor:
        """The ego's mean speed over its drawn history (B,), m/s; 0 without history."""
        self._check(x)
        v = torch.zeros(x.shape[0], device=x.device)
        if not self.frames:
            return v
        inf = torch.tensor(math.inf, device=x.device)

        def rearmost(mask):      # (B,) smallest forward coordinate of a set pixel, inf when none
            return torch.where(mask, self.forward, inf).flatten(1).amin(dim=1)

        now = rearmost(x[:, _C["ego"]] > 0.5)
        hist = (x[:, _C["ego_history"]] * 255.0).round()
        oldest = rearmost(hist > 0)                        # the oldest box's rear edge, whatever overdrew it
        found = torch.isfinite(oldest) & (oldest > self.bottom_m)
        v = torch.where(found, (now - oldest).clamp(min=0.0) / self.frames[0][1], v)
        for level, age in self.frames[1:]:                 # cut off at the bottom: the oldest frame in view
            r = rearmost(hist == level)
            ok = ~found & torch.isfinite(r) & (r > self.bottom_m)
            v = torch.where(ok, (now - r).clamp(min=0.0) / age, v)
            found = found | ok
        return v

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        parts = [torch.exp(-self.distances(x) / self.scales)]
        if "speed" in self.names:
            parts.append((self.speed(x) / SPEED_SCALE)[:, None])
        return torch.cat(parts, dim=1)[:, self._pick]
