"""Typed configuration: dataclasses filled from YAML (``yaml.safe_load``) or keyword overrides.

Every field is validated on load; a bad value raises :class:`ConfigError` naming the
field by its dotted path (``bev.height``) and, for files, the file.
"""
from __future__ import annotations

import dataclasses
import math
import os
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path

import yaml


class ConfigError(ValueError):
    """A configuration value or file is invalid; the message names the field or file."""


def _type_name(tp) -> str:
    return getattr(tp, "__name__", str(tp))


def _coerce(value, tp, where: str):
    """Check/convert `value` to annotation `tp`; raise ConfigError naming `where`."""
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        errors = []
        for a in args:
            if a is type(None):
                continue
            try:
                return _coerce(value, a, where)
            except ConfigError as e:
                errors.append(str(e))
        raise ConfigError(errors[0] if errors else f"{where}: invalid value {value!r}")
    if dataclasses.is_dataclass(tp):
        if isinstance(value, tp):
            return value
        if not isinstance(value, dict):
            raise ConfigError(f"{where}: expected a mapping, got {type(value).__name__} {value!r}")
        return from_dict(tp, value, where)
    if origin in (list, tuple):
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{where}: expected a list, got {type(value).__name__} {value!r}")
        inner = args[0] if args else typing.Any
        out = [_coerce(v, inner, f"{where}[{i}]") for i, v in enumerate(value)]
        return out if origin is list else tuple(out)
    if origin is dict:
        if not isinstance(value, dict):
            raise ConfigError(f"{where}: expected a mapping, got {type(value).__name__} {value!r}")
        return dict(value)
    if tp is typing.Any:
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true/false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            if isinstance(value, float) and value.is_integer():
                return int(value)
            raise ConfigError(f"{where}: expected an integer, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where}: expected a number, got {value!r}")
        return float(value)
    if tp is str:
        if not isinstance(value, (str, os.PathLike)):
            raise ConfigError(f"{where}: expected a string, got {value!r}")
        return str(value)
    if isinstance(tp, type) and not isinstance(value, tp):
        raise ConfigError(f"{where}: expected {_type_name(tp)}, got {value!r}")
    return value


def from_dict(cls, data: dict, where: str = ""):
    """Build dataclass `cls` from a mapping; unknown keys, missing required keys and bad types raise ConfigError."""
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f"{where or cls.__name__}: expected a mapping, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        name = ".".join(p for p in (where, str(unknown[0])) if p)
        raise ConfigError(f"unknown field '{name}' (known: {', '.join(sorted(fields))})")
    presets = getattr(cls, "PRESETS", None)
    key = getattr(cls, "PRESET_FIELD", "preset")   # the field that names the preset
    if presets is not None and key in data:
        name = data[key]
        if name not in presets:
            where_p = ".".join(p for p in (where, key) if p)
            raise ConfigError(f"{where_p}: unknown preset {name!r}: choose one of {', '.join(presets)}")
        data = {**presets[name], **data}
    missing = [n for n, f in fields.items() if f.init and n not in data
               and f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING]
    if missing:
        name = ".".join(p for p in (where, missing[0]) if p)
        raise ConfigError(f"missing field '{name}'" + (f" (also missing: {', '.join(missing[1:])})" if missing[1:] else ""))
    kwargs = {}
    for k, v in data.items():
        kwargs[k] = _coerce(v, hints[k], f"{where}.{k}" if where else k)
    obj = cls(**kwargs)
    check = getattr(obj, "validate", None)
    if check is not None:
        check(where)
    return obj


def deep_merge(base: dict, updates: dict, replaces=None) -> dict:
    """A new dict: ``base`` with ``updates`` applied, nested dicts merged key by key (inputs unchanged).

    ``replaces(v)``: true for an update dict that replaces the old section whole instead.
    """
    out = dict(base)
    for k, v in (updates or {}).items():
        if isinstance(v, dict) and replaces is not None and replaces(v):
            out[k] = dict(v)
        elif isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = deep_merge(out[k], v, replaces)
        else:
            out[k] = v
    return out


def merge(obj, overrides: dict, where: str = ""):
    """A copy of dataclass `obj` with nested `overrides` applied (validated like from_dict).

    A section given with a ``preset`` replaces the section's old values (from_dict fills it from the preset).
    """
    return from_dict(type(obj), deep_merge(to_dict(obj), dict(overrides), lambda v: "preset" in v), where)


def parse_sets(items, example: str = "") -> dict:
    """Command-line ``--set KEY=VALUE`` items -> overrides dict; values read as YAML, dotted keys nest:
    ``sim.episode_length_s=20`` -> {'sim': {'episode_length_s': 20}}. ConfigError for an item without '='."""
    out: dict = {}
    for it in items or []:
        if "=" not in it:
            raise ConfigError(f"--set {it!r}: expected KEY=VALUE" + (f", e.g. {example}" if example else ""))
        k, v = it.split("=", 1)
        parts = [p for p in k.strip().split(".") if p]
        if not parts:
            raise ConfigError(f"--set {it!r}: the KEY before '=' is empty")
        node = out
        for p in parts[:-1]:
            node = node.setdefault(p, {})
        node[parts[-1]] = yaml.safe_load(v)
    return out


def to_dict(obj) -> dict:
    """Plain-data dict of a (nested) dataclass, suitable for YAML/JSON."""
    return dataclasses.asdict(obj)


def load_yaml(path) -> dict:
    """Read a YAML mapping with safe_load; errors name the file."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"config file not found: {p}")
    try:
        data = yaml.safe_load(p.read_text())
    except yaml.YAMLError as e:
        raise ConfigError(f"{p}: malformed YAML: {e}") from None
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f"{p}: expected a mapping at top level, got {type(data).__name__}")
    return data


def write_yaml(obj, path) -> None:
    """Write a dataclass (or dict) as YAML atomically (temp file + rename)."""
    from .atomic import write_text

    data = to_dict(obj) if dataclasses.is_dataclass(obj) else obj
    write_text(path, yaml.safe_dump(data, sort_keys=False))


def need(cond: bool, where: str, name: str, msg: str):
    """Raise ConfigError '<where>.<name>: <msg>' unless `cond` (the check every config's validate() uses)."""
    if not cond:
        raise ConfigError(f"{where + '.' if where else ''}{name}: {msg}")


VCLASSES = ("passenger", "private", "taxi", "bus", "coach", "delivery", "truck", "trailer", "emergency", "motorcycle",
            "moped", "bicycle", "scooter", "evehicle", "army", "authority", "vip", "hov", "custom1", "custom2",
            "tram", "rail_urban", "rail", "rail_electric", "rail_fast", "ship", "container", "cable_car", "subway",
            "aircraft", "wheelchair", "drone", "pedestrian")
"""SUMO's vehicle classes (vClass)."""


def need_vclass(vclass: str, where: str) -> None:
    need(vclass in VCLASSES, where, "vclass", f"unknown SUMO vehicle class {vclass!r}: choose one of {', '.join(VCLASSES)}")


def checker(where: str):
    """``need`` with `where` bound: ``need = checker(where); need(cond, name, msg)``."""
    return lambda cond, name, msg: need(cond, where, name, msg)


# --------------------------------------------------------------------------------------
# Environment configuration
# --------------------------------------------------------------------------------------


@dataclass
class BEVConfig:
    """Bird's-eye-view raster, ego-centred and heading up (docs/observation.md)."""

    height: int = 64
    """Rows (pixels)."""
    width: int = 64
    """Columns (pixels)."""
    ahead_m: float = 37.5
    """Metres covered in front of the ego centre (top rows)."""
    behind_m: float = 12.5
    """Metres covered behind the ego centre."""
    side_m: float = 25.0
    """Metres covered to each side of the ego centre."""
    history_s: float = 1.5
    """Motion history drawn in the *_history channels, seconds."""
    history_stride: int = 3
    """Simulation steps between drawn history frames (3 steps = 0.3 s at 0.1 s steps)."""

    @property
    def metres_per_pixel(self) -> float:
        return (self.ahead_m + self.behind_m) / self.height

    def history_ages(self, step_length: float) -> list[int]:
        """Simulation steps back of each drawn history frame, oldest first (``[15, 12, 9, 6, 3]`` by default)."""
        steps = int(round(self.history_s / step_length))
        return list(range(steps, 0, -self.history_stride)) if steps else []

    def validate(self, where=""):
        need(self.height >= 8 and self.width >= 8, where, "height/width", "must be >= 8 pixels")
        need(self.ahead_m > 0 and self.behind_m >= 0 and self.side_m > 0, where, "ahead_m/behind_m/side_m", "extents must be positive")
        mpp_w = 2 * self.side_m / self.width
        need(abs(mpp_w - self.metres_per_pixel) < 1e-6 * max(1.0, mpp_w), where, "side_m",
              f"pixels must be square: (ahead_m+behind_m)/height = {self.metres_per_pixel:.5f} m but 2*side_m/width = {mpp_w:.5f} m")
        need(self.history_s >= 0, where, "history_s", "must be >= 0")
        need(self.history_stride >= 1, where, "history_stride", "must be >= 1")


CONTROLS = ("full", "speed", "accel")
"""The control modes of the env (EnvConfig.control): 'full' and 'speed' take discrete actions, 'accel' a continuous
longitudinal command."""


@dataclass
class EgoConfig:
    """Ego vehicle: kinematic bicycle model and the action mapping (SI units)."""

    length_m: float = 4.5
    width_m: float = 1.8
    wheelbase_m: float = 2.7
    max_steer_deg: float = 70.0
    """Wheel angle at steering command 1.0 (CARLA's default car: 70 deg)."""
    max_accel: float = 3.0
    """m/s^2 at throttle 1.0 (an action of +0.3 gives 0.9 m/s^2)."""
    max_brake: float = 8.0
    """m/s^2 of deceleration at brake 1.0 (an action of -0.3 gives -2.4 m/s^2)."""
    coast_decel: float = 0.1
    """m/s^2 of rolling resistance when neither throttle nor brake is applied."""
    max_speed: float = 20.0
    """m/s, hard cap of the model."""
    initial_speed: float = 0.0
    """m/s at the start of an episode."""
    accel_levels: list[float] = field(default_factory=lambda: [-0.3, 0.0, 0.3])
    """Discrete acceleration commands (negative = brake fraction, positive = throttle fraction); under control 'accel'
    the levels the reference drivers choose among (the action itself is any command in [-1, 1])."""
    steer_levels: list[float] = field(default_factory=lambda: [-0.15, 0.0, 0.15])
    """Discrete steering commands (fraction of max wheel angle, positive = left) for control='full'."""
    tracker_lookahead_s: float = 0.8
    """Pure-pursuit look-ahead time for control='speed' and 'accel' (distance = max(min, v*t))."""
    tracker_lookahead_min_m: float = 4.0
    vclass: str = "passenger"
    """SUMO vehicle class of the ego: its route, lanes and the drawn road use only lanes this class may drive."""

    def validate(self, where=""):
        for n in ("length_m", "width_m", "wheelbase_m", "max_steer_deg", "max_accel", "max_brake", "max_speed"):
            need(getattr(self, n) > 0, where, n, "must be > 0")
        need(self.coast_decel >= 0, where, "coast_decel", "must be >= 0")
        need(0 <= self.initial_speed <= self.max_speed, where, "initial_speed", "must be in [0, max_speed]")
        need(len(self.accel_levels) >= 1 and all(-1 <= a <= 1 for a in self.accel_levels), where, "accel_levels", "needs values in [-1, 1]")
        need(len(self.steer_levels) >= 1 and all(-1 <= a <= 1 for a in self.steer_levels), where, "steer_levels", "needs values in [-1, 1]")
        need_vclass(self.vclass, where)


REWARD_PRESETS: dict[str, dict] = {
    "default": {},
    # The paper's per-step weights at its 0.1 s step (speed term up to +10 per step, -0.1 per step, ...),
    # written as rates: at step_length 0.1 s every step gets exactly the paper's value.
    "paper": {"collision": -200.0, "speed_weight": 10.0, "overspeed": -100.0, "off_route": -10.0, "steer": -5.0,
              "lateral_accel": -2.0, "red_light": -10.0, "time": -1.0, "off_road": -200.0, "goal": 0.0,
              "headway": 0.0, "idle": 0.0},
}
"""Named reward weight sets; ``reward={'preset': 'paper'}`` starts from one (other fields still override)."""


@dataclass
class RewardConfig:
    """Reward weights in physical units (paper §V-B terms): rates are per second or per metre,
    penalties per event, so a return does not depend on ``decision_s`` or ``step_length``.

    Every term is reported in ``info['reward_terms']``. The defaults keep the paper's time
    term (-1 per second), put the other rate terms at a tenth of the paper's (speed term: 1 per
    metre instead of 10) and set the event penalties so that waiting for green beats running
    the red and a crash never pays for the time it saves (the arithmetic is in docs/reward.md).
    ``preset: paper`` gives the paper's per-step weights exactly (at the paper's 0.1 s step).
    """

    preset: str = "default"
    """Name in REWARD_PRESETS the other fields start from ('default' or 'paper')."""
    collision: float = -400.0
    """Added once when the ego collides (the episode ends). Paper: -200."""
    speed_weight: float = 1.0
    """Speed term per metre driven: speed_weight * min(speed, target_speed) * elapsed seconds. Paper: 10 (1 per 0.1 s step per m/s)."""
    target_speed: float = 10.0
    """m/s; above it the speed term is capped and `overspeed` is added."""
    overspeed: float = -10.0
    """Per second above target_speed. Paper: -100 (-10 per step)."""
    off_route: float = -1.0
    """Per second with the ego centre farther than `off_route_distance` from the route. Paper: -10 (-1 per step)."""
    off_route_distance: float = 2.5
    steer: float = -0.5
    """Per second, times steering command^2 (command = fraction of max wheel angle). Paper: -5."""
    lateral_accel: float = -0.2
    """Per second, times |lateral acceleration| (m/s^2). Paper: -2."""
    red_light: float = -200.0
    """Added per red stop line crossed (the episode goes on). Paper: -10."""
    time: float = -1.0
    """Per second (the paper's -0.1 per 0.1 s step)."""
    off_road: float = -400.0
    """Added when the ego centre leaves the drivable area (episode ends). Not in the paper:
    CARLA's kerbs keep a car on the map, SUMO does not, so leaving is treated like a crash."""
    goal: float = 0.0
    """Added when the goal is reached (the paper has no goal bonus)."""
    headway: float = 0.0
    """Per metre driven while the bumper gap to the vehicle ahead in the route corridor is below
    ``headway_gap_m + headway_s * speed``, times the shortfall fraction (1 - gap / safe gap): closing in
    on a leader costs, standing behind one does not. 0 = off (the paper has no such term)."""
    headway_gap_m: float = 2.0
    """Safe bumper gap at standstill (metres) of the headway term."""
    headway_s: float = 1.0
    """Time headway of the headway term's safe gap (seconds)."""
    idle: float = 0.0
    """Per second the ego stands (speed below ``idle_speed``) while nothing it must wait for is in the way:
    judged by the privileged rule driver (sumo_bev.drivers.RuleDriver, from the simulation's ground truth:
    red or yellow light ahead, a leader, crossing traffic), which would accelerate. Waiting at a red, behind a
    queue or for a gap costs nothing extra. 0 = off (the paper has no such term)."""
    idle_speed: float = 0.5
    """m/s below which the ego counts as standing for the idle term."""

    PRESETS = REWARD_PRESETS  # (class attribute, not a field: from_dict starts from PRESETS[preset])

    def validate(self, where=""):
        need(self.preset in REWARD_PRESETS, where, "preset", f"unknown preset {self.preset!r}: choose one of {', '.join(REWARD_PRESETS)}")
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, float):
                need(math.isfinite(v), where, f.name, f"must be a finite number, got {v!r}")
        need(self.target_speed > 0, where, "target_speed", "must be > 0")
        need(self.off_route_distance > 0, where, "off_route_distance", "must be > 0")
        need(self.headway <= 0, where, "headway", f"is a penalty: must be <= 0, got {self.headway}")
        need(self.idle <= 0, where, "idle", f"is a penalty: must be <= 0, got {self.idle}")
        need(self.idle_speed > 0, where, "idle_speed", f"must be > 0 m/s, got {self.idle_speed}")
        need(self.headway_gap_m > 0 and self.headway_s >= 0, where, "headway_gap_m/headway_s", "need headway_gap_m > 0, headway_s >= 0")


@dataclass
class TrafficConfig:
    """Background traffic."""

    vehicles: int = 100
    """Number of background vehicles kept in the network (running + waiting to enter)."""
    aggressive: float = 0.2
    """Share of background vehicles that run red lights and may ignore foes, [0, 1]."""
    ignore_foe_prob: float = 0.5
    """Probability that an aggressive driver ignores a foe with right of way at a junction."""
    monitor_red: bool = False
    """Record background vehicles crossing red stop lines (costs ~0.1 ms/step at 100 vehicles)."""
    vehicles_mix: list[int] = field(default_factory=list)
    """If not empty: each episode draws its vehicle count from this list (uniformly, from the episode
    seed's own stream), replacing `vehicles`; a reset option 'vehicles' still wins. A mixed-density
    training stage (training curricula) uses it; [] = always `vehicles`."""
    vclass: str = "passenger"
    """SUMO vehicle class of the background vehicles (their routes and lanes)."""

    def validate(self, where=""):
        need(self.vehicles >= 0, where, "vehicles", f"must be >= 0, got {self.vehicles}")
        need(0.0 <= self.aggressive <= 1.0, where, "aggressive", f"must be in [0, 1], got {self.aggressive}")
        need(all(isinstance(v, int) and v >= 0 for v in self.vehicles_mix), where, "vehicles_mix",
             f"must be a list of vehicle counts >= 0, got {self.vehicles_mix!r}")
        need(0.0 <= self.ignore_foe_prob <= 1.0, where, "ignore_foe_prob", f"must be in [0, 1], got {self.ignore_foe_prob}")
        need_vclass(self.vclass, where)


@dataclass
class SimConfig:
    """SUMO options."""

    step_length: float = 0.1
    """Seconds per simulation step (the ego's control period)."""
    lateral_resolution: float | None = None
    """Sublane resolution in metres so neighbours react to an ego straddling a lane line; 0 disables.
    None = 0.8 with control 'full' (the ego can straddle lane lines) and 0 with 'speed' / 'accel' (the route
    tracker keeps it in its lane; the sublane model makes SUMO about 3x slower)."""
    warmup_s: float | None = None
    """Seconds of traffic before the ego enters; None = the scenario's value."""
    episode_length_s: float | None = None
    """Episode time limit; None = the scenario's value."""
    random_signal_offset: bool = True
    """Start every signal program at a random point of its cycle, drawn from the episode seed, so
    the ego meets every phase; False = the program's own offset (the same phase every episode)."""
    time_to_teleport: float = 120.0
    """SUMO's jam teleport time (s); -1 disables."""
    extra_args: list[str] = field(default_factory=list)
    """Extra SUMO command-line options."""

    def validate(self, where=""):
        need(0 < self.step_length <= 1.0, where, "step_length", "must be in (0, 1] seconds")
        need(self.lateral_resolution is None or self.lateral_resolution >= 0, where, "lateral_resolution", "must be >= 0")
        need(self.warmup_s is None or 0 <= self.warmup_s < 1e6, where, "warmup_s", "must be in [0, 1e6) seconds")
        need(self.episode_length_s is None or 0 < self.episode_length_s < 1e6, where, "episode_length_s",
              "must be in (0, 1e6) seconds")


@dataclass
class RenderConfig:
    """The colour picture returned by render() with render_mode='rgb_array'."""

    bev: BEVConfig = field(default_factory=lambda: BEVConfig(height=384, width=384, ahead_m=60.0, behind_m=36.0, side_m=48.0))


@dataclass
class EnvConfig:
    """Everything an environment needs besides the scenario."""

    control: str = "full"
    """'full': 9 actions (acceleration x steering); 'speed': 3 acceleration actions, route tracker steers; 'accel': one
    continuous longitudinal command in [-1, 1] (Box(-1, 1, (1,))), the same route tracker steers."""
    decision_s: float = 0.5
    """Seconds per env step (action repeat): the action is held for decision_s / sim.step_length SUMO
    steps, rewards summed; events are checked every SUMO step and the first terminating one ends
    the step there. The BEV is rendered once per env step. 0.1 = one SUMO step (the paper's 10 Hz)."""
    bev: BEVConfig = field(default_factory=BEVConfig)
    ego: EgoConfig = field(default_factory=EgoConfig)
    reward: RewardConfig = field(default_factory=RewardConfig)
    traffic: TrafficConfig = field(default_factory=TrafficConfig)
    sim: SimConfig = field(default_factory=SimConfig)
    render: RenderConfig = field(default_factory=RenderConfig)
    goal_tolerance_m: float = 3.0
    """The goal counts as reached when the ego passes the goal point within this distance of the route."""
    terminate_off_road: bool = True

    def validate(self, where=""):
        need(self.control in CONTROLS, where, "control", f"must be one of {', '.join(CONTROLS)}, got {self.control!r}")
        need(self.goal_tolerance_m > 0, where, "goal_tolerance_m", "must be > 0")
        k = self.decision_s / self.sim.step_length
        need(self.decision_s > 0 and abs(k - round(k)) < 1e-6 and round(k) >= 1, where, "decision_s",
              f"must be a positive multiple of sim.step_length ({self.sim.step_length} s), got {self.decision_s}")

    @property
    def action_repeat(self) -> int:
        """SUMO steps per env step."""
        return int(round(self.decision_s / self.sim.step_length))

    @property
    def lateral_resolution(self) -> float:
        """The sublane resolution SUMO runs with (see SimConfig.lateral_resolution)."""
        lr = self.sim.lateral_resolution
        return (0.8 if self.control == "full" else 0.0) if lr is None else lr
