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

    def act(self, states: np.ndarray, epsilon: float, rng: np.random.Generator) -> np.ndarray: ...

    def update(self, batch: dict) -> dict: ...

    def sync_target(self) -> None: ...

    def state_dict(self) -> dict: ...

    def load_state_dict(self, state: dict) -> None: ...


class QNetwork(nn.Module):
    """MLP state -> Q-values; the paper's 21-128-64-9."""

    def __init__(self, state_dim: int, n_actions: int, hidden=(128, 64)):
        super().__init__()
        layers, d = [], state_dim
        for h in hidden:
            layers += [nn.Linear(d, h), nn.ReLU()]
            d = h
        layers.append(nn.Linear(d, n_actions))
        self.net = nn.Sequential(*layers)

    def forward(self, x):
        return self.net(x)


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
        self.target.load_state_dict(self.q.state_dict())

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
