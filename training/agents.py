"""Agents for the closed-loop trainer: an interface, the paper's DQN, and its replay buffer.

The trainer (training/dqn.py) only talks to an :class:`Agent`: ``act`` on a batch of
states, ``update`` from a replay batch, ``state_dict``/``load_state_dict``. Baselines that
learn their own encoder (end-to-end CNN, SAC-AE, CURL) plug in as other agents with their
own observation pipeline instead of forking the loop.
"""
from __future__ import annotations

import copy
from typing import Protocol

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn


class Agent(Protocol):
    n_actions: int

    def observe(self, states: np.ndarray) -> None: ...

    def act(self, states: np.ndarray, epsilon: float, rng: np.random.Generator) -> np.ndarray: ...

    def update(self, batch: dict) -> dict: ...

    def sync_target(self) -> None: ...

    def state_dict(self) -> dict: ...

    def load_state_dict(self, state: dict) -> None: ...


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
        layers, d = [], state_dim
        for h in hidden:
            layers += [nn.Linear(d, h), nn.ReLU()]
            d = h
        layers.append(nn.Linear(d, n_actions))
        self.net = nn.Sequential(*layers)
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
    """Standard DQN (Mnih et al. 2015) with a target network; ``double=True`` gives Double DQN."""

    def __init__(self, state_dim: int, n_actions: int, hidden=(128, 64), lr: float = 1e-4, gamma: float = 0.99,
                 double: bool = False, grad_clip: float = 10.0, device: str | torch.device = "cpu"):
        self.device = torch.device(device)
        self.n_actions, self.gamma, self.double, self.grad_clip = n_actions, gamma, double, grad_clip
        self.q = QNetwork(state_dim, n_actions, hidden).to(self.device)
        self.target = copy.deepcopy(self.q).requires_grad_(False)
        self.opt = torch.optim.Adam(self.q.parameters(), lr=lr)

    @torch.no_grad()
    def greedy(self, states: np.ndarray) -> np.ndarray:
        q = self.q(torch.as_tensor(states, dtype=torch.float32, device=self.device))
        return q.argmax(dim=1).cpu().numpy()

    def observe(self, states: np.ndarray) -> None:
        """New states from the environments: update the Q-network's input standardisation."""
        self.q.observe(torch.as_tensor(np.asarray(states), dtype=torch.float32, device=self.device))

    def act(self, states: np.ndarray, epsilon: float, rng: np.random.Generator) -> np.ndarray:
        """epsilon-greedy actions for a batch of states (B, state_dim)."""
        a = self.greedy(states)
        explore = rng.random(len(a)) < epsilon
        if explore.any():
            a[explore] = rng.integers(0, self.n_actions, int(explore.sum()))
        return a

    def update(self, batch: dict) -> dict:
        """One gradient step on a replay batch; returns the TD loss and mean Q."""
        dev = self.device
        s = torch.as_tensor(batch["state"], device=dev)
        a = torch.as_tensor(batch["action"], device=dev)
        r = torch.as_tensor(batch["reward"], device=dev)
        s2 = torch.as_tensor(batch["next_state"], device=dev)
        done = torch.as_tensor(batch["terminated"], device=dev, dtype=torch.float32)
        with torch.no_grad():
            if self.double:
                a2 = self.q(s2).argmax(dim=1, keepdim=True)
                q_next = self.target(s2).gather(1, a2).squeeze(1)
            else:
                q_next = self.target(s2).max(dim=1).values
            target = r + self.gamma * (1.0 - done) * q_next
        q = self.q(s).gather(1, a[:, None]).squeeze(1)
        loss = F.smooth_l1_loss(q, target)
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        if self.grad_clip:
            nn.utils.clip_grad_norm_(self.q.parameters(), self.grad_clip)
        self.opt.step()
        return {"td_loss": float(loss.detach()), "q_mean": float(q.detach().mean())}

    def sync_target(self) -> None:
        self.target.load_state_dict(self.q.state_dict())  # weights and input standardisation

    def state_dict(self) -> dict:
        return {"q": self.q.state_dict(), "target": self.target.state_dict(), "opt": self.opt.state_dict()}

    def load_state_dict(self, state: dict) -> None:
        self.q.load_state_dict(state["q"])
        self.target.load_state_dict(state["target"])
        self.opt.load_state_dict(state["opt"])


class ReplayBuffer:
    """Ring buffer of (state, action, reward, next_state, terminated); states are latent vectors, not images."""

    FIELDS = ("state", "action", "reward", "next_state", "terminated")

    def __init__(self, capacity: int, state_dim: int):
        self.capacity = int(capacity)
        self.data = {
            "state": np.zeros((capacity, state_dim), np.float32),
            "action": np.zeros(capacity, np.int64),
            "reward": np.zeros(capacity, np.float32),
            "next_state": np.zeros((capacity, state_dim), np.float32),
            "terminated": np.zeros(capacity, np.bool_),
        }
        self.pos = 0
        self.size = 0

    def add(self, state, action, reward, next_state, terminated):
        """Add a batch of transitions (first axis = transitions)."""
        n = len(action)
        idx = (self.pos + np.arange(n)) % self.capacity
        for k, v in zip(self.FIELDS, (state, action, reward, next_state, terminated)):
            self.data[k][idx] = v
        self.pos = int((self.pos + n) % self.capacity)
        self.size = int(min(self.size + n, self.capacity))

    def sample(self, batch_size: int, rng: np.random.Generator) -> dict:
        idx = rng.integers(0, self.size, batch_size)
        return {k: v[idx] for k, v in self.data.items()}

    def state_dict(self) -> dict:
        return {"pos": self.pos, "size": self.size, **{k: v[: self.size] for k, v in self.data.items()}}

    def load_state_dict(self, st: dict):
        n = int(st["size"])
        for k in self.FIELDS:
            self.data[k][:n] = st[k][:n]
        self.pos, self.size = int(st["pos"]), n
