"""The one named specification of the BEV channels (README, *Observation: the 11 BEV channels*).

Written into every dataset and checkpoint (:func:`spec`); readers compare it with
:func:`check_spec` so that a model is never fed channels in another order.
"""
from __future__ import annotations

import numpy as np

CHANNELS: tuple[str, ...] = (
    "road",              # drivable area: lanes and junction areas
    "lane_lines",        # lane boundaries of normal lanes
    "lane_centres",      # centre lines of all lanes, including paths through junctions
    "route",             # the ego's planned path, drawn with a lane's width
    "vehicles",          # other vehicles now
    "vehicles_history",  # other vehicles over the past history_s, older = dimmer
    "ego",               # the ego now
    "ego_history",       # the ego over the past history_s, older = dimmer
    "tl_green",          # controlled links (stop line + path through the junction) showing green
    "tl_yellow",         # ... showing yellow (y, Y, u)
    "tl_red",            # ... showing red (r, R)
)
INDEX = {name: i for i, name in enumerate(CHANNELS)}

# RGB composite: channels painted in this order, each blended over what is below by its value/255
RGB_ORDER = ("road", "lane_centres", "lane_lines", "route", "tl_red", "tl_yellow", "tl_green",
             "vehicles_history", "vehicles", "ego_history", "ego")  # open links over closed ones, cars on top
PALETTE = {
    "road": (70, 70, 70),
    "lane_centres": (110, 110, 110),
    "lane_lines": (230, 230, 230),
    "route": (40, 100, 160),
    "vehicles_history": (120, 60, 140),
    "vehicles": (230, 60, 230),
    "ego_history": (30, 120, 60),
    "ego": (60, 230, 90),
    "tl_green": (0, 255, 0),
    "tl_yellow": (255, 220, 0),
    "tl_red": (255, 0, 0),
}

# SUMO signal state characters -> channel
TL_CHANNEL = {"G": "tl_green", "g": "tl_green", "y": "tl_yellow", "Y": "tl_yellow", "u": "tl_yellow",
              "r": "tl_red", "R": "tl_red"}


def spec() -> dict:
    """JSON-able description of the channels, to store beside data and weights."""
    return {"channels": list(CHANNELS), "rgb_order": list(RGB_ORDER),
            "palette": {k: list(v) for k, v in PALETTE.items()}}


def check_spec(other: dict, where: str) -> None:
    """Raise ValueError naming `where` if `other` lists different channels than this code."""
    got = list((other or {}).get("channels", []))
    if got != list(CHANNELS):
        raise ValueError(f"{where}: channel spec {got} does not match this code's channels {list(CHANNELS)}")


_ORDER_IDX = np.array([INDEX[n] for n in RGB_ORDER])
_ORDER_RGB = np.array([PALETTE[n] for n in RGB_ORDER], dtype=np.float32)


def to_rgb(bev: np.ndarray) -> np.ndarray:
    """RGB composite (H, W, 3) uint8 of a (11, H, W) uint8 BEV (or (B, 11, H, W) -> (B, H, W, 3)).

    Channels are blended over black in RGB_ORDER, each with opacity value/255:
    rgb = sum_k colour_k * a_k * prod_{j painted after k} (1 - a_j).
    """
    x = np.asarray(bev)
    if x.ndim == 4:
        return np.stack([to_rgb(b) for b in x])
    _, H, W = x.shape
    a = x[_ORDER_IDX].reshape(len(_ORDER_IDX), H * W).astype(np.float32) * (1.0 / 255.0)
    w = np.empty_like(a)
    through = np.ones(H * W, dtype=np.float32)  # share of light passing the layers above
    for k in range(len(_ORDER_IDX) - 1, -1, -1):
        np.multiply(a[k], through, out=w[k])
        through -= w[k]  # through *= (1 - a_k)
    out = (_ORDER_RGB.T @ w).T + 0.5
    return out.clip(0, 255).astype(np.uint8).reshape(H, W, 3)
