"""The ego vehicle: kinematic bicycle model, its actions (discrete, or a continuous command) and a route tracker.

State is world frame: centre (x, y) in metres, yaw in radians (CCW from east), speed in
m/s. The model integrates at the simulation step (0.1 s by default); the result is
placed into SUMO each step by the bridge (moveToXY), so other vehicles see it.
"""
from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np

from .config import CONTROLS, EgoConfig
from .geometry import Polyline

TRACKED = ("speed", "accel")
"""The control modes in which the route tracker (:func:`pure_pursuit`) steers."""


@dataclass
class EgoState:
    x: float
    y: float
    yaw: float
    speed: float
    steer: float = 0.0
    """Last steering command, fraction of max wheel angle (positive = left)."""
    accel: float = 0.0
    """Last longitudinal acceleration, m/s^2."""
    lateral_accel: float = 0.0
    """Last lateral acceleration v * yaw_rate, m/s^2."""

    @property
    def pose(self) -> np.ndarray:
        return np.array([self.x, self.y, self.yaw])


def action_table(cfg: EgoConfig, control: str) -> np.ndarray:
    """Rows (accel command, steer command) per discrete action.

    full: every (accel, steer) pair, accel major: with the defaults action 4 = (0, 0);
    speed: one row per accel command, steer = NaN (the tracker steers);
    accel: the same rows as speed: the levels the reference drivers choose among (the env's action is the
    command itself, :func:`accel_command`).
    """
    if control == "full":
        return np.array(list(itertools.product(cfg.accel_levels, cfg.steer_levels)), dtype=np.float64)
    if control in TRACKED:
        return np.array([[a, np.nan] for a in cfg.accel_levels], dtype=np.float64)
    raise ValueError(f"control must be one of {', '.join(CONTROLS)}, got {control!r}")


def accel_command(action) -> float:
    """The longitudinal command in [-1, 1] of a control='accel' action (a number or shape (1,)): finite values are
    clipped to [-1, 1]; NaN / inf and other shapes are a ValueError."""
    try:
        a = np.asarray(action, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"action must be a longitudinal command in [-1, 1] (a number or shape (1,)), "
                         f"got {action!r}") from None
    if a.shape not in ((), (1,)):
        raise ValueError(f"action must be a longitudinal command in [-1, 1] (a number or shape (1,)), got shape "
                         f"{a.shape}")
    v = float(a.reshape(()))
    if not math.isfinite(v):
        raise ValueError(f"action {v} is not finite: control 'accel' takes a command in [-1, 1]")
    return min(1.0, max(-1.0, v))


def longitudinal_accel(cfg: EgoConfig, command: float, speed: float) -> float:
    """m/s^2 from a command in [-1, 1]: throttle * max_accel, brake * max_brake, else coasting."""
    if command > 0:
        return command * cfg.max_accel
    if command < 0:
        return command * cfg.max_brake
    return -cfg.coast_decel if speed > 0 else 0.0


def pure_pursuit(cfg: EgoConfig, state: EgoState, path: Polyline, seg_hint: int | None = None) -> float:
    """Steering command (fraction of max wheel angle, clipped to [-1, 1]) to follow `path`.

    seg_hint: a route segment index near the ego (speeds up the projection).
    """
    lookahead = max(cfg.tracker_lookahead_min_m, state.speed * cfg.tracker_lookahead_s)
    rear = np.array([state.x - math.cos(state.yaw) * cfg.wheelbase_m / 2, state.y - math.sin(state.yaw) * cfg.wheelbase_m / 2])
    _, s, _ = path.project(rear, seg_hint)
    target, _ = path.point_at(s + lookahead + cfg.wheelbase_m / 2)
    dx, dy = target[0] - rear[0], target[1] - rear[1]
    alpha = math.atan2(dy, dx) - state.yaw
    ld = max(math.hypot(dx, dy), 1e-3)
    delta = math.atan2(2.0 * cfg.wheelbase_m * math.sin(alpha), ld)
    return float(np.clip(delta / math.radians(cfg.max_steer_deg), -1.0, 1.0))


def step_bicycle(cfg: EgoConfig, state: EgoState, accel_cmd: float, steer_cmd: float, dt: float) -> EgoState:
    """One step of the kinematic bicycle model (reference point: vehicle centre)."""
    a = longitudinal_accel(cfg, accel_cmd, state.speed)
    v0 = state.speed
    v1 = float(np.clip(v0 + a * dt, 0.0, cfg.max_speed))
    delta = steer_cmd * math.radians(cfg.max_steer_deg)
    # slip angle at the centre for a bicycle with the centre midway between the axles
    beta = math.atan(0.5 * math.tan(delta))
    v = 0.5 * (v0 + v1)
    yaw_rate = v * math.cos(beta) * math.tan(delta) / cfg.wheelbase_m
    yaw1 = state.yaw + yaw_rate * dt
    mid_yaw = state.yaw + 0.5 * yaw_rate * dt + beta
    x1 = state.x + v * math.cos(mid_yaw) * dt
    y1 = state.y + v * math.sin(mid_yaw) * dt
    yaw1 = (yaw1 + math.pi) % (2 * math.pi) - math.pi
    return EgoState(x1, y1, yaw1, v1, steer=steer_cmd, accel=(v1 - v0) / dt, lateral_accel=v * yaw_rate)
