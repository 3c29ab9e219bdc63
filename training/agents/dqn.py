"""The paper's DQN agent (Mnih et al. 2015, Double DQN optional) on latent states, and its config.

:class:`DQNAgentConfig` is the ``agent:`` section of a DQN method's run (learning rate, Q-network
layers, Double DQN, target copies, the epsilon schedule); run-level settings (gamma, batch size,
update frequency, total steps) come from the loop as :class:`training.agents.base.LoopSettings`.
:class:`DQNAgent` also carries the pixel DQN (training/agents/pixel_dqn.py), which passes its own
network.
"""
from __future__ import annotations

import copy
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from sumo_bev.config import checker

from .base import AgentConfig, LoopSettings, epsilon_greedy, linear_epsilon, mlp


@dataclass
class DQNAgentConfig(AgentConfig):
    """Hyper-parameters of the DQN agent (defaults: the paper's agent, sized for this CPU)."""

    lr: float = 1e-4
    """Adam learning rate."""
    hidden: list[int] = field(default_factory=lambda: [128, 64])
    """Hidden layers of the Q-network (paper: 128, 64)."""
    double_dqn: bool = True
    """Double DQN targets (False = the paper's standard DQN)."""
    target_update: int = 1_000
    """tau: agent steps between target-network copies."""
    eps_start: float = 1.0
    """Epsilon at the start of training."""
    eps_end: float = 0.05
    """Epsilon after the decay (and the behaviour policy at the end of training)."""
    eps_fraction: float = 0.3
    """Share of total_steps over which epsilon decays linearly."""

    LEGACY_KEYS = ("lr", "hidden", "double_dqn", "target_update", "eps_start", "eps_end", "eps_fraction")

    def validate(self, where=""):
        need = checker(where)
        need(self.lr > 0, "lr", "must be > 0")
        need(0 <= self.eps_end <= self.eps_start <= 1 and 0 < self.eps_fraction <= 1, "eps_*",
             "need 0 <= eps_end <= eps_start <= 1")
        need(self.target_update >= 1, "target_update", "must be >= 1")


class QNetwork(nn.Module):
    """MLP state -> Q-values; the paper's 21-128-64-9, behind a per-feature input standardisation.

    The standardisation (``norm_mean``, ``norm_var``: buffers, saved with the weights) is
    identity until :meth:`observe` has seen states; the trainer feeds it every new state
    (running mean and variance). Without it the hazard h, whose spread across frames is
    ~0.005 against ~0.5 for the latent means, is invisible to the network.
    """

    NORM_KEYS = ("norm_mean", "norm_var", "norm_count")

    def __init__(self, state_dim: int, n_actions: int, hidden=(128, 64), clip: float = 10.0):
        super().__init__()
        self.net = mlp(state_dim, hidden, n_actions)
        self.clip = clip
        self.register_buffer("norm_mean", torch.zeros(state_dim))
        self.register_buffer("norm_var", torch.ones(state_dim))
        self.register_buffer("norm_count", torch.zeros((), dtype=torch.float64))

    def forward(self, x):
        z = (x - self.norm_mean) * torch.rsqrt(self.norm_var + 1e-8)
        return self.net(z.clamp(-self.clip, self.clip))

    @torch.no_grad()
    def observe(self, states: torch.Tensor):
        """Fold a batch of states (B, state_dim) into the running mean/variance (parallel Welford update)."""
        x = states.to(self.norm_mean.dtype)
        n_b = x.shape[0]
        if n_b == 0:
            return
        n_a = float(self.norm_count)
        mean_b, var_b = x.mean(0), x.var(0, unbiased=False)
        if n_a == 0:
            self.norm_mean.copy_(mean_b)
            self.norm_var.copy_(var_b if n_b > 1 else torch.ones_like(var_b))
        else:
            n = n_a + n_b
            delta = mean_b - self.norm_mean
            self.norm_mean.add_(delta * (n_b / n))
            m2 = self.norm_var * n_a + var_b * n_b + delta * delta * (n_a * n_b / n)
            self.norm_var.copy_(m2 / n)
        self.norm_count.add_(n_b)

    def load_state_dict(self, state_dict, strict: bool = True, assign: bool = False):
        """Policies saved before the standardisation existed load as identity standardisation."""
        sd = dict(state_dict)
        if not any(k in sd for k in self.NORM_KEYS):
            sd.update({k: v for k, v in self.state_dict().items() if k in self.NORM_KEYS})
            sd["norm_mean"] = torch.zeros_like(self.norm_mean)
            sd["norm_var"] = torch.ones_like(self.norm_var)
            sd["norm_count"] = torch.zeros_like(self.norm_count)
        return super().load_state_dict(sd, strict=strict, assign=assign)


class DQNAgent:
    """Standard DQN (Mnih et al. 2015) with a target network; ``double=True`` gives Double DQN.

    On latent states (the frozen-VAE methods) the Q-network is :class:`QNetwork`; a pixel
    method passes its own network as ``q`` (:class:`PixelDQNAgent`). The agent owns its
    schedule: ``update`` is called once per update opportunity; every ``train_every``-th takes
    a gradient step on ``batch_size`` transitions, every ``target_every``-th copies the
    online network into the target (a hard copy).
    """

    config_class = DQNAgentConfig
    """The ``agent:`` section of a run of this agent."""

    def __init__(self, state_dim: int, n_actions: int, hidden=(128, 64), lr: float = 1e-4, gamma: float = 0.99,
                 double: bool = False, grad_clip: float = 10.0, device: str | torch.device = "cpu",
                 batch_size: int = 64, train_every: int = 1, target_every: int = 1000,
                 epsilon: Callable[[int], float] | None = None, q: nn.Module | None = None):
        self.device = torch.device(device)
        self.n_actions, self.gamma, self.double, self.grad_clip = n_actions, gamma, double, grad_clip
        self.hidden = list(hidden)
        self.batch_size, self.train_every, self.target_every = batch_size, train_every, target_every
        self.epsilon = epsilon or (lambda step: 0.0)
        self.q = (q if q is not None else QNetwork(state_dim, n_actions, hidden)).to(self.device)
        self.target = copy.deepcopy(self.q).requires_grad_(False)
        self.opt = torch.optim.Adam(self.q.parameters(), lr=lr)
        self.updates = 0
        """Update opportunities so far (calls of ``update``)."""
        self.gradient_steps = 0

    @classmethod
    def from_config(cls, state_shape, n_actions: int, cfg: DQNAgentConfig, run: LoopSettings, device) -> "DQNAgent":
        """The agent of a run: its ``agent:`` section ``cfg`` and the loop's ``run`` settings, on states of
        ``state_shape``."""
        return cls(int(state_shape[0]), n_actions, cfg.hidden, **cls.schedule(cfg, run, device))

    @staticmethod
    def schedule(cfg: DQNAgentConfig, run: LoopSettings, device) -> dict:
        """Optimiser and schedule arguments: target copies every ``target_update`` agent steps = every
        ``target_update // num_envs`` update opportunities (one per vector step)."""
        return dict(lr=cfg.lr, gamma=run.gamma, double=cfg.double_dqn, device=device, batch_size=run.batch_size,
                    train_every=run.train_every, target_every=max(1, cfg.target_update // run.num_envs),
                    epsilon=linear_epsilon(cfg.eps_start, cfg.eps_end, cfg.eps_fraction, run.total_steps))

    @torch.no_grad()
    def greedy(self, states: np.ndarray) -> np.ndarray:
        q = self.q(torch.as_tensor(states, dtype=torch.float32, device=self.device))
        return q.argmax(dim=1).cpu().numpy()

    def observe(self, states: np.ndarray) -> None:
        """New states from the environments: update the Q-network's input standardisation."""
        self.q.observe(torch.as_tensor(np.asarray(states), dtype=torch.float32, device=self.device))

    def exploration(self, step: int) -> float:
        return float(self.epsilon(step))

    def act(self, states: np.ndarray, rng: np.random.Generator | None = None, step: int | None = None) -> np.ndarray:
        """Greedy actions (``step=None``) or epsilon-greedy with epsilon = ``exploration(step)``."""
        a = self.greedy(states)
        return a if step is None else epsilon_greedy(a, self.exploration(step), self.n_actions, rng)

    @staticmethod
    def behaviour_action(out: torch.Tensor, rng: np.random.Generator, config: dict) -> np.ndarray:
        """The behaviour policy at the end of training, from the greedy network's output ``out`` (B, A) = Q:
        epsilon-greedy with epsilon = the run's ``eps_end`` (``config``: the run's config, its ``agent`` section)."""
        a = out.argmax(dim=1).cpu().numpy().astype(np.int64)
        eps = (config.get("agent") or {}).get("eps_end", DQNAgentConfig.eps_end)
        return epsilon_greedy(a, float(eps), out.shape[1], rng)

    def update(self, replay, rng: np.random.Generator) -> dict | None:
        """One update opportunity: maybe a gradient step (every ``train_every``), maybe a target copy."""
        self.updates += 1
        out = None
        if self.updates % self.train_every == 0:
            out = self.learn(replay.sample(self.batch_size, rng))
        if self.updates % self.target_every == 0:
            self.sync_target()
        return out

    def learn(self, batch: dict) -> dict:
        """One gradient step of the TD loss on a replay batch; returns the TD loss and mean Q."""
        dev = self.device
        s = torch.as_tensor(batch["state"], device=dev)
        a = torch.as_tensor(batch["action"], device=dev)
        r = torch.as_tensor(batch["reward"], device=dev)
        s2 = torch.as_tensor(batch["next_state"], device=dev)
        done = torch.as_tensor(batch["terminated"], device=dev, dtype=torch.float32)
        disc = torch.as_tensor(batch["discount"], device=dev) if "discount" in batch else self.gamma  # n-step rows
        with torch.no_grad():
            if self.double:
                a2 = self.q(s2).argmax(dim=1, keepdim=True)
                q_next = self.target(s2).gather(1, a2).squeeze(1)
            else:
                q_next = self.target(s2).max(dim=1).values
            target = r + disc * (1.0 - done) * q_next
        q = self.q(s).gather(1, a[:, None]).squeeze(1)
        loss = F.smooth_l1_loss(q, target)
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        if self.grad_clip:
            nn.utils.clip_grad_norm_(self.q.parameters(), self.grad_clip)
        self.opt.step()
        self.gradient_steps += 1
        return {"td_loss": float(loss.detach()), "q_mean": float(q.detach().mean())}

    def sync_target(self) -> None:
        self.target.load_state_dict(self.q.state_dict())  # weights and input standardisation

    def state_dict(self) -> dict:
        return {"q": self.q.state_dict(), "target": self.target.state_dict(), "opt": self.opt.state_dict(),
                "updates": self.updates, "gradient_steps": self.gradient_steps}

    def load_state_dict(self, state: dict) -> None:
        self.q.load_state_dict(state["q"])
        self.target.load_state_dict(state["target"])
        self.opt.load_state_dict(state["opt"])
        self.updates = int(state.get("updates", 0))  # checkpoints before the agent kept it: the trainer passes it
        self.gradient_steps = int(state.get("gradient_steps", self.updates // self.train_every))

    def export(self) -> dict:
        return {"q": self.q.state_dict(), "hidden": list(self.hidden)}

    @staticmethod
    def greedy_network(payload: dict, state_dim: int, n_actions: int) -> nn.Module:
        """The Q-network of an exported agent (``export()`` + the representation's state size), for evaluation."""
        q = QNetwork(state_dim, n_actions, payload["hidden"])
        q.load_state_dict(payload["q"])
        return q
