"""Continuous soft actor-critic on BEV pixels, as SAC-AE's and CURL's authors run it: ``sac_ae_continuous``,
``curl_continuous`` and their configs.

The env's continuous speed control (``control='accel'``: one longitudinal command in [-1, 1], the route
tracker steers; sumo_bev/env.py) lets SAC-AE and CURL act as in their papers, beside the discrete variants
of training/agents/sac.py. The SAC core follows the reference code (SAC-AE: denisyarats/pytorch_sac_ae
``sac_ae.py``; CURL: MishaLaskin/curl ``curl_sac.py``):

* actor: encoder features (detached) -> MLP -> (μ, log σ); log σ = tanh, mapped affinely into
  [``log_std_min``, ``log_std_max``] = [-10, 2]; a = tanh(μ + σ·ε), ε ~ N(0, 1), with the log-prob correction
  log π(a|s) = log N(u; μ, σ) − Σ log(1 − a² + 1e-6); greedy = tanh(μ);
* twin critics Q(z, a) on the concatenated [latent, action]; y = r + γ(1 − done)[min Q̄(s', a') − α log π(a'|s')]
  with a' sampled from the actor on the online encoder's features of s' and Q̄ the target critic on the target
  encoder's; the critic's loss trains the encoder;
* actor loss E[α log π(a|s) − min Q(s, a)] (critic on detached features), α tuned towards the target entropy
  −action_dim (Adam ``alpha_lr`` 1e-4, β₁ 0.5, α₀ = 0.1); actor and α every ``actor_update_freq`` (2) gradient
  steps, targets (critic τ 0.01, encoder τ 0.05) every ``target_update_freq`` (2); Adam 1e-3.

The rest keeps the discrete variants' conventions (training/agents/sac.py's docstring says why): the same
:class:`~training.agents.sac.SACEncoder` shared by actor and critic, MLP heads 256-256 (authors: 1024), one
frame, α in the env's reward units (the agent's temperature is α × ``reward_scale``), the loop's
:class:`~training.agents.base.LoopSettings`, the update schedule and saving of :class:`~training.agents.sac.SACAgent`.
The representation losses are those of the discrete variants, composed, not copied:
:class:`SACAEContinuousAgent` takes SAC-AE's auto-encoder from :class:`~training.agents.sac_ae.SACAEAgent`,
:class:`CURLContinuousAgent` CURL's crops, InfoNCE and momentum encoder from :class:`~training.agents.curl.CURLAgent`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from sumo_bev.config import from_dict

from .base import mlp
from .curl import CURLAgent, CURLConfig
from .sac import SACAgent, SACCoreConfig, SACEncoder
from .sac_ae import SACAEAgent, SACAEConfig


@dataclass
class SACContinuousConfig(SACCoreConfig):
    """Continuous SAC core of ``sac_ae_continuous`` and ``curl_continuous``: the fields every SAC config has
    (:class:`~training.agents.sac.SACCoreConfig`, the authors' values) and the Gaussian actor's log σ range."""

    log_std_min: float = -10.0
    """Lower end of the actor's log σ (its tanh output is mapped affinely onto [log_std_min, log_std_max])."""
    log_std_max: float = 2.0
    """Upper end of the actor's log σ."""

    def validate_own(self, need) -> None:
        need(self.log_std_min < self.log_std_max, "log_std_min", f"must be below log_std_max ({self.log_std_max})")


@dataclass
class SACAEContinuousConfig(SACContinuousConfig):
    """Hyper-parameters of ``sac_ae_continuous``: the continuous SAC core and SAC-AE's auto-encoder."""

    ae: SACAEConfig = field(default_factory=SACAEConfig)
    """The auto-encoder (training/agents/sac_ae.py)."""


@dataclass
class CURLContinuousConfig(SACContinuousConfig):
    """Hyper-parameters of ``curl_continuous``: the continuous SAC core and CURL's crops and contrastive loss."""

    curl: CURLConfig = field(default_factory=CURLConfig)
    """The crops and the contrastive loss (training/agents/curl.py)."""


# --------------------------------------------------------------------------------------
# networks
# --------------------------------------------------------------------------------------


class GaussianActor(nn.Module):
    """latent (B, F) -> (B, 2·A): μ, then log σ squashed into [log_std_min, log_std_max] (tanh, affine map)."""

    def __init__(self, features: int, hidden, action_dim: int, log_std_min: float, log_std_max: float):
        super().__init__()
        self.trunk = mlp(features, hidden, 2 * action_dim)
        self.log_std_min, self.log_std_max = float(log_std_min), float(log_std_max)

    def forward(self, z):
        mu, log_std = self.trunk(z).chunk(2, dim=-1)
        log_std = self.log_std_min + 0.5 * (self.log_std_max - self.log_std_min) * (torch.tanh(log_std) + 1)
        return torch.cat([mu, log_std], dim=-1)


class TwinQAction(nn.Module):
    """Two critic heads Q(z, a): [latent, action] -> one value each."""

    def __init__(self, features: int, hidden, action_dim: int):
        super().__init__()
        self.q1 = mlp(features + action_dim, hidden, 1)
        self.q2 = mlp(features + action_dim, hidden, 1)

    def forward(self, z, a):
        x = torch.cat([z, a], dim=-1)
        return self.q1(x).squeeze(-1), self.q2(x).squeeze(-1)


def squashed_sample(out: torch.Tensor, noise: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Action a = tanh(μ + σ·noise) in [-1, 1] (B, A) and its log-density log π(a|s) (B,) from the actor's output
    ``out`` = (μ, log σ) and standard-normal ``noise`` (B, A): the Gaussian's log-density at u = μ + σ·noise minus
    Σ log(1 − a² + 1e-6) (the tanh's Jacobian, as the authors write it)."""
    mu, log_std = out.chunk(2, dim=-1)
    a = torch.tanh(mu + noise * log_std.exp())
    logp = (-0.5 * noise.pow(2) - log_std).sum(-1) - 0.5 * math.log(2 * math.pi) * noise.shape[-1]
    return a, logp - torch.log(F.relu(1 - a.pow(2)) + 1e-6).sum(-1)


# --------------------------------------------------------------------------------------
# the agent
# --------------------------------------------------------------------------------------


class SACContinuousAgent(SACAgent):
    """Continuous SAC on BEV pixels (module docstring): the discrete agent's construction, encoder, targets, α,
    update schedule, variant hooks (``build_aux``, ``aux_step``, ``views``, ``make_policy``) and saving, with a
    squashed-Gaussian actor and critics on [latent, action] (``make_heads``). Fits
    :class:`training.agents.base.Agent`: ``n_actions`` is 0 (no discrete actions), actions are float32 (B, A) in
    [-1, 1], A = ``action_dim``."""

    config_class = SACContinuousConfig
    """The ``agent:`` section of a run of this agent."""

    def __init__(self, obs_shape, action_dim: int, sac: SACContinuousConfig | None = None, gamma: float = 0.99,
                 batch_size: int = 64, train_every: int = 1, reward_scale: float = 1.0,
                 device: str | torch.device = "cpu"):
        """``action_dim``: size of the env's Box action; the rest as :class:`~training.agents.sac.SACAgent`'s (α in the
        unscaled reward units: the agent's temperature is α × ``reward_scale``)."""
        self.action_dim = int(action_dim)
        super().__init__(obs_shape, 0, sac, gamma=gamma, batch_size=batch_size, train_every=train_every,
                         reward_scale=reward_scale, device=device)

    def make_heads(self, features: int, sac: SACContinuousConfig) -> tuple[nn.Module, nn.Module]:
        """The squashed-Gaussian actor (latent -> (μ, log σ)) and the twin critics Q(z, a)."""
        return (GaussianActor(features, sac.hidden, self.action_dim, sac.log_std_min, sac.log_std_max),
                TwinQAction(features, sac.hidden, self.action_dim))

    def entropy_target(self, sac) -> float:
        """The authors' target entropy −action_dim (nats)."""
        return -float(self.action_dim)

    # -- acting --------------------------------------------------------------------------
    @torch.no_grad()
    def actor_output(self, obs: np.ndarray) -> torch.Tensor:
        """(μ, log σ) (B, 2·A) for a batch of uint8 observations (or one frame)."""
        x = np.asarray(obs)
        if x.ndim == len(self.obs_shape):
            x = x[None]
        return self.policy(self._obs(x))

    def probs(self, obs: np.ndarray) -> np.ndarray:
        """Not defined: a continuous policy has a density, not action probabilities (:meth:`actor_output` gives its
        (μ, log σ))."""
        raise TypeError(f"{type(self).__name__} acts with continuous commands: it has no action probabilities "
                        f"(actor_output() gives the squashed Gaussian's mu and log sigma)")

    def act(self, obs: np.ndarray, rng: np.random.Generator | None = None, step: int | None = None) -> np.ndarray:
        """float32 actions (B, A) in [-1, 1]: greedy tanh(μ) (``step=None``), else a sample of the squashed
        Gaussian (noise drawn with ``rng``)."""
        out = self.actor_output(obs)
        return self.greedy_action(out) if step is None else self.behaviour_action(out, rng, {})

    @staticmethod
    def greedy_action(out: torch.Tensor) -> np.ndarray:
        """The greedy action tanh(μ) (B, A) float32 from the greedy network's output ``out`` = (μ, log σ)."""
        mu, _ = out.float().chunk(2, dim=-1)
        return torch.tanh(mu).cpu().numpy().astype(np.float32)

    @staticmethod
    def behaviour_action(out: torch.Tensor, rng: np.random.Generator, config: dict) -> np.ndarray:
        """The behaviour policy of training, from the greedy network's output ``out`` = (μ, log σ): a sample
        tanh(μ + σ·ε), ε standard normal drawn with ``rng``; float32 (B, A)."""
        out = out.float()
        noise = torch.as_tensor(rng.standard_normal((len(out), out.shape[1] // 2)), dtype=out.dtype, device=out.device)
        return squashed_sample(out, noise)[0].cpu().numpy().astype(np.float32)

    # -- learning -------------------------------------------------------------------------
    def sample(self, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """An action of the actor on latents ``z`` and its log π (noise from torch's generator, as the authors)."""
        out = self.actor(z)
        return squashed_sample(out, torch.randn(len(out), self.action_dim, device=out.device, dtype=out.dtype))

    def soft_value(self, nxt_f: torch.Tensor) -> torch.Tensor:
        """V(s') (B,) of scaled next frames at an action sampled from π on the online encoder's features: the target
        critics' value (``target_q``) − α log π."""
        a2, logp2 = self.sample(self.encoder.embed(nxt_f))
        return self.twin_target(*self.critic_target(self.encoder_target.embed(nxt_f), a2)) - self.alpha.detach() * logp2

    def critic_values(self, obs_f: torch.Tensor, action) -> tuple[torch.Tensor, torch.Tensor]:
        """Both critics' Q(s, a) (B,) of scaled frames at the replay's float actions, with their gradient."""
        a = torch.as_tensor(action, device=self.device, dtype=torch.float32).reshape(-1, self.action_dim)
        return self.critic(self.encoder.embed(obs_f), a)

    def actor_step(self, z: torch.Tensor) -> dict:
        """The actor's and α's step on the (detached) latent ``z``; the critic sees it detached too."""
        a, logp = self.sample(z)
        q = torch.min(*self.critic(z, a))
        actor_loss = (self.alpha.detach() * logp - q).mean()
        self.actor_opt.zero_grad(set_to_none=True)
        actor_loss.backward()  # (also fills the critic's gradients; the critic's step clears them first)
        self.actor_opt.step()
        alpha_loss = (self.alpha * (-logp.detach() - self.target_entropy)).mean()
        self.alpha_opt.zero_grad(set_to_none=True)
        alpha_loss.backward()
        self.alpha_opt.step()
        return {"actor_loss": float(actor_loss.detach()), "entropy": float(-logp.detach().mean()),
                "alpha": float(self.alpha.detach()) / self.reward_scale}

    # -- saving ---------------------------------------------------------------------------
    def export(self) -> dict:
        """policy.pt payload: the discrete agent's (greedy network = encoder + actor, input shape, config) with the
        action size; the greedy action is tanh(μ) of the network's output (:meth:`greedy_action`)."""
        return {**super().export(), "action_dim": self.action_dim}

    @classmethod
    def greedy_network(cls, payload: dict, state_dim: int, n_actions: int) -> nn.Module:
        """The greedy network of an exported agent (uint8 BEV -> (μ, log σ)), for evaluation; ``n_actions`` is not
        used (the size is the payload's ``action_dim``)."""
        sac = from_dict(cls.config_class, dict(payload["sac"] or {}))
        enc = SACEncoder(cls.encoder_input_shape(tuple(payload["obs_shape"]), sac), sac.cnn, cls.tanh)
        actor = GaussianActor(enc.features, sac.hidden, int(payload["action_dim"]), sac.log_std_min, sac.log_std_max)
        pol = cls.make_policy(enc, actor, sac)
        pol.load_state_dict(payload["q"])
        return pol


# --------------------------------------------------------------------------------------
# the variants: the continuous core + the discrete variants' representation losses
# --------------------------------------------------------------------------------------


class SACAEContinuousAgent(SACContinuousAgent, SACAEAgent):
    """``sac_ae_continuous``: continuous SAC + SAC-AE's regularised auto-encoder (``build_aux``, ``aux_step`` of
    :class:`~training.agents.sac_ae.SACAEAgent`)."""

    config_class = SACAEContinuousConfig
    """The ``agent:`` section of a run of this agent."""


class CURLContinuousAgent(SACContinuousAgent, CURLAgent):
    """``curl_continuous``: continuous SAC on random crops + CURL's bilinear InfoNCE with the momentum (target)
    encoder (crops, views, policy and loss of :class:`~training.agents.curl.CURLAgent`)."""

    config_class = CURLContinuousConfig
    """The ``agent:`` section of a run of this agent."""
