"""What every agent of the trainer fits, what the loop tells it, and the small parts agents share.

The loop (training/loop.py) only talks to an :class:`Agent` (a checked Protocol): ``act``
(explore or greedy), ``observe``, ``update`` (the agent owns its gradient and target-update
schedule), ``state_dict``/``load_state_dict`` (the whole agent, encoder included) and
``export`` (what policy.pt holds, training/policy_file.py). An agent is built from its own
config dataclass (``config_class``: the ``agent:`` section of a run's config) and the
:class:`LoopSettings` the loop passes; it never reads the loop's config.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, ClassVar, Protocol, runtime_checkable

import numpy as np
import torch
from torch import nn


@dataclass(frozen=True)
class LoopSettings:
    """The run-level settings of the loop (training.loop.TrainConfig) that an agent needs."""

    gamma: float = 0.99
    """Discount per decision."""
    batch_size: int = 64
    """Transitions per gradient step."""
    train_every: int = 1
    """Update opportunities (vector steps) between gradient steps."""
    reward_scale: float = 1.0
    """The factor the replay's rewards carry."""
    total_steps: int = 100_000
    """Agent steps of the run (exploration schedules)."""
    num_envs: int = 1
    """Parallel environments: agent steps per update opportunity."""


class AgentConfig:
    """Base of the agents' config dataclasses: how a config written before the ``agent:`` section existed maps
    onto this one (the old flat trainer config held the agent settings beside the loop's)."""

    LEGACY_KEYS: ClassVar[tuple[str, ...]] = ()
    """Top-level keys of an old flat trainer config that belonged to this agent."""

    @classmethod
    def from_legacy(cls, flat: dict) -> dict:
        """This agent's mapping from the agent keys of an old flat trainer config (keys it does not take dropped:
        the old trainer ignored them for this agent)."""
        return {k: flat[k] for k in cls.LEGACY_KEYS if k in flat}


@runtime_checkable
class Agent(Protocol):
    """What the loop (training/loop.py) and the method registry (training/methods.py) need of an agent.

    Observations are what the method's representation gives: latent states (B, d) float32 for
    the frozen-VAE methods, uint8 BEV images (B, 11, H, W) for the pixel methods.
    """

    n_actions: int
    """Discrete actions the agent chooses among; 0 for a continuous-action agent (control 'accel', whose actions are
    float32 vectors of its ``action_dim``)."""

    def act(self, obs: np.ndarray, rng: np.random.Generator | None = None, step: int | None = None) -> np.ndarray:
        """Actions for a batch: int64 indices (B,), or float32 vectors (B, action_dim) in [-1, 1] for a
        continuous-action agent; ``step`` = agent steps so far: explore as the agent's schedule says at that
        step (needs ``rng``); ``step=None``: greedy."""

    def exploration(self, step: int) -> float:
        """The exploration level at ``step`` (DQN: epsilon), logged as 'epsilon'."""

    def observe(self, obs: np.ndarray) -> None:
        """New observations from the environments (running input statistics, if the agent keeps any)."""

    def update(self, replay, rng: np.random.Generator) -> dict | None:
        """One update opportunity (the loop calls it once per vector step after learning starts): the agent
        decides whether to sample ``replay`` and take a gradient step, and when to update its targets. Returns
        the losses of a gradient step, None when it took none."""

    def state_dict(self) -> dict:
        """Everything to resume: networks (encoder included), targets, optimisers, counters."""

    def load_state_dict(self, state: dict) -> None: ...

    def export(self) -> dict:
        """The weights and sizes evaluation needs to act greedily (written into policy.pt)."""

    @staticmethod
    def behaviour_action(out: torch.Tensor, rng: np.random.Generator, config: dict) -> np.ndarray:
        """Actions (as ``act`` gives them) of the training-time behaviour policy at the end of training, from the
        exported greedy network's output ``out`` (B, ·) and the run's config (evaluation's ``--act behaviour``)."""


def epsilon_greedy(actions: np.ndarray, epsilon: float, n_actions: int, rng: np.random.Generator) -> np.ndarray:
    """``actions`` (B,) with each replaced, with probability ``epsilon``, by a uniform random action (in place)."""
    explore = rng.random(len(actions)) < epsilon
    if explore.any():
        actions[explore] = rng.integers(0, n_actions, int(explore.sum()))
    return actions


def sample_categorical(p: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """One action per row of the probabilities ``p`` (B, A), drawn with ``rng`` (inverse CDF)."""
    u = rng.random(len(p))[:, None]
    return np.minimum((np.cumsum(p, axis=1) < u).sum(axis=1), p.shape[1] - 1).astype(np.int64)


def linear_epsilon(start: float, end: float, fraction: float, total_steps: int) -> Callable[[int], float]:
    """epsilon(step): linear from ``start`` to ``end`` over the first ``fraction`` of ``total_steps``, then ``end``."""
    def epsilon(step: int) -> float:
        frac = min(1.0, step / max(1.0, fraction * total_steps))
        return start + frac * (end - start)

    return epsilon


def mlp(d_in: int, hidden, d_out: int) -> nn.Sequential:
    """Linear-ReLU layers of sizes ``hidden``, then a linear output layer."""
    layers, d = [], d_in
    for h in hidden:
        layers += [nn.Linear(d, h), nn.ReLU()]
        d = h
    layers.append(nn.Linear(d, d_out))
    return nn.Sequential(*layers)
