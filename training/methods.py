"""The method registry: every method of the paper's comparison, as one entry each.

A :class:`Method` names its representation (what the agent sees), its agent class, its replay
and its hyper-parameters dataclass. The trainer (training/dqn.py), evaluation's policy loading
(evaluation/policies.py), the pipeline and the tables/curves (their row order) go through
:data:`METHODS`; nothing else knows a method by name. Adding a method is one entry here plus,
if it needs one, its agent class (it must fit :class:`training.agents.Agent`).

Representations:

* :class:`FrozenVAE` (``ours`` and the ablations): the frozen multi-head VAE's mu, plus the
  hazard h when ``hazard`` (training/latent_env.py); the VAE with exactly ``heads`` is
  ``{vae_dir}/{heads}/vae.pt`` unless ``encoder`` names one; + the plan extent g when ``plan``, + the
  readings of the BEV named by ``DQNConfig.affordances`` (training/affordances.py: free / trail / stop
  distances, ego speed) when ``affordances``.
* :class:`Pixels` (``dqn_cnn_e2e``, ``sac_ae``, ``curl``): the uint8 BEV itself; the agent's
  own encoder learns from it (training/pixel_dqn.py: the TD loss; training/sac.py: discrete
  SAC's critic loss + an auto-encoder or a contrastive loss).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .agents import Agent, DQNAgent
from .dqn import DQNConfig
from .pixel_dqn import PixelDQNAgent, PixelInput
from .replay import PixelReplay, ReplayBuffer
from .sac import CURLAgent, SACAEAgent, SACConfig


def heads_name(heads) -> str:
    return "_".join(heads)


@dataclass(frozen=True)
class FrozenVAE:
    """State = mu of a frozen VAE with these heads (+ the hazard h from its prediction head, + the plan
    extent g from its planning head when ``plan``)."""

    heads: tuple[str, ...]
    hazard: bool
    plan: bool = False
    affordances: bool = False
    """Append the readings of the BEV named by ``DQNConfig.affordances`` (training/affordances.py)."""
    kind = "frozen_vae"

    def describe(self) -> str:
        return (f"frozen VAE ({', '.join(self.heads)}) mu" + (" + hazard h" if self.hazard else "")
                + (" + plan extent g" if self.plan else "") + (" + BEV affordances" if self.affordances else ""))

    def encoder_path(self, cfg: DQNConfig) -> Path:
        return Path(cfg.encoder) if cfg.encoder else Path(cfg.vae_dir) / heads_name(self.heads) / "vae.pt"

    def check(self, cfg: DQNConfig, method: str) -> None:
        """Fail before any environment starts when the VAE is missing."""
        path = self.encoder_path(cfg).resolve()
        if not path.is_file():
            raise FileNotFoundError(f"encoder checkpoint for method {method!r} not found: {path} "
                                    f"(train it with: python -m training.vae --heads {','.join(self.heads)} "
                                    f"--out {path.parent})")

    def build(self, cfg: DQNConfig, device, method: str, obs_space=None):
        """The representation for training: a FrozenRepresentation of the method's VAE."""
        self.check(cfg, method)
        return self.load(self.encoder_path(cfg).resolve(), device, method, cfg.hazard_scale, cfg.env, cfg.affordances)

    def load(self, path: Path, device, method: str, hazard_scale=None, env: dict | None = None, affordances=None):
        """The representation from the VAE at ``path``; ``env``: the run's EnvConfig overrides (the BEV
        geometry the affordances need); ``affordances``: their names (None = the set of policies saved
        before it was configurable)."""
        from .latent_env import FrozenRepresentation

        aff = None
        if self.affordances:
            from sumo_bev.config import EnvConfig, merge

            from .affordances import LEGACY, BEVAffordances
            ec = merge(EnvConfig(), dict(env or {}), "env")
            aff = BEVAffordances(ec.bev, ec.ego.length_m, device, names=tuple(affordances or LEGACY),
                                 step_length=ec.sim.step_length)
        rep = FrozenRepresentation(path, use_hazard=self.hazard, device=str(device), hazard_scale=hazard_scale,
                                   use_plan=self.plan, affordances=aff)
        if set(rep.heads) != set(self.heads):
            raise ValueError(f"{path}: method {method!r} needs a VAE with heads {list(self.heads)}, "
                             f"this one has {list(rep.heads)}")
        return rep

    def wrap(self, envs, rep):
        """The vector env whose observations are the states (all envs encoded in one batch)."""
        from .latent_env import LatentVectorObservation

        return LatentVectorObservation(envs, rep)

    def policy_fields(self, rep) -> dict:
        """What policy.pt / checkpoint.pt record of the representation."""
        return {"encoder": rep.checkpoint, "state_dim": rep.state_dim}


@dataclass(frozen=True)
class Pixels:
    """Observation = the uint8 BEV (11, H, W); the agent learns its encoder."""

    kind = "pixels"
    heads: tuple[str, ...] = ()
    hazard: bool = False
    learned_by: str = "TD loss"
    """What trains the agent's encoder (for describe())."""

    def describe(self) -> str:
        return f"11-channel uint8 BEV, CNN encoder learned end to end ({self.learned_by})"

    def check(self, cfg: DQNConfig, method: str) -> None:
        pass

    def build(self, cfg: DQNConfig, device, method: str, obs_space=None):
        return PixelInput(obs_space.shape)

    def wrap(self, envs, rep):
        return envs

    def policy_fields(self, rep) -> dict:
        return {"encoder": "", "state_dim": int(np.prod(rep.state_shape)), "obs_shape": list(rep.state_shape)}


@dataclass(frozen=True)
class Method:
    name: str
    representation: FrozenVAE | Pixels
    agent: type
    """Agent class (fits training.agents.Agent)."""
    replay: type
    """Replay class: ReplayBuffer (state vectors) or PixelReplay (uint8 frames, next by index)."""
    hparams: type
    """The dataclass of this method's agent hyper-parameters: DQNConfig for the DQN methods, SACConfig (a run's
    ``DQNConfig.sac`` section) for the SAC methods."""
    summary: str
    """One line for tables and the README."""

    def make_agent(self, rep, n_actions: int, cfg, device) -> Agent:
        """The agent of a run of ``cfg`` on the representation ``rep``."""
        return self.agent.from_config(rep.state_shape, n_actions, cfg, device)

    def make_replay(self, rep, cfg):
        return self.replay.from_config(rep.state_shape, cfg)

    def replay_bytes(self, rep, cfg) -> int:
        """Bytes the replay of ``cfg.buffer_size`` will take (checked against ``cfg.replay_memory_gb``)."""
        n_step = {"n_step": cfg.n_step} if getattr(cfg, "n_step", 1) > 1 else {}  # only state replays take n-step rows
        return self.replay.nbytes_for(cfg.buffer_size, rep.state_shape, **n_step)


def _vae(name, heads, hazard, summary, plan=False, affordances=False):
    return Method(name, FrozenVAE(tuple(heads), hazard, plan, affordances), DQNAgent, ReplayBuffer, DQNConfig, summary)


METHODS: dict[str, Method] = {m.name: m for m in (
    _vae("ours", ("rec", "plan", "pred"), True, "the paper's agent: VAE with all three heads + hazard signal"),
    _vae("dqn_rec", ("rec",), False, "VAE with the reconstruction head only"),
    _vae("dqn_rec_plan", ("rec", "plan"), False, "VAE with reconstruction + planning heads"),
    _vae("dqn_rec_pred", ("rec", "pred"), False, "VAE with reconstruction + prediction heads"),
    _vae("dqn_rec_plan_pred", ("rec", "plan", "pred"), False, "VAE with all three heads, no hazard signal"),
    _vae("ours_plan", ("rec", "plan", "pred"), True, "ours + the plan extent g from the planning head (not in the paper)",
         plan=True),
    _vae("ours_aff", ("rec", "plan", "pred"), True, "ours_plan + free / trail / stop distances and the ego's "
         "speed read from the BEV (training/affordances.py; not in the paper)", plan=True, affordances=True),
    _vae("dqn_rec_aff", ("rec",), False, "dqn_rec + the same BEV readings as ours_aff (the control for it; "
         "not in the paper)", affordances=True),
    Method("dqn_cnn_e2e", Pixels(), PixelDQNAgent, PixelReplay, DQNConfig,
           "DQN with a CNN encoder learned end to end from the BEV (no VAE)"),
    Method("sac_ae", Pixels(learned_by="critic loss + RAE reconstruction"), SACAEAgent, PixelReplay, SACConfig,
           "SAC-AE (Yarats et al. 2019): discrete SAC, encoder trained by the critic and a regularised auto-encoder"),
    Method("curl", Pixels(learned_by="critic loss + contrastive InfoNCE on random crops"), CURLAgent, PixelReplay,
           SACConfig, "CURL (Laskin et al. 2020): discrete SAC on random crops, encoder trained by the critic and InfoNCE"),
)}


def get(name: str) -> Method:
    """The method called ``name``; ValueError listing the known ones."""
    if name not in METHODS:
        raise ValueError(f"unknown method {name!r}: known methods are {', '.join(METHODS)}")
    return METHODS[name]


def vae_heads(names) -> list[tuple[str, ...]]:
    """The VAE head sets the methods ``names`` need (frozen-VAE methods only), in order, without repeats."""
    out = []
    for n in names:
        rep = get(n).representation
        if rep.kind == "frozen_vae" and rep.heads not in out:
            out.append(rep.heads)
    return out
