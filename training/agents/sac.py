"""Discrete soft actor-critic on BEV pixels: the core of ``sac_ae`` and ``curl`` and its config.

The two state-of-the-art pixel baselines (training/agents/sac_ae.py, training/agents/curl.py) are
this agent plus an auxiliary representation loss, on the env's own discrete actions (the same
action set, replay, loop and evaluation as every DQN method).

**Discrete SAC** (Christodoulou 2019, "Soft actor-critic for discrete action settings"), not
the papers' continuous SAC: the actor outputs a categorical distribution π(·|s) over the
``n_actions`` env actions (logits, softmax); the twin critics output Q(s, ·) for every action;
the soft value is the expectation under the policy, V(s') = Σ_a π(a|s') [min(Q̄₁, Q̄₂)(s', a)
− α log π(a|s')], so no action is sampled in the losses; the actor minimises
Σ_a π(a|s) [α log π(a|s) − min(Q₁, Q₂)(s, a)]; α is tuned automatically towards the target
entropy H̄ = ``target_entropy_ratio`` · log(n_actions) (0.5 by default: Christodoulou's 0.98
keeps a 3-action policy near uniform — at most ~0.46 on its best action — which for driving
means braking and accelerating at random; CleanRL's discrete SAC uses 0.89; 0.5 allows
~0.86 on the best of 3 actions). Training explores by sampling π; greedy = argmax π (= argmax
of the logits), which is what evaluation loads. Everything else follows the papers'
reference code: the encoder (conv layers + linear + LayerNorm, + tanh in SAC-AE, none in CURL)
is shared by actor and critic; the critic's loss trains it, the actor sees its features
detached; targets (critic heads τ = 0.01, encoder τ = 0.05) are Polyak-averaged every
``target_update_freq`` (2) gradient steps, actor and α are updated every
``actor_update_freq`` (2); Adam 1e-3 (α: 1e-4, β₁ 0.5), α₀ = 0.1. Differences, for a CPU and
this env: the conv layers are pixel_dqn's Nature-DQN-shaped ones (``agent.cnn``: 8×8/4, 4×4/2,
3×3/1, not four 3×3 layers of 32 filters), MLP heads 256-256 (SAC-AE: 1024), one frame (no
frame stack: the BEV's channels already carry the route and the predicted motion), the whole
encoder (not only its conv layers) shared by actor and critic, and CURL's encoder stepped once
per contrastive update (its reference code steps it twice, through two optimisers).

**α is in the env's reward units** (per decision, before ``reward_scale``): the agent learns on
rewards × ``reward_scale`` (the loop's, 0.01 by default), so its internal temperature is
α · ``reward_scale`` — the same policies as SAC on unscaled rewards with temperature α. The papers'
α₀ = 0.1 is for DeepMind-Control rewards of 0..1 per env step (up to about 8 per agent step with action
repeat); this env pays about -0.5..+5 per decision (time term, speed term at 10 m/s), so 0.1 has the
same weight here. Applied to the scaled rewards unchanged (the first published CPU agents), α₀ = 0.1
outweighed the scaled reward (-0.005..+0.05 per decision) and could not come down: Adam moves log α by
about ``alpha_lr`` per update, about 0.56 over a 45 k-decision run with one actor update per 8
decisions, so α ended at 0.060 in both runs, π stayed uniform (entropy 1.098 = log 3 on dataset frames),
and the agents never once reached the goal in training (0 of 238 / 231 episodes on the roundabout).

Run-level settings come from the loop (:class:`training.agents.base.LoopSettings`: gamma, batch_size,
train_every, reward_scale); ``exploration()`` is the current α in reward units (logged in the
'epsilon' column).
"""
from __future__ import annotations

import copy
import math
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from sumo_bev.config import checker, from_dict, to_dict

from .base import AgentConfig, LoopSettings, mlp, sample_categorical
from .pixel_dqn import CNNConfig, conv_layers, conv_sizes, pixels_in

VARIANT_SECTIONS = ("ae", "curl")
"""The variants' own sections of a ``sac`` mapping written before each variant had its config (both in one)."""


@dataclass
class SACCoreConfig(AgentConfig):
    """What the discrete (:class:`SACConfig`) and the continuous (training/agents/sac_continuous.py) SAC configs
    share: the encoder, the heads, the optimisers, α and the targets (SAC-AE's and CURL's values unless noted)."""

    cnn: CNNConfig = field(default_factory=lambda: CNNConfig(features=50))
    """Encoder: pixel_dqn's conv layers, then linear -> ``features`` (SAC-AE/CURL: 50) -> LayerNorm (-> tanh in the
    SAC-AE variants)."""
    hidden: list[int] = field(default_factory=lambda: [256, 256])
    """Hidden layers of the actor and of each critic head (SAC-AE: 1024, 1024)."""
    actor_lr: float = 1e-3
    """Adam learning rate of the actor head."""
    critic_lr: float = 1e-3
    """Adam learning rate of the critic heads and the encoder under the critic's loss."""
    alpha_lr: float = 1e-4
    """Adam learning rate of log α."""
    alpha_beta: float = 0.5
    """Adam β₁ of log α (SAC-AE: 0.5)."""
    init_alpha: float = 0.1
    """Initial temperature α, in the env's reward units per decision (the agent's own is α × reward_scale;
    module docstring)."""
    critic_tau: float = 0.01
    """Polyak rate of the target critic heads, per target update."""
    encoder_tau: float = 0.05
    """Polyak rate of the target (CURL: momentum) encoder, per target update."""
    actor_update_freq: int = 2
    """Gradient steps between actor and α updates."""
    target_update_freq: int = 2
    """Gradient steps between target updates."""
    target_q: str = "min"
    """How the twin target critics make the soft value of s': ``min`` (SAC's clipped double Q) or ``mean`` (their
    average: no pessimistic bias on actions whose outcome varies)."""
    critic_loss: str = "mse"
    """The critics' regression loss: ``mse`` (SAC) or ``huber`` (smooth L1, the DQN methods' TD loss)."""

    def validate(self, where=""):
        need = checker(where)
        for name in ("actor_lr", "critic_lr", "alpha_lr", "init_alpha"):
            need(getattr(self, name) > 0, name, "must be > 0")
        need(0 <= self.alpha_beta < 1, "alpha_beta", "must be in [0, 1)")
        for name in ("critic_tau", "encoder_tau"):
            need(0 < getattr(self, name) <= 1, name, "must be in (0, 1]")
        for name in ("actor_update_freq", "target_update_freq"):
            need(getattr(self, name) >= 1, name, "must be >= 1")
        need(len(self.hidden) >= 1 and all(h >= 1 for h in self.hidden), "hidden", "needs layers of width >= 1")
        need(self.target_q in ("min", "mean"), "target_q", f"must be 'min' or 'mean', got {self.target_q!r}")
        need(self.critic_loss in ("mse", "huber"), "critic_loss", f"must be 'mse' or 'huber', got {self.critic_loss!r}")
        self.validate_own(need)

    def validate_own(self, need) -> None:
        """The checks of a subclass's own fields (``need`` = the checker of :meth:`validate`)."""


@dataclass
class SACConfig(SACCoreConfig):
    """Discrete SAC core of SAC-AE and CURL; their configs (training/agents/sac_ae.py, curl.py) add their part."""

    target_entropy_ratio: float = 0.5
    """Target entropy = ratio · log(n_actions) (Christodoulou: 0.98, too close to uniform for 3 actions; see the
    module docstring)."""

    SECTION: ClassVar[str] = ""
    """The key of a variant's own section (``ae``, ``curl``) in a stored ``sac`` mapping."""
    LEGACY_KEYS = ("sac",)

    @classmethod
    def section(cls, sac: dict) -> dict:
        """The keys of a stored ``sac`` mapping this config takes: an old one (a run before the ``agent:`` section,
        or its policy.pt) holds the sections of both variants, ``ae`` and ``curl``; the other variant's is dropped."""
        return {k: v for k, v in dict(sac or {}).items() if k not in VARIANT_SECTIONS or k == cls.SECTION}

    @classmethod
    def from_legacy(cls, flat: dict) -> dict:
        """An old flat trainer config held this agent's settings in its ``sac`` section."""
        return cls.section(flat.get("sac") or {})

    def validate_own(self, need) -> None:
        need(0 < self.target_entropy_ratio < 1, "target_entropy_ratio", "must be in (0, 1)")


# --------------------------------------------------------------------------------------
# networks
# --------------------------------------------------------------------------------------


class SACEncoder(nn.Module):
    """uint8-valued BEV (B, C, H, W) in 0..255 -> latent (B, cnn.features): conv layers, linear, LayerNorm
    (SAC-AE's encoder), then tanh when ``tanh`` (SAC-AE; CURL keeps the LayerNorm output)."""

    def __init__(self, obs_shape, cnn: CNNConfig, tanh: bool):
        super().__init__()
        self.conv = nn.Sequential(*conv_layers(obs_shape[0], cnn), nn.Flatten()).to(memory_format=torch.channels_last)
        self.sizes = conv_sizes(obs_shape, cnn)
        h, w = self.sizes[-1]
        self.fc = nn.Linear(cnn.channels[-1] * h * w, cnn.features)
        self.ln = nn.LayerNorm(cnn.features)
        self.tanh = tanh
        self.features = cnn.features

    def forward(self, x):
        return self.embed(pixels_in(x))

    def embed(self, x: torch.Tensor) -> torch.Tensor:
        """The latent of frames already scaled by :func:`pixels_in` (float in [0, 1], channels-last): a batch
        converted once serves every encoder pass of a gradient step."""
        z = self.ln(self.fc(self.conv(x)))
        return torch.tanh(z) if self.tanh else z


class TwinQ(nn.Module):
    """Two critic heads: latent -> Q(s, ·) for every action, each."""

    def __init__(self, features: int, hidden, n_actions: int):
        super().__init__()
        self.q1 = mlp(features, hidden, n_actions)
        self.q2 = mlp(features, hidden, n_actions)

    def forward(self, z):
        return self.q1(z), self.q2(z)


class SACPolicy(nn.Module):
    """The greedy network evaluation loads: uint8 BEV -> (``view``: the centre crop in curl) -> encoder -> actor
    logits. argmax of the logits = argmax of π = the greedy action."""

    def __init__(self, encoder: SACEncoder, actor: nn.Module):
        super().__init__()
        self.encoder, self.actor = encoder, actor

    def view(self, x):
        """The encoder's input from a uint8 BEV batch (the frame as it is)."""
        return x

    def forward(self, x):
        return self.actor(self.encoder(self.view(x)))


# --------------------------------------------------------------------------------------
# the agent
# --------------------------------------------------------------------------------------


def soft_update(net: nn.Module, target: nn.Module, tau: float) -> None:
    with torch.no_grad():
        for p, tp in zip(net.parameters(), target.parameters()):
            tp.lerp_(p, tau)


class SACAgent:
    """Discrete SAC on BEV pixels (module docstring); :class:`SACAEAgent` and :class:`CURLAgent` add their
    representation loss (``aux_step``) and, for CURL, the crops (``views``). Fits :class:`training.agents.base.Agent`."""

    config_class = SACConfig
    """The ``agent:`` section of a run of this agent (each variant has its own)."""
    tanh = True
    """tanh on the encoder's output (SAC-AE: yes; CURL: no)."""

    def __init__(self, obs_shape, n_actions: int, sac: SACConfig | None = None, gamma: float = 0.99,
                 batch_size: int = 64, train_every: int = 1, reward_scale: float = 1.0,
                 device: str | torch.device = "cpu"):
        """``reward_scale``: the factor the replay's rewards carry (the loop's reward_scale); α is in the
        unscaled units, so the agent's temperature is α × reward_scale."""
        self.device = torch.device(device)
        self.reward_scale = float(reward_scale)
        self.obs_shape = tuple(int(d) for d in obs_shape)
        self.n_actions, self.gamma = int(n_actions), float(gamma)
        self.batch_size, self.train_every = int(batch_size), int(train_every)
        self.sac = sac = sac or self.config_class()
        self.input_shape = self.encoder_input_shape(self.obs_shape, sac)
        self.encoder = SACEncoder(self.input_shape, sac.cnn, self.tanh).to(self.device)
        f = self.encoder.features
        self.actor, self.critic = (m.to(self.device) for m in self.make_heads(f, sac))
        self.encoder_target = copy.deepcopy(self.encoder).requires_grad_(False)
        self.critic_target = copy.deepcopy(self.critic).requires_grad_(False)
        self.policy = self.make_policy(self.encoder, self.actor, sac)
        self.log_alpha = torch.tensor(math.log(sac.init_alpha * self.reward_scale), device=self.device,
                                      requires_grad=True)  # of the agent's α (scaled reward units)
        self.target_entropy = self.entropy_target(sac)
        self.critic_opt = torch.optim.Adam([*self.encoder.parameters(), *self.critic.parameters()], lr=sac.critic_lr)
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=sac.actor_lr)
        self.alpha_opt = torch.optim.Adam([self.log_alpha], lr=sac.alpha_lr, betas=(sac.alpha_beta, 0.999))
        self.build_aux()
        self.updates = 0
        """Update opportunities so far (calls of ``update``)."""
        self.gradient_steps = 0

    # -- construction, per variant ------------------------------------------------------
    @staticmethod
    def encoder_input_shape(obs_shape, sac):
        return tuple(obs_shape)

    @staticmethod
    def make_policy(encoder, actor, sac) -> SACPolicy:
        return SACPolicy(encoder, actor)

    def make_heads(self, features: int, sac) -> tuple[nn.Module, nn.Module]:
        """The actor (latent -> logits) and the twin critics (latent -> Q(s, ·)) on ``features``-d latents (the
        continuous agent, training/agents/sac_continuous.py, has its own)."""
        return mlp(features, sac.hidden, self.n_actions), TwinQ(features, sac.hidden, self.n_actions)

    def entropy_target(self, sac) -> float:
        """The target entropy H̄ = ``target_entropy_ratio`` · log(n_actions), in nats."""
        return sac.target_entropy_ratio * math.log(self.n_actions)

    def build_aux(self) -> None:
        """The representation loss's modules and optimiser (none in plain SAC)."""
        self.aux: dict[str, nn.Module] = {}
        self.aux_opt = None

    @classmethod
    def from_config(cls, obs_shape, n_actions: int, cfg: SACConfig, run: LoopSettings, device) -> "SACAgent":
        """The agent of a run: its ``agent:`` section ``cfg`` and the loop's gamma, batch size, update frequency
        and reward scale."""
        return cls(obs_shape, n_actions, cfg, gamma=run.gamma, batch_size=run.batch_size,
                   train_every=run.train_every, reward_scale=run.reward_scale, device=device)

    # -- acting --------------------------------------------------------------------------
    @property
    def alpha(self) -> torch.Tensor:
        """The agent's temperature, in the replay's (scaled) reward units."""
        return self.log_alpha.exp()

    def _obs(self, obs) -> torch.Tensor:
        return torch.as_tensor(np.ascontiguousarray(obs), device=self.device)

    @torch.no_grad()
    def probs(self, obs: np.ndarray) -> np.ndarray:
        """π(·|s) for a batch of uint8 observations (or one frame): (B, n_actions), rows summing to 1."""
        x = np.asarray(obs)
        if x.ndim == len(self.obs_shape):
            x = x[None]
        return torch.softmax(self.policy(self._obs(x)), dim=1).cpu().numpy()

    def act(self, obs: np.ndarray, rng: np.random.Generator | None = None, step: int | None = None) -> np.ndarray:
        """Greedy = argmax π (``step=None``), else a sample of π (drawn with ``rng``)."""
        p = self.probs(obs)
        return p.argmax(axis=1).astype(np.int64) if step is None else sample_categorical(p, rng)

    @staticmethod
    def behaviour_action(out: torch.Tensor, rng: np.random.Generator, config: dict) -> np.ndarray:
        """The behaviour policy of training, from the greedy network's output ``out`` (B, A) = the actor's
        logits: a sample of π = softmax(logits)."""
        return sample_categorical(torch.softmax(out.float(), dim=1).cpu().numpy(), rng)

    def exploration(self, step: int) -> float:
        """The temperature α in the env's reward units (logged as 'epsilon')."""
        return float(self.log_alpha.detach().exp()) / self.reward_scale

    def observe(self, obs: np.ndarray) -> None:
        """Nothing to track: pixels are scaled by 1/255 inside the encoder."""

    # -- learning -------------------------------------------------------------------------
    def update(self, replay, rng: np.random.Generator) -> dict | None:
        """One update opportunity: every ``train_every``-th a gradient step (critic; actor, α and targets on their
        own frequencies; the representation loss)."""
        self.updates += 1
        if self.updates % self.train_every:
            return None
        return self.learn(replay.sample(self.batch_size, rng), rng)

    def views(self, batch: dict, rng: np.random.Generator) -> tuple[torch.Tensor, torch.Tensor]:
        """The encoder inputs of obs and next obs (uint8 tensors; curl: random crops)."""
        return self._obs(batch["state"]), self._obs(batch["next_state"])

    def learn(self, batch: dict, rng: np.random.Generator) -> dict:
        """One gradient step on a replay batch; returns its losses ('td_loss' = the critic's).

        Each view is scaled to float once (:func:`pixels_in`) for all its encoder passes, and the online encoder's
        latent of ``obs`` after the critic's step is computed once: the actor (detached) and the representation loss
        (with its gradient) both read it, as nothing between them changes the online encoder."""
        sac, step = self.sac, self.gradient_steps
        obs, nxt = self.views(batch, rng)
        obs_f, nxt_f = pixels_in(obs), pixels_in(nxt)
        r = torch.as_tensor(batch["reward"], device=self.device, dtype=torch.float32)
        done = torch.as_tensor(batch["terminated"], device=self.device, dtype=torch.float32)
        with torch.no_grad():  # soft value of s' under π, from the target critic
            y = r + self.gamma * (1.0 - done) * self.soft_value(nxt_f)
        q1a, q2a = self.critic_values(obs_f, batch["action"])
        loss = F.mse_loss if sac.critic_loss == "mse" else F.smooth_l1_loss
        critic_loss = loss(q1a, y) + loss(q2a, y)
        self.critic_opt.zero_grad(set_to_none=True)
        critic_loss.backward()
        self.critic_opt.step()
        out = {"td_loss": float(critic_loss.detach()), "q_mean": float(q1a.detach().mean())}
        aux = self.aux_due(step)
        actor_due = step % sac.actor_update_freq == 0
        z = None
        if aux or actor_due:
            with torch.set_grad_enabled(aux):
                z = self.encoder.embed(obs_f)
        if actor_due:
            out.update(self.actor_step(z.detach()))
        if step % sac.target_update_freq == 0:
            soft_update(self.critic, self.critic_target, sac.critic_tau)
            soft_update(self.encoder, self.encoder_target, sac.encoder_tau)
        if aux:
            out.update(self.aux_step(batch, obs, z, rng))
        self.gradient_steps += 1
        return out

    def twin_target(self, q1t: torch.Tensor, q2t: torch.Tensor) -> torch.Tensor:
        """The target critics' value from their two heads, as ``target_q`` says (min or mean)."""
        return torch.min(q1t, q2t) if self.sac.target_q == "min" else 0.5 * (q1t + q2t)

    def soft_value(self, nxt_f: torch.Tensor) -> torch.Tensor:
        """V(s') (B,) of scaled next frames: the expectation under π of the target critics' value − α log π."""
        logp2 = torch.log_softmax(self.actor(self.encoder.embed(nxt_f)), dim=1)
        qt = self.twin_target(*self.critic_target(self.encoder_target.embed(nxt_f)))
        return (logp2.exp() * (qt - self.alpha.detach() * logp2)).sum(1)

    def critic_values(self, obs_f: torch.Tensor, action) -> tuple[torch.Tensor, torch.Tensor]:
        """Both critics' Q(s, a) (B,) of scaled frames at the replay's actions, with their gradient."""
        a = torch.as_tensor(action, device=self.device).long()[:, None]
        q1, q2 = self.critic(self.encoder.embed(obs_f))
        return q1.gather(1, a).squeeze(1), q2.gather(1, a).squeeze(1)

    def actor_step(self, z: torch.Tensor) -> dict:
        """The actor's and α's step on the (detached) latent ``z`` of the batch; Q is a fixed target here."""
        with torch.no_grad():
            q = torch.min(*self.critic(z))
        logp = torch.log_softmax(self.actor(z), dim=1)
        p = logp.exp()
        actor_loss = (p * (self.alpha.detach() * logp - q)).sum(1).mean()
        self.actor_opt.zero_grad(set_to_none=True)
        actor_loss.backward()
        self.actor_opt.step()
        entropy = -(p.detach() * logp.detach()).sum(1)
        alpha_loss = (self.alpha * (entropy - self.target_entropy)).mean()
        self.alpha_opt.zero_grad(set_to_none=True)
        alpha_loss.backward()
        self.alpha_opt.step()
        return {"actor_loss": float(actor_loss.detach()), "entropy": float(entropy.mean()),
                "alpha": float(self.alpha.detach()) / self.reward_scale}

    def aux_due(self, step: int) -> bool:
        """Whether gradient step ``step`` takes the representation loss's step (never in plain SAC)."""
        return False

    def aux_step(self, batch: dict, obs: torch.Tensor, z: torch.Tensor, rng: np.random.Generator) -> dict:
        """The representation loss's gradient step on the batch's view ``obs`` (uint8) and its online latent ``z``
        (with its gradient); called when :meth:`aux_due` (never in plain SAC)."""
        return {}

    # -- saving ---------------------------------------------------------------------------
    def state_dict(self) -> dict:
        return {"policy": self.policy.state_dict(), "critic": self.critic.state_dict(),
                "encoder_target": self.encoder_target.state_dict(), "critic_target": self.critic_target.state_dict(),
                "aux": {k: m.state_dict() for k, m in self.aux.items()}, "log_alpha": self.log_alpha.detach().clone(),
                "critic_opt": self.critic_opt.state_dict(), "actor_opt": self.actor_opt.state_dict(),
                "alpha_opt": self.alpha_opt.state_dict(),
                "aux_opt": {k: o.state_dict() for k, o in (self.aux_opt or {}).items()},
                "updates": self.updates, "gradient_steps": self.gradient_steps}

    def load_state_dict(self, state: dict) -> None:
        self.policy.load_state_dict(state["policy"])  # encoder + actor head
        self.critic.load_state_dict(state["critic"])
        self.encoder_target.load_state_dict(state["encoder_target"])
        self.critic_target.load_state_dict(state["critic_target"])
        for k, m in self.aux.items():
            m.load_state_dict(state["aux"][k])
        with torch.no_grad():
            self.log_alpha.copy_(torch.as_tensor(state["log_alpha"]))
        self.critic_opt.load_state_dict(state["critic_opt"])
        self.actor_opt.load_state_dict(state["actor_opt"])
        self.alpha_opt.load_state_dict(state["alpha_opt"])
        for k, o in (self.aux_opt or {}).items():
            o.load_state_dict(state["aux_opt"][k])
        self.updates = int(state.get("updates", 0))
        self.gradient_steps = int(state.get("gradient_steps", 0))

    def export(self) -> dict:
        """policy.pt payload: ``q`` = the greedy network's weights (encoder + actor head; argmax of its logits is
        the greedy action), the input shape and the agent's config (``sac``) that sizes it."""
        return {"q": self.policy.state_dict(), "obs_shape": list(self.obs_shape), "sac": to_dict(self.sac),
                "hidden": list(self.sac.hidden)}

    @classmethod
    def greedy_network(cls, payload: dict, state_dim: int, n_actions: int) -> nn.Module:
        """The greedy network of an exported agent (uint8 BEV -> actor logits), for evaluation."""
        sac = from_dict(cls.config_class, cls.config_class.section(payload["sac"] or {}))
        obs_shape = tuple(payload["obs_shape"])
        enc = SACEncoder(cls.encoder_input_shape(obs_shape, sac), sac.cnn, cls.tanh)
        pol = cls.make_policy(enc, mlp(enc.features, sac.hidden, n_actions), sac)
        pol.load_state_dict(payload["q"])
        return pol
