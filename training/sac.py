"""``sac_ae`` and ``curl``: discrete soft actor-critic on BEV pixels with an auxiliary representation loss.

The two state-of-the-art pixel baselines, on the env's own discrete actions (the same action
set, replay, loop and evaluation as every DQN method):

* ``sac_ae`` — SAC-AE (Yarats et al. 2019, "Improving sample efficiency in model-free
  reinforcement learning from images"): a deterministic auto-encoder regularised as an RAE
  (latent L2 penalty λ_z = 1e-6, decoder weight decay λ_θ = 1e-7) reconstructs the
  (5-bit, centred) observation from the encoder's latent; the reconstruction loss and the
  critic's loss train the encoder.
* ``curl`` — CURL (Laskin et al. 2020, "Contrastive unsupervised representations for
  reinforcement learning"): random crops of each frame; a bilinear InfoNCE loss (learned W)
  between the query (online encoder, crop 1) and the key (momentum encoder = the critic's
  target encoder, an EMA, crop 2) trains the encoder beside the critic's loss. Stored at
  64×64, cropped to 56×56 (``sac.curl.crop``; CURL: 100 -> 84); acting uses the centre crop.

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
this env: the conv layers are pixel_dqn's Nature-DQN-shaped ones (``sac.cnn``: 8×8/4, 4×4/2,
3×3/1, not four 3×3 layers of 32 filters), MLP heads 256-256 (SAC-AE: 1024), one frame (no
frame stack: the BEV's channels already carry the route and the predicted motion), the whole
encoder (not only its conv layers) shared by actor and critic, and CURL's encoder stepped once
per contrastive update (its reference code steps it twice, through two optimisers).

**α is in the env's reward units** (per decision, before ``reward_scale``): the agent learns on
rewards × ``reward_scale`` (DQNConfig, 0.01 by default), so its internal temperature is
α · ``reward_scale`` — the same policies as SAC on unscaled rewards with temperature α. The papers'
α₀ = 0.1 is for DeepMind-Control rewards of 0..1 per env step (up to about 8 per agent step with action
repeat); this env pays about -0.5..+5 per decision (time term, speed term at 10 m/s), so 0.1 has the
same weight here. Applied to the scaled rewards unchanged (the first published CPU agents), α₀ = 0.1
outweighed the scaled reward (-0.005..+0.05 per decision) and could not come down: Adam moves log α by
about ``alpha_lr`` per update, about 0.56 over a 45 k-decision run with one actor update per 8
decisions, so α ended at 0.060 in both runs, π stayed uniform (entropy 1.098 = log 3 on dataset frames),
and the agents never once reached the goal in training (0 of 238 / 231 episodes on the roundabout).

Run-level settings come from :class:`training.dqn.DQNConfig` (gamma, batch_size, train_every,
learning_starts, reward_scale, buffer_size); the DQN-only ones (lr, hidden, double_dqn,
target_update, eps_*) are not used. ``exploration()`` is the current α in reward units (logged in
the 'epsilon' column).
"""
from __future__ import annotations

import copy
import math
from dataclasses import dataclass, field

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from .agents import mlp, sample_categorical
from .pixel_dqn import CNNConfig, conv_layers, conv_sizes, pixels_in


@dataclass
class SACAEConfig:
    """The auto-encoder of ``sac_ae`` (SAC-AE's values)."""

    encoder_lr: float = 1e-3
    """Adam learning rate of the encoder under the reconstruction loss (its own optimiser, as in SAC-AE)."""
    decoder_lr: float = 1e-3
    """Adam learning rate of the decoder."""
    latent_lambda: float = 1e-6
    """λ_z: weight of the latent L2 penalty 0.5·‖z‖² (RAE regulariser)."""
    decoder_weight_lambda: float = 1e-7
    """λ_θ: L2 weight decay of the decoder (Adam weight_decay)."""
    bits: int = 5
    """The reconstruction target is the observation quantised to this many bits, scaled to [-0.5, 0.5)
    with uniform dequantisation noise (SAC-AE's preprocess_obs)."""
    update_freq: int = 1
    """Gradient steps between auto-encoder updates."""

    def validate(self, where=""):
        from sumo_bev.config import checker

        need = checker(where)
        need(self.encoder_lr > 0 and self.decoder_lr > 0, "encoder_lr/decoder_lr", "must be > 0")
        need(self.latent_lambda >= 0 and self.decoder_weight_lambda >= 0, "latent_lambda/decoder_weight_lambda",
             "must be >= 0")
        need(1 <= self.bits <= 8 and self.update_freq >= 1, "bits/update_freq", "bits in 1..8, update_freq >= 1")


@dataclass
class CURLConfig:
    """The contrastive part of ``curl`` (CURL's values, crop sized for the 64x64 BEV)."""

    crop: int = 56
    """Side of the random crops (training) and the centre crop (acting) taken from the (padded) frame.
    CURL renders 100 and crops 84; the BEV is stored at 64 and cropped to 56 (a ±4 px shift)."""
    pad: int = 0
    """Replicate-pad the frame by this many pixels before cropping (0 = CURL's crop; pad 4 with crop 64 =
    DrQ's shift, which keeps the whole view when acting)."""
    encoder_lr: float = 1e-3
    """Adam learning rate of the encoder and W under the contrastive loss."""
    update_freq: int = 1
    """Gradient steps between contrastive updates."""

    def validate(self, where=""):
        from sumo_bev.config import checker

        need = checker(where)
        need(self.crop >= 8 and self.pad >= 0, "crop/pad", "crop >= 8 pixels, pad >= 0")
        need(self.encoder_lr > 0 and self.update_freq >= 1, "encoder_lr/update_freq", "lr > 0, update_freq >= 1")


@dataclass
class SACConfig:
    """Discrete SAC core of ``sac_ae`` and ``curl`` (training/sac.py); ``ae`` and ``curl`` hold each variant's part."""

    cnn: CNNConfig = field(default_factory=lambda: CNNConfig(features=50))
    """Encoder: pixel_dqn's conv layers, then linear -> ``features`` (SAC-AE/CURL: 50) -> LayerNorm (-> tanh in sac_ae)."""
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
    target_entropy_ratio: float = 0.5
    """Target entropy = ratio · log(n_actions) (Christodoulou: 0.98, too close to uniform for 3 actions; see the
    module docstring)."""
    critic_tau: float = 0.01
    """Polyak rate of the target critic heads."""
    encoder_tau: float = 0.05
    """Polyak rate of the target (CURL: momentum) encoder."""
    actor_update_freq: int = 2
    """Gradient steps between actor and α updates."""
    target_update_freq: int = 2
    """Gradient steps between target updates."""
    ae: SACAEConfig = field(default_factory=SACAEConfig)
    """sac_ae's auto-encoder."""
    curl: CURLConfig = field(default_factory=CURLConfig)
    """curl's crops and contrastive loss."""

    def validate(self, where=""):
        from sumo_bev.config import checker

        need = checker(where)
        need(all(v > 0 for v in (self.actor_lr, self.critic_lr, self.alpha_lr, self.init_alpha)),
             "actor_lr/critic_lr/alpha_lr/init_alpha", "must be > 0")
        need(0 <= self.alpha_beta < 1, "alpha_beta", "must be in [0, 1)")
        need(0 < self.target_entropy_ratio < 1, "target_entropy_ratio", "must be in (0, 1)")
        need(0 < self.critic_tau <= 1 and 0 < self.encoder_tau <= 1, "critic_tau/encoder_tau", "must be in (0, 1]")
        need(self.actor_update_freq >= 1 and self.target_update_freq >= 1, "actor_update_freq/target_update_freq",
             "must be >= 1")
        need(len(self.hidden) >= 1 and all(h >= 1 for h in self.hidden), "hidden", "needs layers of width >= 1")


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
        z = self.ln(self.fc(self.conv(pixels_in(x))))
        return torch.tanh(z) if self.tanh else z


class SACDecoder(nn.Module):
    """sac_ae's decoder, the encoder mirrored: linear -> the last conv map, transposed convs back to (C, H, W)."""

    def __init__(self, obs_shape, cnn: CNNConfig):
        super().__init__()
        sizes = conv_sizes(obs_shape, cnn)
        self.top = (cnn.channels[-1], *sizes[-1])
        self.fc = nn.Linear(cnn.features, int(np.prod(self.top)))
        outs = [obs_shape[0]] + list(cnn.channels[:-1])
        layers = []
        for i in reversed(range(len(cnn.channels))):
            (h_out, w_out), (h_in, w_in) = sizes[i], sizes[i + 1]
            k, s = cnn.kernels[i], cnn.strides[i]
            pad = (h_out - ((h_in - 1) * s + k), w_out - ((w_in - 1) * s + k))  # < s: restores the floor of the conv
            layers.append(nn.ConvTranspose2d(cnn.channels[i], outs[i], k, s, output_padding=pad))
            if i > 0:
                layers.append(nn.ReLU())
        self.deconv = nn.Sequential(*layers)

    def forward(self, z):
        return self.deconv(F.relu(self.fc(z)).view(-1, *self.top))


class TwinQ(nn.Module):
    """Two critic heads: latent -> Q(s, ·) for every action, each."""

    def __init__(self, features: int, hidden, n_actions: int):
        super().__init__()
        self.q1 = mlp(features, hidden, n_actions)
        self.q2 = mlp(features, hidden, n_actions)

    def forward(self, z):
        return self.q1(z), self.q2(z)


def crop_at(x: torch.Tensor, size: int, pad: int, oy: np.ndarray | None = None, ox: np.ndarray | None = None):
    """(B, C, H, W) -> (B, C, size, size): replicate-pad by ``pad``, then crop at per-sample offsets (oy, ox);
    None = the centre crop. Values and dtype are kept (uint8 in, uint8 out)."""
    if pad:
        x = F.pad(x.float(), (pad, pad, pad, pad), mode="replicate").to(x.dtype)
    b, _, h, w = x.shape
    if size > h or size > w:
        raise ValueError(f"crop {size} is larger than the (padded) frame {h}x{w}")
    if oy is None:
        y0, x0 = (h - size) // 2, (w - size) // 2
        return x[:, :, y0:y0 + size, x0:x0 + size]
    r = torch.arange(size, device=x.device)
    rows = torch.as_tensor(oy, device=x.device)[:, None] + r
    cols = torch.as_tensor(ox, device=x.device)[:, None] + r
    bi = torch.arange(b, device=x.device)[:, None, None]
    return x[bi, :, rows[:, :, None], cols[:, None, :]].permute(0, 3, 1, 2)  # (B, s, s, C) -> (B, C, s, s)


def random_crop(x: torch.Tensor, size: int, pad: int, rng: np.random.Generator) -> torch.Tensor:
    """An independent random crop per sample (offsets from ``rng``)."""
    h, w = x.shape[-2] + 2 * pad, x.shape[-1] + 2 * pad
    return crop_at(x, size, pad, rng.integers(0, h - size + 1, len(x)), rng.integers(0, w - size + 1, len(x)))


class SACPolicy(nn.Module):
    """The greedy network evaluation loads: uint8 BEV -> (centre crop, curl) -> encoder -> actor logits.
    argmax of the logits = argmax of π = the greedy action."""

    def __init__(self, encoder: SACEncoder, actor: nn.Module, crop: int | None = None, pad: int = 0):
        super().__init__()
        self.encoder, self.actor = encoder, actor
        self.crop, self.pad = crop, pad

    def view(self, x):
        return x if self.crop is None else crop_at(x, self.crop, self.pad)

    def forward(self, x):
        return self.actor(self.encoder(self.view(x)))


# --------------------------------------------------------------------------------------
# agents
# --------------------------------------------------------------------------------------


def soft_update(net: nn.Module, target: nn.Module, tau: float) -> None:
    with torch.no_grad():
        for p, tp in zip(net.parameters(), target.parameters()):
            tp.lerp_(p, tau)


class SACAgent:
    """Discrete SAC on BEV pixels (module docstring); :class:`SACAEAgent` and :class:`CURLAgent` add their
    representation loss (``aux_step``) and, for CURL, the crops (``views``). Fits :class:`training.agents.Agent`."""

    tanh = True
    """tanh on the encoder's output (SAC-AE: yes; CURL: no)."""

    def __init__(self, obs_shape, n_actions: int, sac: SACConfig | None = None, gamma: float = 0.99,
                 batch_size: int = 64, train_every: int = 1, reward_scale: float = 1.0,
                 device: str | torch.device = "cpu"):
        """``reward_scale``: the factor the replay's rewards carry (DQNConfig.reward_scale); α is in the
        unscaled units, so the agent's temperature is α × reward_scale."""
        self.device = torch.device(device)
        self.reward_scale = float(reward_scale)
        self.obs_shape = tuple(int(d) for d in obs_shape)
        self.n_actions, self.gamma = int(n_actions), float(gamma)
        self.batch_size, self.train_every = int(batch_size), int(train_every)
        self.sac = sac = sac or SACConfig()
        self.input_shape = self.encoder_input_shape(self.obs_shape, sac)
        self.encoder = SACEncoder(self.input_shape, sac.cnn, self.tanh).to(self.device)
        f = self.encoder.features
        self.actor = mlp(f, sac.hidden, self.n_actions).to(self.device)
        self.critic = TwinQ(f, sac.hidden, self.n_actions).to(self.device)
        self.encoder_target = copy.deepcopy(self.encoder).requires_grad_(False)
        self.critic_target = copy.deepcopy(self.critic).requires_grad_(False)
        self.policy = self.make_policy(self.encoder, self.actor, sac)
        self.log_alpha = torch.tensor(math.log(sac.init_alpha * self.reward_scale), device=self.device,
                                      requires_grad=True)  # of the agent's α (scaled reward units)
        self.target_entropy = sac.target_entropy_ratio * math.log(self.n_actions)
        self.critic_opt = torch.optim.Adam([*self.encoder.parameters(), *self.critic.parameters()], lr=sac.critic_lr)
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=sac.actor_lr)
        self.alpha_opt = torch.optim.Adam([self.log_alpha], lr=sac.alpha_lr, betas=(sac.alpha_beta, 0.999))
        self.build_aux()
        self.updates = 0
        """Update opportunities so far (calls of ``update``)."""
        self.gradient_steps = 0

    # -- construction, per variant ------------------------------------------------------
    @staticmethod
    def encoder_input_shape(obs_shape, sac: SACConfig):
        return tuple(obs_shape)

    @staticmethod
    def make_policy(encoder, actor, sac: SACConfig) -> SACPolicy:
        return SACPolicy(encoder, actor)

    def build_aux(self) -> None:
        """The representation loss's modules and optimiser (none in plain SAC)."""
        self.aux: dict[str, nn.Module] = {}
        self.aux_opt = None

    @classmethod
    def from_config(cls, obs_shape, n_actions: int, cfg, device) -> "SACAgent":
        """The agent of a run of ``cfg`` (a DQNConfig: its ``sac`` section and run-level gamma, batch, schedule)."""
        return cls(obs_shape, n_actions, cfg.sac, gamma=cfg.gamma, batch_size=cfg.batch_size,
                   train_every=cfg.train_every, reward_scale=cfg.reward_scale, device=device)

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
        """One gradient step on a replay batch; returns its losses ('td_loss' = the critic's)."""
        dev, sac, step = self.device, self.sac, self.gradient_steps
        obs, nxt = self.views(batch, rng)
        a = torch.as_tensor(batch["action"], device=dev).long()
        r = torch.as_tensor(batch["reward"], device=dev, dtype=torch.float32)
        done = torch.as_tensor(batch["terminated"], device=dev, dtype=torch.float32)
        alpha = self.alpha.detach()
        with torch.no_grad():  # soft value of s' under π, from the target critic
            logp2 = torch.log_softmax(self.actor(self.encoder(nxt)), dim=1)
            q1t, q2t = self.critic_target(self.encoder_target(nxt))
            v2 = (logp2.exp() * (torch.min(q1t, q2t) - alpha * logp2)).sum(1)
            y = r + self.gamma * (1.0 - done) * v2
        q1, q2 = self.critic(self.encoder(obs))
        q1a, q2a = q1.gather(1, a[:, None]).squeeze(1), q2.gather(1, a[:, None]).squeeze(1)
        critic_loss = F.mse_loss(q1a, y) + F.mse_loss(q2a, y)
        self.critic_opt.zero_grad(set_to_none=True)
        critic_loss.backward()
        self.critic_opt.step()
        out = {"td_loss": float(critic_loss.detach()), "q_mean": float(q1a.detach().mean())}
        if step % sac.actor_update_freq == 0:
            out.update(self.actor_step(obs))
        if step % sac.target_update_freq == 0:
            soft_update(self.critic, self.critic_target, sac.critic_tau)
            soft_update(self.encoder, self.encoder_target, sac.encoder_tau)
        out.update(self.aux_step(batch, obs, rng, step))
        self.gradient_steps += 1
        return out

    def actor_step(self, obs: torch.Tensor) -> dict:
        with torch.no_grad():  # the actor sees the encoder's features detached; Q is a fixed target here
            z = self.encoder(obs)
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

    def aux_step(self, batch: dict, obs: torch.Tensor, rng: np.random.Generator, step: int) -> dict:
        """The representation loss's gradient step (none in plain SAC)."""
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
        the greedy action), the input shape and the ``sac`` section that sizes it."""
        from sumo_bev.config import to_dict

        return {"q": self.policy.state_dict(), "obs_shape": list(self.obs_shape), "sac": to_dict(self.sac),
                "hidden": list(self.sac.hidden)}

    @classmethod
    def greedy_network(cls, payload: dict, state_dim: int, n_actions: int) -> nn.Module:
        """The greedy network of an exported agent (uint8 BEV -> actor logits), for evaluation."""
        from sumo_bev.config import from_dict

        sac = from_dict(SACConfig, payload["sac"] or {})
        obs_shape = tuple(payload["obs_shape"])
        enc = SACEncoder(cls.encoder_input_shape(obs_shape, sac), sac.cnn, cls.tanh)
        pol = cls.make_policy(enc, mlp(enc.features, sac.hidden, n_actions), sac)
        pol.load_state_dict(payload["q"])
        return pol


class SACAEAgent(SACAgent):
    """``sac_ae``: discrete SAC + SAC-AE's regularised auto-encoder (reconstruction of the 5-bit observation)."""

    tanh = True

    def build_aux(self) -> None:
        ae = self.sac.ae
        self.decoder = SACDecoder(self.input_shape, self.sac.cnn).to(self.device)
        self.aux = {"decoder": self.decoder}
        self.aux_opt = {"encoder": torch.optim.Adam(self.encoder.parameters(), lr=ae.encoder_lr),
                        "decoder": torch.optim.Adam(self.decoder.parameters(), lr=ae.decoder_lr,
                                                    weight_decay=ae.decoder_weight_lambda)}

    def target(self, obs: torch.Tensor) -> torch.Tensor:
        """SAC-AE's reconstruction target: ``bits``-bit quantised, in [-0.5, 0.5), uniform dequantisation noise."""
        bins = 2 ** self.sac.ae.bits
        x = torch.floor(obs.float() / 2 ** (8 - self.sac.ae.bits)) / bins
        return x + torch.rand_like(x) / bins - 0.5

    def reconstruction_loss(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        z = self.encoder(obs)
        rec = F.mse_loss(self.decoder(z), self.target(obs))
        return rec, (0.5 * z.pow(2).sum(1)).mean()

    def aux_step(self, batch, obs, rng, step) -> dict:
        ae = self.sac.ae
        if step % ae.update_freq:
            return {}
        rec, latent = self.reconstruction_loss(obs)
        loss = rec + ae.latent_lambda * latent
        for o in self.aux_opt.values():
            o.zero_grad(set_to_none=True)
        loss.backward()
        for o in self.aux_opt.values():
            o.step()
        return {"rec_loss": float(rec.detach()), "latent_l2": float(latent.detach())}


class CURLAgent(SACAgent):
    """``curl``: discrete SAC on random crops + CURL's bilinear InfoNCE with a momentum (target) encoder."""

    tanh = False

    @staticmethod
    def encoder_input_shape(obs_shape, sac: SACConfig):
        c = sac.curl
        if c.crop > min(obs_shape[-2:]) + 2 * c.pad:
            raise ValueError(f"curl: crop {c.crop} is larger than the frame {tuple(obs_shape[-2:])} padded by {c.pad}")
        return (obs_shape[0], c.crop, c.crop)

    @staticmethod
    def make_policy(encoder, actor, sac: SACConfig) -> SACPolicy:
        return SACPolicy(encoder, actor, crop=sac.curl.crop, pad=sac.curl.pad)

    def build_aux(self) -> None:
        f = self.encoder.features
        self.curl_w = nn.Module()
        self.curl_w.W = nn.Parameter(torch.rand(f, f, device=self.device))  # CURL's initialisation
        self.aux = {"W": self.curl_w}
        self.aux_opt = {"cpc": torch.optim.Adam([*self.encoder.parameters(), self.curl_w.W], lr=self.sac.curl.encoder_lr)}

    def crop(self, x, rng) -> torch.Tensor:
        return random_crop(self._obs(x), self.sac.curl.crop, self.sac.curl.pad, rng)

    def views(self, batch, rng):
        return self.crop(batch["state"], rng), self.crop(batch["next_state"], rng)

    def contrastive_loss(self, anchor: torch.Tensor, positive: torch.Tensor) -> torch.Tensor:
        """InfoNCE with bilinear logits q^T W k: query = online encoder(anchor), key = momentum encoder(positive);
        the positives are the diagonal of the (B, B) logits."""
        q = self.encoder(anchor)
        with torch.no_grad():
            k = self.encoder_target(positive)
        logits = q @ (self.curl_w.W @ k.T)
        logits = logits - logits.max(dim=1, keepdim=True).values
        return F.cross_entropy(logits, torch.arange(len(logits), device=logits.device))

    def aux_step(self, batch, obs, rng, step) -> dict:
        if step % self.sac.curl.update_freq:
            return {}
        loss = self.contrastive_loss(obs, self.crop(batch["state"], rng))  # anchor = the critic's crop
        opt = self.aux_opt["cpc"]
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        return {"curl_loss": float(loss.detach())}
