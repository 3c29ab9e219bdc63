"""Background traffic: keeps N vehicles in the network, a share of them aggressive.

Aggressive drivers (vType ``bg_aggressive``) run red lights (``jmDriveAfterRedTime``) and
ignore foes that have the right of way with probability ``ignore_foe_prob``
(``jmIgnoreFoeProb`` / ``jmIgnoreJunctionFoeProb`` with ``jmIgnoreFoeSpeed``). (At run time SUMO ignores
``vehicletype.setParameter(t, 'jmDriveAfterRedTime', ...)``, so these are vType XML attributes.) Ordinary drivers (``bg_normal``) are SUMO's default Krauss drivers.
"""
from __future__ import annotations

import numpy as np

from .config import ConfigError, TrafficConfig
from .netmap import DEFAULT_VCLASS, NetMap

NORMAL = "bg_normal"
AGGRESSIVE = "bg_aggressive"
EGO_TYPE = "ego_type"

NORMAL_DRIVER = {"length": 4.5, "width": 1.8, "minGap": 2.5, "accel": 2.6, "decel": 4.5, "sigma": 0.5}
"""vType attributes of ordinary background drivers (SUMO units: m, m/s^2; sigma = Krauss driver imperfection)."""
AGGRESSIVE_DRIVER = {**NORMAL_DRIVER, "minGap": 1.5, "accel": 3.5, "speedFactor": 1.2, "tau": 0.6,
                     "jmDriveAfterRedTime": 3600, "jmDriveAfterYellowTime": 3600, "jmIgnoreFoeSpeed": 50}
"""Aggressive drivers: shorter gaps (m) and headway (tau, s), faster (speedFactor), run reds for up to 3600 s
after the switch, ignore foes when slower than jmIgnoreFoeSpeed (m/s); jmIgnore*FoeProb comes from TrafficConfig."""


def _attrs(d: dict) -> str:
    return " ".join(f'{k}="{v}"' for k, v in d.items())


def vtypes_xml(tc: TrafficConfig, indent: str = "", ego_length: float = 4.5, ego_width: float = 1.8,
               ego_vclass: str = DEFAULT_VCLASS) -> str:
    """<vType> elements for the background drivers (class tc.vclass) and the ego (ego_vclass); lengths in metres."""
    p, vc = tc.ignore_foe_prob, tc.vclass
    rows = [
        f'<vType id="{NORMAL}" vClass="{vc}" {_attrs(NORMAL_DRIVER)} color="0.7,0.7,0.7"/>',
        f'<vType id="{AGGRESSIVE}" vClass="{vc}" {_attrs(AGGRESSIVE_DRIVER)} '
        f'jmIgnoreFoeProb="{p}" jmIgnoreJunctionFoeProb="{p}" color="1,0.2,0.2"/>',
        f'<vType id="{EGO_TYPE}" vClass="{ego_vclass}" length="{ego_length}" width="{ego_width}" minGap="0" color="0.2,0.4,1"/>',
    ]
    return "\n".join(indent + r for r in rows)


def network_capacity(nm: NetMap, vclass: str = DEFAULT_VCLASS) -> int:
    """Background vehicles the network's normal lanes admitting `vclass` hold at standstill, bumper to minimum gap."""
    metres = sum(float(np.sum(np.linalg.norm(np.diff(ln.shape, axis=0), axis=1)))
                 for ln in nm.lanes.values() if not ln.internal and ln.allows(vclass))
    return int(metres // (NORMAL_DRIVER["length"] + NORMAL_DRIVER["minGap"]))


def check_capacity(nm: NetMap, vehicles: int, where: str = "traffic.vehicles", vclass: str = DEFAULT_VCLASS) -> None:
    """ConfigError if `vehicles` exceed what the network's `vclass` lanes can hold (they would wait to enter forever)."""
    cap = network_capacity(nm, vclass)
    if vehicles > cap:
        raise ConfigError(f"{where}: {vehicles} vehicles do not fit in the network {nm.net_file.name}, which holds "
                          f"about {cap} at standstill; use at most {cap}")


def start_traffic(bridge, nm: NetMap, spawn, tc: TrafficConfig, rng: np.random.Generator, warmup_s: float,
                  dt: float) -> "BackgroundTraffic":
    """Episode start-up after ``bridge.start``: add the background traffic, fill the net, run `warmup_s` seconds.

    spawn: the scenario's SpawnSpec (entries, exits); dt: SUMO step length, seconds.
    """
    traffic = BackgroundTraffic(bridge.libsumo, nm, spawn.entries, spawn.exits, tc, rng)
    traffic.fill()
    bridge.step()
    for _ in range(int(round(warmup_s / dt))):
        traffic.top_up(bridge.vehicle_ids())
        bridge.step()
    return traffic


def demand_routes(nm: NetMap, entries: list[str], exits: list[str], vclass: str = DEFAULT_VCLASS) -> list[list[str]]:
    """Edge lists between every entry/exit pair routable for `vclass` (U-turns back the same arm excluded)."""
    routes = []
    for a in entries:
        for b in exits:
            if a == b or nm.is_reverse(a, b):
                continue
            r = nm.shortest_route(a, b, vclass)
            if r:
                routes.append(r)
    if not routes:
        raise ValueError(f"no route connects any of the entries {entries} to the exits {exits}")
    return routes


class BackgroundTraffic:
    """Keeps `tc.vehicles` background vehicles in a running libsumo simulation.

    Counts running and pending (waiting to enter) vehicles; tops up every step with
    vehicles departing 'now' on random entry->exit routes; the first fill is spread over
    the entry edges with departPos='random_free'. Randomness comes from `rng` only.
    """

    def __init__(self, sumo, nm: NetMap, entries: list[str], exits: list[str], tc: TrafficConfig, rng: np.random.Generator):
        check_capacity(nm, tc.vehicles, vclass=tc.vclass)
        self.sumo = sumo
        self.nm = nm
        self.tc = tc
        self.rng = rng
        self.route_edges = demand_routes(nm, entries, exits, tc.vclass)
        self.route_ids = []
        for i, edges in enumerate(self.route_edges):
            rid = f"bg_route_{i}"
            try:
                sumo.route.add(rid, edges)
            except sumo.TraCIException as e:
                from .sim_errors import SimulationError

                raise SimulationError(f"SUMO refused background route {rid} {edges[0]!r} -> {edges[-1]!r} "
                                      f"({len(edges)} edges): {e}") from None
            self.route_ids.append(rid)
        self.n_added = 0
        self.aggressive_ids: set[str] = set()
        self.target_aggressive = int(round(tc.aggressive * tc.vehicles))
        # red-light monitor state
        self.red_crossings: list[tuple[str, str, float]] = []  # (vehicle id, type, time)
        self._last_lane: dict[str, str] = {}

    def _add(self, depart_pos: str):
        vid = f"bg{self.n_added}"
        self.n_added += 1
        live_aggr = len(self.aggressive_ids)
        typ = AGGRESSIVE if live_aggr < self.target_aggressive else NORMAL
        rid = self.route_ids[int(self.rng.integers(len(self.route_ids)))]
        try:
            self.sumo.vehicle.add(vid, rid, typeID=typ, depart="now", departLane="best", departPos=depart_pos,
                                  departSpeed="max")
        except self.sumo.TraCIException as e:
            from .sim_errors import SimulationError

            edges = self.route_edges[self.route_ids.index(rid)]
            raise SimulationError(f"SUMO refused to insert background vehicle {vid} ({self.tc.vclass}) on route "
                                  f"{edges[0]!r} -> {edges[-1]!r}: {e}") from None
        if typ == AGGRESSIVE:
            self.aggressive_ids.add(vid)

    def live_ids(self, running: list[str]) -> set[str]:
        return set(running) | set(self.sumo.simulation.getPendingVehicles())

    def fill(self):
        """First fill: all vehicles at random free positions on their entry edges."""
        for _ in range(self.tc.vehicles):
            self._add("random_free")

    def top_up(self, running: list[str]):
        """Add vehicles so running + pending equals the target; forget vehicles that left."""
        live = self.live_ids(running)
        live.discard("ego")
        if self.aggressive_ids:
            self.aggressive_ids &= live
        for _ in range(self.tc.vehicles - len(live)):
            self._add("base")

    def count(self, running: list[str]) -> int:
        live = self.live_ids(running)
        live.discard("ego")
        return len(live)

    def monitor_red(self, running: list[str], tls_states: dict[str, str], time_s: float):
        """Record background vehicles that entered a junction on a red link since the last call.

        Call after each simulation step with `tls_states`, the signal states as of the
        previous step (observed before the step just simulated, as the ego's red-light test
        uses them). A crossing is a move from a controlled incoming lane onto that link's
        first internal lane while the link's state in `tls_states` was red.
        """
        lane_of = self.sumo.vehicle.getLaneID
        last = self._last_lane
        new_last = {}
        for vid in running:
            if vid == "ego":
                continue
            lane = lane_of(vid)
            new_last[vid] = lane
            prev = last.get(vid)
            if prev is None or prev == lane or not lane.startswith(":"):
                continue
            link = self.nm.link_for(prev, lane)
            if link is None:
                continue
            state = tls_states.get(link.tls)
            if state is not None and link.index < len(state) and state[link.index] in "rR":
                typ = AGGRESSIVE if vid in self.aggressive_ids else NORMAL
                self.red_crossings.append((vid, typ, time_s))
        self._last_lane = new_last
