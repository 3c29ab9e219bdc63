"""The gymnasium environment: one ego driven by its own kinematics in SUMO traffic, BEV observations.

Observation: ``Box(0, 255, (11, H, W), uint8)``, channels as in :mod:`sumo_bev.channels`.
Actions: ``Discrete(9)`` for control='full' (accel x steer, see :func:`sumo_bev.ego.action_table`),
``Discrete(3)`` for control='speed' (accel only; a pure-pursuit tracker steers along the route),
``Box(-1, 1, (1,), float32)`` for control='accel' (the longitudinal command itself, scaled as the discrete
levels are, :func:`sumo_bev.ego.longitudinal_accel`; clipped to [-1, 1]; the same tracker steers).
One env step is one decision of ``decision_s`` seconds (default 0.5 s): the action is held
for ``decision_s / sim.step_length`` SUMO steps. Events are checked and the ego's history is
recorded every SUMO step; the step ends early at the first terminating event; the BEV is
rendered once, at the end of the step.
Reward: the paper's terms in physical units (:class:`sumo_bev.config.RewardConfig`: rates
per second or metre, penalties per event), summed over the SUMO steps of the env step and
reported per term in ``info['reward_terms']``; every event is in ``info['events']`` (red
lights crossed anywhere inside the step are listed). Collision, goal and off-road terminate;
the time limit truncates; red lights only cost reward.
Signal programs start at a random point of their cycle, drawn from the episode seed
(``sim.random_signal_offset``).

``reset(options={'vehicles': N, 'aggressive': p})`` changes the traffic for that episode
(for curricula) without rebuilding the environment.
"""
from __future__ import annotations

from collections import deque

import gymnasium as gym
import numpy as np

from .bridge import SimulationError, SumoBridge
from .channels import CHANNELS, to_rgb
from .config import ConfigError, EnvConfig, merge
from .ego import TRACKED, EgoState, accel_command, action_table, pure_pursuit, step_bicycle
from .events import EventDetector, leader_gap
from .geometry import Boxes, front_from_centre, wrap_angle
from .netmap import DEFAULT_VCLASS, NetMap
from .outcomes import STAND_SPEED, outcome_cause
from .raster import BEVRenderer
from .region import ego_reach
from .scenario import Scenario, check_classes, load
from .traffic import check_capacity, start_traffic


REWARD_TERMS = ("collision", "speed", "off_route", "steer", "lateral_accel", "red_light", "time", "off_road", "goal",
                "headway", "idle")
SIGNAL_STREAM = 7
"""Second entry of the seed sequence [episode_seed, SIGNAL_STREAM] that draws the signal offsets."""
MIX_STREAM = 8
"""Second entry of the seed sequence [episode_seed, MIX_STREAM] that draws a mixed-density episode's vehicle count."""
SELF_SEED_LIMIT = 2**30
"""Episode seeds the env draws itself lie in [0, 2**30); evaluation uses seeds from 2**30 up (disjoint)."""
INSERT_CLEARANCE_M = 8.0
"""At reset, background vehicles whose centre is within the ego length + this many metres of the
ego's start point are removed before the ego is inserted."""


class SumoBEVEnv(gym.Env):
    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, scenario="intersection5", vehicles: int | None = None, aggressive: float | None = None,
                 control: str | None = None, seed: int | None = None, render_mode: str | None = None,
                 config: EnvConfig | None = None, **overrides):
        if seed is not None and (isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0):
            raise ConfigError(f"seed: expected a non-negative integer or None, got {seed!r}")
        cfg = config or EnvConfig()
        top = dict(overrides)
        traffic = dict(top.get("traffic") or {})
        traffic.update({k: v for k, v in (("vehicles", vehicles), ("aggressive", aggressive)) if v is not None})
        if traffic:
            top["traffic"] = traffic
        if control is not None:
            top["control"] = control
        self.cfg: EnvConfig = merge(cfg, top) if top else cfg
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}")
        self.render_mode = render_mode
        self.scenario: Scenario = scenario if isinstance(scenario, Scenario) else load(scenario)
        self.nm = NetMap.load(self.scenario.net_file)
        c = self.cfg
        self.dt = c.sim.step_length
        self.actions = action_table(c.ego, c.control)
        """Rows (accel command, steer command) of the discrete actions; under 'accel' the levels drivers pick among."""
        self.action_space = (gym.spaces.Box(-1.0, 1.0, (1,), np.float32) if c.control == "accel"
                             else gym.spaces.Discrete(len(self.actions)))
        self.observation_space = gym.spaces.Box(0, 255, (len(CHANNELS), c.bev.height, c.bev.width), np.uint8)
        if (c.ego.vclass, c.traffic.vclass) != (DEFAULT_VCLASS, DEFAULT_VCLASS):   # load() checked the default
            check_classes(self.scenario, self.nm, c.ego.vclass, c.traffic.vclass)
        self._reach = ego_reach(self.nm, self.scenario.spec.ego, c.ego.vclass)
        self.renderer = BEVRenderer(c.bev, self.nm, c.ego.vclass, self._reach)
        self._render_renderer = None
        self.bridge = SumoBridge(self.scenario, c)
        ep = self.scenario.spec.episode
        self.episode_length_s = c.sim.episode_length_s or ep.length_s
        self.warmup_s = ep.warmup_s if c.sim.warmup_s is None else c.sim.warmup_s
        self.max_steps = int(round(self.episode_length_s / self.dt))
        """Episode limit in SUMO steps."""
        self.action_repeat = c.action_repeat
        self.decision_s = c.decision_s
        self.max_decisions = -(-self.max_steps // self.action_repeat)
        """Episode limit in env steps (decisions)."""
        self.history_steps = int(round(c.bev.history_s / self.dt))
        self._ages = c.bev.history_ages(self.dt)
        self._active = False
        self._ended = False
        self._closed = False
        self._init_seed = seed
        self._sumo_drives = False
        self.signal_offsets: dict[str, float] = {}
        self.episode_seed: int | None = None
        self.episode_vehicles: int | None = None
        """Background vehicles the current episode keeps in the network (the target, not the count on the map)."""
        self._check_capacity(c.traffic)
        self.base_traffic = c.traffic  # what reset() uses without options; see set_traffic()

    # ---- episode ----------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if seed is None and self._init_seed is not None and self.episode_seed is None:
            seed = self._init_seed
        super().reset(seed=seed)
        options = dict(options or {})
        tc = self.base_traffic
        traffic_over = {k: options.pop(k) for k in ("vehicles", "aggressive") if k in options}
        if options:
            raise ValueError(f"unknown reset option(s) {sorted(options)}: known are 'vehicles', 'aggressive'")
        if traffic_over:
            try:
                tc = merge(tc, traffic_over, "options")
            except ConfigError as e:
                raise ValueError(str(e)) from None
        self.episode_seed = int(seed) if seed is not None else int(self.np_random.integers(0, SELF_SEED_LIMIT))
        if tc.vehicles_mix and "vehicles" not in traffic_over:
            mix = tc.vehicles_mix
            tc = merge(tc, {"vehicles": int(mix[np.random.default_rng([self.episode_seed, MIX_STREAM]).integers(len(mix))])},
                       "traffic")
        self.episode_vehicles = tc.vehicles
        rng = np.random.default_rng(self.episode_seed)
        spec = self.scenario.spec
        self.bridge.start(self.episode_seed)
        self._sumo_drives = False
        if self.cfg.sim.random_signal_offset and self.nm.tls_ids:
            # its own stream, so the other draws of an episode are the same with the offset on or off
            self.signal_offsets = self.bridge.shift_signals(np.random.default_rng([self.episode_seed, SIGNAL_STREAM]))
        self.traffic = start_traffic(self.bridge, self.nm, spec.traffic, tc, rng, self.warmup_s, self.dt)
        # ego start, goal, route
        start = spec.ego.starts[int(rng.integers(len(spec.ego.starts)))]
        goal = spec.ego.goals[int(rng.integers(len(spec.ego.goals)))]
        edges = self.nm.shortest_route(start.edge, goal.edge, self.cfg.ego.vclass)
        if not edges:
            raise SimulationError(f"{self.scenario.yaml_path}: no route from start edge {start.edge!r} to goal edge {goal.edge!r}")
        self.route, lanes = self.nm.route_centreline(edges, vclass=self.cfg.ego.vclass)
        self.route_edges = edges
        self.route_lanes = lanes
        """Lane used on each normal route edge (the route centre line follows them)."""
        start_pos = start.pos + float(rng.uniform(-start.jitter, start.jitter))
        goal_pos = goal.pos + float(rng.uniform(-goal.jitter, goal.jitter))
        lane_id = lanes[0]
        p, yaw = self.nm.edge_point(lane_id, start_pos)
        self.goal_xy, _ = self.nm.edge_point(lanes[-1], goal_pos)
        _, goal_s, _ = self.route.project(self.goal_xy)
        e = self.cfg.ego
        self.ego = EgoState(float(p[0]), float(p[1]), float(yaw), e.initial_speed)
        # make room and insert the ego: moveToXY inserts a vehicle that SUMO has not yet departed
        ids = self.bridge.vehicle_ids()
        oids, boxes = self.bridge.others(ids)
        self.bridge.remove_near(p, e.length_m + INSERT_CLEARANCE_M, oids, boxes)
        self.bridge.remove_unstoppable_behind(self.ego.pose, e.length_m, oids, boxes)
        self.bridge.add_ego(edges, self.nm.lanes[lane_id].index, start_pos, e.initial_speed)
        self.bridge.place_ego(self.ego.pose, self.ego.speed, e.length_m)
        self.traffic.top_up(self.bridge.vehicle_ids())
        self.bridge.step()
        if not self.bridge.ego_in_sim(self.bridge.vehicle_ids()):
            raise SimulationError(f"SUMO could not insert the ego on {lane_id} at {start_pos:.1f} m")
        self.events = EventDetector(self.nm, self.renderer.static, self.route, edges, goal_s,
                                    self.cfg.goal_tolerance_m, self.cfg.reward.off_route_distance)
        self._hist_others: deque = deque(maxlen=self.history_steps + 1)
        self._hist_ego: deque = deque(maxlen=self.history_steps + 1)
        self._observe()
        self._idle_judge = None
        if self.cfg.reward.idle:
            from .drivers import RuleDriver   # (drivers reads the env; imported here to keep the modules acyclic)

            self._idle_judge = RuleDriver()
            self._idle_judge.attach(self)
        self.steps = 0
        self.decisions = 0
        self._active, self._ended, self._closed = True, False, False
        self._moved_step = 0  # the SUMO step after which the ego last moved (STAND_SPEED or faster)
        self.episode_stats = {"red_lights": 0, "yellow_lights": 0, "collisions": 0}
        obs = self._render_obs(self.renderer)
        info = self._info(None, {})
        return obs, info

    def set_traffic(self, vehicles: int | None = None, aggressive: float | None = None,
                    vehicles_mix: list[int] | None = None):
        """Change the traffic of every later episode (curricula; works through vector envs' ``call``).

        vehicles_mix: a list = each later episode draws its count from it; [] = back to `vehicles`."""
        upd = {k: v for k, v in (("vehicles", vehicles), ("aggressive", aggressive), ("vehicles_mix", vehicles_mix))
               if v is not None}
        tc = merge(self.base_traffic, upd, "traffic")
        self._check_capacity(tc)
        self.base_traffic = tc
        return True

    def _check_capacity(self, tc) -> None:
        """ConfigError if any vehicle count an episode may use (vehicles, vehicles_mix) does not fit the network."""
        for n in [tc.vehicles, *tc.vehicles_mix]:
            check_capacity(self.nm, n, vclass=tc.vclass)

    def _observe(self):
        ids = self.bridge.vehicle_ids()
        self._ids = ids
        self.other_ids, self.others = self.bridge.others(ids)
        self.tls = self.bridge.tls_states() if self.nm.tls_ids else {}
        self._hist_others.append(self.others)
        e = self.cfg.ego
        self._hist_ego.append(Boxes(self.ego.pose[None], np.array([e.length_m]), np.array([e.width_m])))

    def drive_by_sumo(self):
        """Hand the ego to SUMO's driver model for the rest of this episode (the 'autopilot' reference driver).

        SUMO then drives it along the env's route with its own car-following, junction and
        lane-change models; step() ignores its action, reads the ego's pose back from SUMO
        and judges events and reward with the env's own detector, as for any policy.
        """
        if not self._active:
            raise RuntimeError("drive_by_sumo() needs a running episode: call reset() first")
        self.bridge.hand_over_ego(max_speed=self.cfg.reward.target_speed)
        self._sumo_drives = True

    def step(self, action):
        if not self._active:
            raise RuntimeError("step() called after close(): call reset() to start a new episode" if self._closed else
                               "step() called before reset()" if not self._ended else
                               "step() called after the episode ended: call reset()")
        if self.cfg.control == "accel":
            accel_cmd, steer_cmd = accel_command(action), np.nan  # the tracker steers
        else:
            accel_cmd, steer_cmd = self.actions[_as_action(action, self.action_space.n)]
        total = dict.fromkeys(REWARD_TERMS, 0.0)
        red_tls: list[str] = []
        yellow_tls: list[str] = []
        for _ in range(self.action_repeat):
            ev, terms, ego_removed = self._sim_step(float(accel_cmd), float(steer_cmd))
            for k, v in terms.items():
                total[k] += v
            red_tls += ev.red_light_tls
            yellow_tls += ev.yellow_light_tls
            terminated = ev.collision or ev.goal_reached or (ev.off_road and self.cfg.terminate_off_road)
            truncated = (not terminated) and (self.steps >= self.max_steps or ego_removed)
            if terminated or truncated:
                break
        ev.red_light_tls, ev.red_light, ev.yellow_light_tls = red_tls, bool(red_tls), yellow_tls
        self.decisions += 1
        reward = float(sum(total.values()))
        if terminated or truncated:
            self._active, self._ended = False, True
        obs = self._render_obs(self.renderer)
        info = self._info(ev, total)
        info["ego_removed_by_sumo"] = ego_removed
        if terminated or truncated:  # why it ended (sumo_bev.outcomes; read once, from the state at the end)
            info["outcome_cause"] = outcome_cause(self, ev, bool(terminated), ego_removed)
        return obs, reward, bool(terminated), bool(truncated), info

    def _sim_step(self, accel_cmd: float, steer_cmd: float):
        """One SUMO step: move the ego (own kinematics, or SUMO's when it drives), step SUMO, detect events.

        Returns (events, reward terms of this step, whether SUMO dropped the ego).
        """
        e = self.cfg.ego
        before = self.ego
        ego_removed = False
        if not self._sumo_drives:
            if self.cfg.control in TRACKED:
                steer_cmd = pure_pursuit(e, before, self.route, self.events._seg)
            after = step_bicycle(e, before, accel_cmd, steer_cmd, self.dt)
            try:
                self.bridge.place_ego(after.pose, after.speed, e.length_m)
            except Exception:
                ego_removed = True  # SUMO dropped the ego (e.g. removed it after a crash); Python state stays the truth
        tls_before = self.tls
        self.traffic.top_up(self._ids)
        self.bridge.step()
        if self._sumo_drives:
            if self.bridge.ego_in_sim(self.bridge.vehicle_ids()):
                pose, speed, accel = self.bridge.ego_state()
                yaw_rate = float(wrap_angle(pose[2] - before.yaw)) / self.dt
                after = EgoState(float(pose[0]), float(pose[1]), float(pose[2]), speed, steer=0.0, accel=accel,
                                 lateral_accel=speed * yaw_rate)
            else:
                after, ego_removed = before, True
        self.ego = after
        if after.speed >= STAND_SPEED:
            self._moved_step = self.steps + 1
        self._observe()
        if self.traffic.tc.monitor_red:
            self.traffic.monitor_red(self._ids, tls_before, self.bridge.time())
        ev = self.events.detect(after.pose, e.length_m, e.width_m, front_from_centre(before.pose[:2], before.yaw, e.length_m),
                                front_from_centre(after.pose[:2], after.yaw, e.length_m), self.others, self.other_ids, tls_before)
        ego_removed = ego_removed or not self.bridge.ego_in_sim(self._ids)
        self.steps += 1
        self.episode_stats["red_lights"] += len(ev.red_light_tls)
        self.episode_stats["yellow_lights"] += len(ev.yellow_light_tls)
        self.episode_stats["collisions"] += int(ev.collision)
        return ev, self._reward_terms(after, ev), ego_removed

    def standing_s(self) -> float:
        """Seconds since the ego last moved at STAND_SPEED or faster (or since the reset)."""
        return (self.steps - self._moved_step) * self.dt

    def _reward_terms(self, s: EgoState, ev) -> dict:
        """Reward of one SUMO step: rates times the step's seconds, penalties per event (RewardConfig)."""
        w, dt = self.cfg.reward, self.dt
        speed = w.speed_weight * min(s.speed, w.target_speed) * dt
        if s.speed > w.target_speed:
            speed += w.overspeed * dt
        return {
            "collision": w.collision if ev.collision else 0.0,
            "speed": speed,
            "off_route": w.off_route * dt if ev.off_route else 0.0,
            "steer": w.steer * s.steer ** 2 * dt,
            "lateral_accel": w.lateral_accel * abs(s.lateral_accel) * dt,
            "red_light": w.red_light * len(ev.red_light_tls),
            "time": w.time * dt,
            "off_road": w.off_road if ev.off_road else 0.0,
            "goal": w.goal if ev.goal_reached else 0.0,
            "headway": self._headway_term(s, ev) if w.headway else 0.0,
            "idle": self._idle_term(s, ev) if w.idle else 0.0,
        }

    def _headway_term(self, s: EgoState, ev) -> float:
        """headway * shortfall fraction * metres driven this step (0 when the gap is safe)."""
        w = self.cfg.reward
        safe = w.headway_gap_m + w.headway_s * s.speed
        gap = leader_gap(self.route, ev.progress, self.cfg.ego.length_m, self.others)
        if gap >= safe:
            return 0.0
        return w.headway * min(1.0, 1.0 - gap / safe) * s.speed * self.dt

    def _idle_term(self, s: EgoState, ev) -> float:
        """idle * seconds of this step while the ego stands (below idle_speed) and the privileged rule driver
        (sumo_bev.drivers.RuleDriver: ground truth of signals, leaders and crossing traffic) would accelerate."""
        w = self.cfg.reward
        if s.speed >= w.idle_speed or ev.collision:
            return 0.0
        a = self._idle_judge.act(self)
        return w.idle * self.dt if self._idle_judge.acc_of[a] > 0 else 0.0

    def _info(self, ev, terms) -> dict:
        s = self.ego
        return {
            "events": ev.as_dict() if ev is not None else {},
            "reward_terms": dict(terms),
            "speed": s.speed, "steer": s.steer, "accel": s.accel, "lateral_accel": s.lateral_accel,
            "ego_pose": s.pose.copy(), "step": getattr(self, "steps", 0), "time_s": getattr(self, "steps", 0) * self.dt,
            "decisions": getattr(self, "decisions", 0),
            "vehicles": len(self.other_ids), "episode_seed": self.episode_seed, "route_length": self.route.length,
            "goal_progress": self.events.goal_s, "episode_vehicles": self.episode_vehicles,
            "episode_stats": dict(getattr(self, "episode_stats", {})),
        }

    # ---- rendering ----------------------------------------------------------------
    def _history(self):
        ho, he = self._hist_others, self._hist_ego
        n = len(ho) - 1  # frames before now
        others = [ho[-1 - a] for a in self._ages if a <= n]
        ego = [he[-1 - a] for a in self._ages if a <= n]
        return others, ego

    def _render_obs(self, renderer: BEVRenderer) -> np.ndarray:
        others_hist, ego_hist = self._history()
        e = self.cfg.ego
        return renderer.render(self.ego.pose, (e.length_m, e.width_m), self.others, others_hist, ego_hist,
                               self.route.points, self.tls)

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        if not hasattr(self, "ego"):
            raise RuntimeError("render() called before reset()")
        if self._render_renderer is None:
            self._render_renderer = BEVRenderer(self.cfg.render.bev, self.nm, self.cfg.ego.vclass, self._reach)
        return to_rgb(self._render_obs(self._render_renderer))

    def close(self):
        self._active = False
        self._closed = True
        if getattr(self, "bridge", None) is not None:
            self.bridge.close()


def _as_action(action, n: int) -> int:
    a = np.asarray(action)
    if a.shape not in ((), (1,)) or not np.issubdtype(a.dtype, np.integer):
        raise ValueError(f"action must be an integer in [0, {n}), got {action!r}")
    v = int(a.reshape(()))
    if not 0 <= v < n:
        raise ValueError(f"action {v} is outside the action space Discrete({n})")
    return v


def make(scenario="intersection5", vehicles: int = 100, aggressive: float = 0.2, control: str = "full",
         seed: int | None = None, render_mode: str | None = None, **overrides) -> SumoBEVEnv:
    """Create an environment.

    scenario: a shipped name ('roundabout', 'intersection5', 'intersection4') or a path to a
    scenario YAML. overrides: nested EnvConfig fields by name, e.g. ``bev={'height': 128,
    'width': 128}``, ``reward={'collision': -100}``, ``sim={'episode_length_s': 30}``.
    """
    if isinstance(vehicles, bool) or not isinstance(vehicles, (int, np.integer)):
        raise ConfigError(f"traffic.vehicles: expected an integer, got {vehicles!r}")
    return SumoBEVEnv(scenario, vehicles=int(vehicles), aggressive=aggressive, control=control, seed=seed,
                      render_mode=render_mode, **overrides)
