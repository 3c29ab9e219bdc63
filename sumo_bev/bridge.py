"""The libsumo session: start/reload SUMO, query every vehicle's pose, place the ego.

libsumo runs one simulation per process (a second ``start`` silently replaces the first),
so a process holds at most one open :class:`SumoBridge`; parallel environments are
separate processes (gymnasium's AsyncVectorEnv). Poses come out in sumo_bev's world
conventions (vehicle centre, yaw in radians; see geometry.py).
"""
from __future__ import annotations

import hashlib

import numpy as np

from .atomic import write_text
from .config import EnvConfig
from .geometry import Boxes, centre_from_front, front_from_centre, sumo_angle_from_yaw, yaw_from_sumo_angle
from .scenario import Scenario, cache_subdir, sumo_binary
from .sim_errors import SimulationError  # noqa: F401 (callers import it from here too)
from .traffic import vtypes_xml

EGO_ID = "ego"
_active: "SumoBridge | None" = None  # the bridge that owns this process's libsumo




def sumo_errors(args: list[str], timeout_s: float = 30.0) -> str:
    """SUMO's own error lines for a command line libsumo refused (libsumo prints them, not raises them).

    Runs the same command as a subprocess (only after a failed start); '' if it gives none.
    """
    import subprocess

    from .scenario import error_lines, sumo_env

    try:
        r = subprocess.run(args + ["--end", "0"], capture_output=True, text=True, env=sumo_env(), timeout=timeout_s)
    except (OSError, subprocess.TimeoutExpired):
        return ""
    return " ".join(line.strip() for line in error_lines(r.stderr + r.stdout).splitlines())


class SumoBridge:
    """One libsumo simulation of a scenario.

    ``self.libsumo`` is the libsumo module (the TraCI API in-process: ``.vehicle``,
    ``.simulation``, ``.trafficlight``, ...) for the callers that query SUMO directly.
    """

    def __init__(self, scenario: Scenario, cfg: EnvConfig):
        import libsumo

        self.libsumo = libsumo
        self.scenario = scenario
        self.cfg = cfg
        xml = "<additional>\n" + vtypes_xml(cfg.traffic, "    ", cfg.ego.length_m, cfg.ego.width_m, cfg.ego.vclass) + "\n</additional>\n"
        key = hashlib.sha1(xml.encode()).hexdigest()[:12]
        self.vtypes_file = cache_subdir("vtypes") / f"vtypes-{key}.add.xml"
        if not (self.vtypes_file.is_file() and self.vtypes_file.read_text() == xml):
            write_text(self.vtypes_file, xml)
        self._sizes: dict[str, tuple[float, float]] = {}
        self._sized_ids: list[str] = []          # the id list whose (length, width) rows are in _sized
        self._sized = np.zeros((0, 2))
        self.running = False

    def sumo_args(self, seed: int) -> list[str]:
        c = self.cfg.sim
        lateral = self.cfg.lateral_resolution
        args = [sumo_binary("sumo"), "-n", str(self.scenario.net_file), "-a", str(self.vtypes_file),
                "--step-length", f"{c.step_length}", "--seed", str(int(seed)), "--begin", "0",
                "--no-step-log", "true", "--no-warnings", "true", "--xml-validation", "never",
                "--collision.action", "warn", "--collision.check-junctions", "true",
                "--collision.mingap-factor", "0", "--time-to-teleport", f"{c.time_to_teleport}",
                "--default.action-step-length", f"{c.step_length}", "--quit-on-end", "false"]
        if lateral > 0:
            args += ["--lateral-resolution", f"{lateral}"]
        return args + list(c.extra_args)

    def start(self, seed: int):
        """(Re)start the simulation with `seed`; takes over this process's libsumo."""
        global _active
        if _active is not None and _active is not self and _active.running:
            raise SimulationError("libsumo runs one simulation per process and another sumo_bev environment in this "
                                  "process is open: close it first, or run environments in separate processes "
                                  "(gymnasium.vector.AsyncVectorEnv)")
        args = self.sumo_args(seed)
        try:
            if self.running:
                self.libsumo.load(args[1:])
            else:
                self.libsumo.start(args)
        except Exception as e:  # libsumo raises TraCIException / FatalTraCIError
            self.running = False
            why = sumo_errors(args) or str(e)
            raise SimulationError(f"SUMO failed to start on {self.scenario.net_file} (sim.extra_args: "
                                  f"{list(self.cfg.sim.extra_args)}): {why}") from None
        self.running = True
        _active = self
        self._sizes.clear()
        self._sized_ids, self._sized = [], np.zeros((0, 2))

    def close(self):
        global _active
        if self.running:
            try:
                self.libsumo.close()
            except Exception:
                pass
            self.running = False
        if _active is self:
            _active = None

    # ---- queries ------------------------------------------------------------------
    def step(self):
        """One simulation step; then remove background vehicles that crashed into each other.

        SUMO's own ``--collision.action remove`` is not used: removing the moveToXY ego
        that way crashed libsumo 1.28 (segfault) with the sublane model. Crashes that
        involve the ego are left alone; the ego's collisions are judged by events.py.
        """
        t = self.libsumo
        t.simulationStep()
        crashes = t.simulation.getCollisions()
        if crashes:
            gone = set()
            for c in crashes:
                if EGO_ID in (c.collider, c.victim):
                    continue
                for vid in (c.collider, c.victim):
                    if vid not in gone:
                        gone.add(vid)
                        try:
                            t.vehicle.remove(vid)
                        except Exception:
                            pass

    def time(self) -> float:
        return self.libsumo.simulation.getTime()

    def vehicle_ids(self) -> list[str]:
        return list(self.libsumo.vehicle.getIDList())

    def others(self, ids: list[str]) -> tuple[list[str], Boxes]:
        """Ids and centre poses of every vehicle but the ego."""
        v = self.libsumo.vehicle
        others = [i for i in ids if i != EGO_ID]
        n = len(others)
        if n == 0:
            return others, Boxes.empty()
        get_pos, get_angle = v.getPosition, v.getAngle
        pos = np.array([get_pos(i) for i in others], dtype=np.float64)
        yaw = yaw_from_sumo_angle(np.fromiter(map(get_angle, others), np.float64, n))
        if others != self._sized_ids:   # the set of vehicles changed (most steps it does not)
            sizes = self._sizes
            for i in others:
                if i not in sizes:
                    sizes[i] = (v.getLength(i), v.getWidth(i))
            lw = np.array([sizes[i] for i in others], dtype=np.float64)
            lw.setflags(write=False)    # shared by every step's Boxes until the set changes
            self._sized_ids, self._sized = others, lw
            if len(sizes) > 4 * n + 256:  # forget vehicles that left
                keep = set(others)
                for k in [k for k in sizes if k not in keep]:
                    del sizes[k]
        lw = self._sized
        centre = centre_from_front(pos, yaw, lw[:, 0])
        return others, Boxes(np.column_stack([centre, yaw]), lw[:, 0], lw[:, 1])

    def shift_signals(self, rng: np.random.Generator) -> dict[str, float]:
        """Move every signal program to a uniformly random point of its cycle; returns the offsets (s).

        Call right after start(): the program then runs on from that point (phase and its
        remaining duration set through libsumo).
        """
        tl = self.libsumo.trafficlight
        out = {}
        for t in sorted(self.scenario_tls):
            logic = next((lg for lg in tl.getAllProgramLogics(t) if lg.programID == tl.getProgram(t)), None)
            if logic is None or not logic.phases:
                continue
            durations = np.array([float(ph.duration) for ph in logic.phases])
            cycle = float(durations.sum())
            if cycle <= 0:
                continue
            u = float(rng.uniform(0.0, cycle))
            ends = np.cumsum(durations)
            i = int(np.searchsorted(ends, u, side="right"))
            i = min(i, len(durations) - 1)
            tl.setPhase(t, i)
            tl.setPhaseDuration(t, max(float(ends[i] - u), self.cfg.sim.step_length))
            out[t] = u
        return out

    def tls_states(self) -> dict[str, str]:
        tl = self.libsumo.trafficlight
        return {t: tl.getRedYellowGreenState(t) for t in self.scenario_tls}

    @property
    def scenario_tls(self) -> list[str]:
        return list(self.libsumo.trafficlight.getIDList())

    # ---- ego ------------------------------------------------------------------------
    def add_ego(self, route_edges: list[str], lane_index: int, pos: float, speed: float):
        v = self.libsumo.vehicle
        try:
            self.libsumo.route.add("ego_route", route_edges)
            v.add(EGO_ID, "ego_route", typeID="ego_type", depart="now", departLane=str(lane_index),
                  departPos=f"{pos:.2f}", departSpeed=f"{speed:.2f}")
            v.setSpeedMode(EGO_ID, 0)
            v.setLaneChangeMode(EGO_ID, 0)
        except Exception as e:
            raise SimulationError(f"SUMO refused the ego on route {route_edges}: {e}") from None

    def hand_over_ego(self, max_speed: float, min_gap: float = 2.5):
        """Let SUMO's driver model drive the ego along its route from now on, up to `max_speed` m/s.

        Safe speeds and right of way as for any SUMO car; lane changes only where the route
        needs them (laneChangeMode 513: strategic, respecting others), so it keeps the lanes
        of the env's route centre line.
        """
        v = self.libsumo.vehicle
        v.setSpeedMode(EGO_ID, 31)
        v.setLaneChangeMode(EGO_ID, 513)
        v.setMinGap(EGO_ID, min_gap)
        v.setMaxSpeed(EGO_ID, max_speed)

    def ego_state(self) -> tuple[np.ndarray, float, float]:
        """(centre pose (x, y, yaw) in the world frame, speed m/s, acceleration m/s^2) of the ego as SUMO has it."""
        v = self.libsumo.vehicle
        yaw = float(yaw_from_sumo_angle(v.getAngle(EGO_ID)))
        c = centre_from_front(np.asarray(v.getPosition(EGO_ID), dtype=np.float64), yaw, v.getLength(EGO_ID))
        return np.array([c[0], c[1], yaw]), float(v.getSpeed(EGO_ID)), float(v.getAcceleration(EGO_ID))

    def ego_in_sim(self, ids: list[str]) -> bool:
        return EGO_ID in ids

    def place_ego(self, pose, speed: float, length: float):
        """Put the ego exactly at `pose` (centre, world frame) for the next step (moveToXY, keepRoute=2)."""
        front = front_from_centre(np.asarray(pose[:2]), float(pose[2]), length)
        v = self.libsumo.vehicle
        v.moveToXY(EGO_ID, "", -1, float(front[0]), float(front[1]), sumo_angle_from_yaw(float(pose[2])), 2)
        v.setPreviousSpeed(EGO_ID, float(speed))

    def remove_near(self, xy, radius: float, ids: list[str], boxes: Boxes):
        """Remove background vehicles within `radius` m of world point xy (to make room for the ego)."""
        d2 = (boxes.poses[:, 0] - xy[0]) ** 2 + (boxes.poses[:, 1] - xy[1]) ** 2 if len(boxes) else np.zeros(0)
        for i in np.nonzero(d2 < radius * radius)[0]:
            try:
                self.libsumo.vehicle.remove(ids[i])
            except Exception:
                pass

    def remove_unstoppable_behind(self, pose, length: float, ids: list[str], boxes: Boxes, decel: float = 4.5,
                                  reaction_s: float = 1.0, margin_m: float = 5.0):
        """Remove vehicles behind a standing ego (same lane band) that could not stop before hitting it.

        A vehicle counts as behind when its centre is behind the ego and within 4 m sideways
        (ego frame); it is removed when its bumper gap is below v^2/(2 decel) + v reaction_s + margin.
        """
        if not len(boxes):
            return
        c, s = np.cos(pose[2]), np.sin(pose[2])
        d = boxes.poses[:, :2] - np.asarray(pose[:2])
        fwd = d[:, 0] * c + d[:, 1] * s
        lat = -d[:, 0] * s + d[:, 1] * c
        gap = -fwd - 0.5 * (length + boxes.length)
        for i in np.nonzero((fwd < 0) & (np.abs(lat) < 4.0) & (gap < 120.0))[0]:
            try:  # (it may be gone already, e.g. removed by remove_near)
                v = self.libsumo.vehicle.getSpeed(ids[i])
                if gap[i] < v * v / (2 * decel) + v * reaction_s + margin_m:
                    self.libsumo.vehicle.remove(ids[i])
            except self.libsumo.TraCIException:
                pass

