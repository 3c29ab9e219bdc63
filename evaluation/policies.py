"""Policies for evaluation: trained agents (greedy) and scripted baselines.

Every policy maps a batch of uint8 BEV observations ``(B, 11, H, W)`` to integer actions
``(B,)`` (:class:`Policy`), or, under the continuous control ``'accel'``, to float32 commands
``(B, 1)`` in [-1, 1]. A trained policy is its method's representation (the registry
:data:`training.methods.METHODS`: a frozen VAE's state pipeline,
:class:`training.latent_env.FrozenRepresentation` with the method's hazard flag, or the BEV
pixels as they are for the pixel methods) followed by the exported greedy network (the pixel
methods' includes their CNN encoder), acting greedily: argmax Q for the DQN methods, argmax of
the actor's probabilities for the discrete-SAC methods ``sac_ae`` and ``curl``, tanh(μ) of the
actor for the continuous-SAC methods ``sac_ae_continuous`` and ``curl_continuous``. With
``act="behaviour"`` a trained policy acts as its agent did at the end of training instead
(epsilon-greedy with the run's ``eps_end`` for the DQN methods, a sample of the actor's
probabilities or of its squashed Gaussian for the SAC methods), drawing from a generator seeded
by the episode seed: a diagnostic of the gap between training and greedy evaluation, not the tables' protocol.

    from evaluation.policies import load_policy
    pi = load_policy("runs/rl/intersection5/ours/seed0/policy.pt")      # trained (DQN)
    pi = load_policy("always_brake", control="speed")                     # scripted
    actions = pi.act(obs[None])

``load_policy`` accepts a ``policy.pt`` (or a trainer ``checkpoint.pt``, whose online
Q-network is used), the name of a scripted policy (:data:`SCRIPTED`, optionally written
``scripted:NAME``) or of a privileged reference driver (:data:`REFERENCE`: ``rule``,
``autopilot``; these read the simulation through ``attach(env)``, see :mod:`sumo_bev.drivers`). Errors: FileNotFoundError for a missing policy or encoder checkpoint,
ValueError for an unreadable file, an unknown method, an encoder whose channel spec,
heads or state size do not fit, or a policy trained for another control mode.
"""
from __future__ import annotations

from pathlib import Path
from typing import Protocol

import numpy as np
import torch

from sumo_bev.config import EgoConfig
from sumo_bev.ego import action_table

SCRIPTED = ("always_brake", "always_accelerate", "always_coast", "random")
"""Scripted policies: constant full brake / full throttle / coasting (no steering), or uniform random actions
(seeded by the episode seed, so reproducible). Under control 'accel': the commands -1, +1, 0, or uniform in [-1, 1]."""
ACCEL_COMMANDS = {"always_brake": -1.0, "always_accelerate": 1.0, "always_coast": 0.0}
"""The constant commands of the scripted policies under control 'accel'."""
REFERENCE = ("rule", "autopilot")
"""Privileged reference drivers (sumo_bev.drivers): they read the simulation, not the BEV."""


class Policy(Protocol):
    label: str
    """Name in tables (the method of a trained policy, unless relabelled)."""
    method: str
    control: str
    n_actions: int
    """Discrete actions (0 under control 'accel')."""

    def reset(self, seed: int) -> None:
        """Called at the start of every episode with its seed."""

    def act(self, bev: np.ndarray) -> np.ndarray:
        """uint8 (B, 11, H, W) (or (11, H, W)) -> int64 actions (B,); control 'accel': float32 commands (B, 1)."""

    def explain(self, bev: np.ndarray) -> dict | None:
        """What the policy 'sees' for one (11, H, W) frame (recording): VAE head outputs and hazard, or None."""

    def describe(self) -> dict:
        """JSON-able description for config files."""


def _batch(bev) -> np.ndarray:
    x = np.asarray(bev)
    if x.ndim == 3:
        x = x[None]
    if x.ndim != 4:
        raise ValueError(f"expected BEV observations (B, C, H, W) or (C, H, W), got shape {x.shape}")
    return x


class ScriptedPolicy:
    """Constant or random actions, independent of the observation."""

    def __init__(self, name: str, control: str = "speed", ego: EgoConfig | None = None, label: str | None = None):
        if name not in SCRIPTED:
            raise ValueError(f"unknown scripted policy {name!r}: choose one of {', '.join(SCRIPTED)}")
        table = action_table(ego or EgoConfig(), control)
        self.name, self.control = name, control
        self.n_actions = 0 if control == "accel" else len(table)
        self.label = label or name
        self.method = f"scripted:{name}"
        self._rng = np.random.default_rng(0)
        if control == "accel":
            self.action = ACCEL_COMMANDS.get(name)
            return
        accel = table[:, 0]
        straight = np.ones(len(table), bool) if control == "speed" else np.isclose(table[:, 1], 0.0)
        idx = np.nonzero(straight)[0]
        if name == "always_brake":
            self.action = int(idx[np.argmin(accel[idx])])
        elif name == "always_accelerate":
            self.action = int(idx[np.argmax(accel[idx])])
        elif name == "always_coast":
            self.action = int(idx[np.argmin(np.abs(accel[idx]))])
        else:
            self.action = None

    def reset(self, seed: int) -> None:
        self._rng = np.random.default_rng(int(seed))

    def act(self, bev) -> np.ndarray:
        n = len(_batch(bev))
        if self.control == "accel":
            if self.action is None:
                return self._rng.uniform(-1.0, 1.0, (n, 1)).astype(np.float32)
            return np.full((n, 1), self.action, np.float32)
        if self.action is None:
            return self._rng.integers(0, self.n_actions, n).astype(np.int64)
        return np.full(n, self.action, np.int64)

    def explain(self, bev) -> dict | None:
        return None

    def describe(self) -> dict:
        return {"kind": "scripted", "name": self.name, "label": self.label, "method": self.method,
                "control": self.control, "action": self.action}


class ReferencePolicy:
    """A privileged reference driver: ``rule`` (sumo_bev.drivers.RuleDriver) or ``autopilot`` (SUMO drives the ego).

    Needs the env: ``attach(env)`` after every reset (evaluation.episodes.run_episode does it). Under control
    'accel' the rule driver's chosen level (an index of ``env.actions``) is sent as that level's command.
    """

    def __init__(self, name: str, control: str = "speed", ego: EgoConfig | None = None, label: str | None = None):
        if name not in REFERENCE:
            raise ValueError(f"unknown reference driver {name!r}: choose one of {', '.join(REFERENCE)}")
        self.name, self.control = name, control
        self.n_actions = 0 if control == "accel" else len(action_table(ego or EgoConfig(), control))
        self.label = label or name
        self.method = f"reference:{name}"
        self.env = None
        self.driver = None
        if name == "rule":
            from sumo_bev.drivers import RuleDriver

            self.driver = RuleDriver()

    def reset(self, seed: int) -> None:
        self.env = None

    def attach(self, env) -> None:
        if env.cfg.control != self.control:
            raise ValueError(f"reference driver {self.name!r} was built for control {self.control!r}, the env has {env.cfg.control!r}")
        self.env = env
        if self.driver is not None:
            self.driver.attach(env)
        else:
            env.drive_by_sumo()

    def act(self, bev) -> np.ndarray:
        n = len(_batch(bev))
        if self.env is None:
            raise RuntimeError(f"reference driver {self.name!r} reads the simulation: call attach(env) after reset()")
        accel = self.control == "accel"
        if self.driver is None:  # SUMO drives; the env ignores the action
            return np.zeros((n, 1), np.float32) if accel else np.zeros(n, np.int64)
        a = self.driver.act(self.env)
        return np.full((n, 1), self.env.actions[a, 0], np.float32) if accel else np.full(n, a, np.int64)

    def explain(self, bev) -> dict | None:
        return None

    def describe(self) -> dict:
        return {"kind": "reference", "name": self.name, "label": self.label, "method": self.method, "control": self.control}


ACT_MODES = ("greedy", "behaviour")
"""How a trained policy acts: greedily (the tables' protocol) or as its training-time behaviour policy."""
BEHAVIOUR_SEED = 0xBE4A
"""Mixed with the episode seed to seed the behaviour policy's draws (so they differ from the env's)."""


class LearnedPolicy:
    """A trained agent: its method's representation (frozen VAE state pipeline or pixels) + its greedy network,
    acting greedily or (``act="behaviour"``) as its agent's behaviour policy at the end of training."""

    def __init__(self, path, rep, q, meta: dict, label: str | None = None, act: str = "greedy", agent=None):
        if act not in ACT_MODES:
            raise ValueError(f"act must be one of {', '.join(ACT_MODES)}, got {act!r}")
        self.path = str(path)
        self.rep = rep
        self.q = q
        self.meta = meta
        self.method = meta["method"]
        self.act_mode = act
        self.agent = agent
        self.label = label or (self.method if act == "greedy" else f"{self.method}_{act}")
        self.control = meta["control"]
        self.n_actions = int(meta["n_actions"])
        self.action_dim = int(meta.get("action_dim", 0))
        """Size of a continuous action (0: discrete actions)."""
        self.device = next(q.parameters()).device
        self.rng = np.random.default_rng(BEHAVIOUR_SEED)

    def reset(self, seed: int) -> None:
        self.rng = np.random.default_rng([int(seed), BEHAVIOUR_SEED])

    @torch.no_grad()
    def act(self, bev) -> np.ndarray:
        states = self.rep(_batch(bev))
        q = self.q(torch.as_tensor(states, dtype=torch.float32, device=self.device))
        if self.act_mode == "behaviour":
            return self.agent.behaviour_action(q, self.rng, self.meta["config"])
        if self.action_dim:  # a continuous agent: its greedy action from the network's output
            return self.agent.greedy_action(q)
        return q.argmax(dim=1).cpu().numpy().astype(np.int64)

    @torch.no_grad()
    def explain(self, bev) -> dict | None:
        """Decode mu with every head of the VAE: rec -> RGB (H, W, 3) uint8, plan/pred -> (H, W) float in [0, 1];
        hazard: the state's h (computed for display also when the method does not feed it to the DQN).
        None for a pixel method (no decoder)."""
        from training.latent_env import ROUTE, hazard

        if getattr(self.rep, "model", None) is None:
            return None
        x = torch.as_tensor(np.ascontiguousarray(_batch(bev)[:1])).to(self.device).float().mul_(1.0 / 255.0)
        mu, _ = self.rep.encoder(x)
        mu = mu.float()
        out = {"hazard": None, "heads": {}}
        for h, dec in self.rep.model.decoders.items():
            p = torch.sigmoid(dec(mu).float())[0].cpu().numpy()
            out["heads"][h] = (p.transpose(1, 2, 0) * 255 + 0.5).astype(np.uint8) if h == "rec" else p[0]
        if "pred" in self.rep.model.decoders:
            pred = torch.as_tensor(out["heads"]["pred"], device=self.device)[None]
            out["hazard"] = float(hazard(x[:, ROUTE], pred, self.rep.hazard_scale)[0])
        return out

    def describe(self) -> dict:
        return {"kind": "learned", "path": self.path, "label": self.label, "method": self.method,
                "control": self.control, "act": self.act_mode, **self.rep.describe(), "n_actions": self.n_actions,
                **({"action_dim": self.action_dim} if self.action_dim else {}),
                "trained_on": (self.meta.get("config") or {}).get("scenario")}


def is_scripted(spec: str) -> bool:
    """A scripted baseline or reference driver by name (not a checkpoint file)."""
    s = str(spec)
    return s.startswith("scripted:") or (s in SCRIPTED + REFERENCE and not Path(s).exists())


def _frozen_vae(method: str, spec, meta: dict, path: Path, encoder, device):
    """The frozen VAE representation a policy was trained with, checked against the policy."""
    from training.policy_file import find_encoder

    enc = Path(encoder) if encoder else find_encoder(Path(meta["encoder"]), path)
    if not enc.is_file():
        raise FileNotFoundError(f"{path}: encoder checkpoint of method {method!r} not found: {enc} "
                                f"(pass its location with --encoder)")
    try:
        rep = spec.load(enc, device, method, meta["config"].get("hazard_scale"), meta["config"].get("env"),
                        meta["config"].get("affordances"))
    except ValueError as e:
        raise ValueError(f"{path}: cannot use its encoder: {e}") from None
    if rep.state_dim != meta["state_dim"]:
        raise ValueError(f"{path}: the Q-network takes states of size {meta['state_dim']}, but {enc} gives "
                         f"{rep.state_dim}: is this the encoder the policy was trained with?")
    return rep


def load_learned(path, label: str | None = None, encoder=None, device: str = "cpu", act: str = "greedy") -> LearnedPolicy:
    from training.methods import METHODS
    from training.policy_file import read_policy_file
    from training.representations import PixelInput

    path = Path(path)
    meta = read_policy_file(path)
    name = meta["method"]
    if name not in METHODS:
        raise ValueError(f"{path}: unknown method {name!r}: known methods are {', '.join(METHODS)}")
    method = METHODS[name]
    if method.representation.kind == "frozen_vae":
        rep = _frozen_vae(name, method.representation, meta, path, encoder, device)
    else:
        rep = PixelInput(meta["export"].get("obs_shape") or ())
    try:
        q = method.agent.greedy_network(meta["export"], meta["state_dim"], meta["n_actions"])
    except (RuntimeError, KeyError, TypeError) as e:
        raise ValueError(f"{path}: Q-network weights do not fit: {e}") from None
    q.to(device).eval().requires_grad_(False)
    return LearnedPolicy(path, rep, q, meta, label, act, method.agent)


def load_policy(spec, control: str | None = None, label: str | None = None, encoder=None, device: str = "cpu",
                ego: EgoConfig | None = None, act: str = "greedy"):
    """A policy from a checkpoint path or a scripted name (see module docstring).

    control: the evaluation's control mode; a trained policy must match it (its action count
    decides), a scripted one is built for it (default 'speed'). act: how a trained policy acts
    (:data:`ACT_MODES`); a scripted one acts as it always does.
    """
    s = str(spec)
    if act not in ACT_MODES:
        raise ValueError(f"--act must be one of {', '.join(ACT_MODES)}, got {act!r}")
    if is_scripted(s):
        name = s.split(":", 1)[1] if s.startswith("scripted:") else s
        if name in REFERENCE:
            return ReferencePolicy(name, control or "speed", ego, label)
        return ScriptedPolicy(name, control or "speed", ego, label)
    pol = load_learned(s, label, encoder, device, act)
    if control is not None and control != pol.control:
        acts = "a continuous command" if pol.action_dim else f"{pol.n_actions} actions"
        raise ValueError(f"{s}: the policy was trained with control {pol.control!r} ({acts}), "
                         f"not {control!r}: evaluate it with --control {pol.control}")
    if pol.action_dim:
        if pol.action_dim != 1:
            raise ValueError(f"{s}: the policy acts with {pol.action_dim} numbers, control {pol.control!r} takes one")
        return pol
    n = len(action_table(ego or EgoConfig(), pol.control))
    if n != pol.n_actions:
        raise ValueError(f"{s}: the policy has {pol.n_actions} actions but the environment's control "
                         f"{pol.control!r} has {n} (different ego.accel_levels/steer_levels?)")
    return pol
