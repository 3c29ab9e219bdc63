"""The cost of one gradient step of each pixel agent against a plain Nature-DQN CNN update, in one run.

Every agent takes its real ``learn`` on the same replay-shaped batch of uint8 BEV frames (the env's default
BEV: 11 x 64 x 64); the reference is the smallest update a pixel agent can take: one forward and backward of
the Nature-DQN-shaped encoder (training/agents/pixel_dqn.py ``PixelQNetwork``) on the batch, one target
forward on the next frames, Huber loss, Adam. The agents are timed in interleaved rounds (round r times every
agent once), so load drifts hit them alike; medians in milliseconds and each agent's ratio to the reference.
"""
from __future__ import annotations

import copy
import statistics
import time

import numpy as np

AGENTS = ("dqn_cnn_e2e", "sac_ae", "curl", "sac_ae_continuous", "curl_continuous")
"""The pixel methods of the registry timed here (training/methods.py); the continuous ones learn from float
actions (control 'accel', one command)."""


def _batch(shape, batch_size: int, n_actions: int, rng: np.random.Generator, continuous: bool = False) -> dict:
    """A replay-shaped batch of random uint8 frames; int actions, or float commands (B, 1) in [-1, 1]."""
    action = (rng.uniform(-1, 1, (batch_size, 1)).astype(np.float32) if continuous
              else rng.integers(0, n_actions, batch_size).astype(np.int64))
    return {"state": rng.integers(0, 256, (batch_size, *shape), dtype=np.uint8),
            "next_state": rng.integers(0, 256, (batch_size, *shape), dtype=np.uint8),
            "action": action,
            "reward": rng.normal(0, 0.01, batch_size).astype(np.float32),
            "terminated": rng.random(batch_size) < 0.01}


class NatureDQNUpdate:
    """The reference update: Nature-DQN CNN + Q head, TD (Huber) loss, a target forward, one Adam step."""

    def __init__(self, shape, n_actions: int):
        import torch

        from training.agents.pixel_dqn import PixelQNetwork

        self.q = PixelQNetwork(shape, n_actions)
        self.target = copy.deepcopy(self.q).requires_grad_(False)
        self.opt = torch.optim.Adam(self.q.parameters(), lr=1e-4)

    def learn(self, batch: dict) -> None:
        import torch
        import torch.nn.functional as F

        s, s2 = torch.as_tensor(batch["state"]), torch.as_tensor(batch["next_state"])
        a, r = torch.as_tensor(batch["action"]), torch.as_tensor(batch["reward"])
        with torch.no_grad():
            y = r + 0.97 * self.target(s2).max(dim=1).values
        loss = F.smooth_l1_loss(self.q(s).gather(1, a[:, None]).squeeze(1), y)
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        self.opt.step()


def _agent(method: str, shape, n_actions: int, batch_size: int):
    from training import methods
    from training.agents.base import LoopSettings

    m = methods.get(method)
    cfg = m.agent.config_class()
    run = LoopSettings(gamma=0.97, batch_size=batch_size, reward_scale=0.01)
    return m.agent.from_config(shape, 1 if m.continuous else n_actions, cfg, run, "cpu")


def measure(batch_sizes=(32, 64), rounds: int = 7, threads: int = 1, shape=(11, 64, 64), n_actions: int = 3) -> dict:
    """Median ms per gradient step of each agent and of the reference, per batch size; ratios to the reference."""
    import torch

    old = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        out = {}
        for b in batch_sizes:
            rng = np.random.default_rng(0)
            batches = {False: _batch(shape, b, n_actions, rng), True: _batch(shape, b, n_actions, rng, True)}
            learners = {"nature_dqn": NatureDQNUpdate(shape, n_actions)}
            learners.update({m: _agent(m, shape, n_actions, b) for m in AGENTS})
            batch = {k: batches[_continuous(k)] for k in learners}
            for name, ag in learners.items():  # warm-up: first calls allocate and pick kernels
                _learn(name, ag, batch[name], rng)
            times = {k: [] for k in learners}
            for _ in range(rounds):
                for name, ag in learners.items():
                    t = time.perf_counter()
                    _learn(name, ag, batch[name], rng)
                    times[name].append(time.perf_counter() - t)
            ms = {k: 1000 * statistics.median(v) for k, v in times.items()}
            out[f"batch{b}"] = {"ms": {k: round(v, 2) for k, v in ms.items()},
                                "over_nature_dqn": {k: round(v / ms["nature_dqn"], 2) for k, v in ms.items() if k != "nature_dqn"}}
        out["note"] = (f"median of {rounds} interleaved rounds, {threads} torch thread(s), uint8 input {tuple(shape)}, "
                       f"{n_actions} actions, each agent's default config; a SAC step = critic + (every 2nd) actor/alpha "
                       "and target update + the auto-encoder (sac_ae) or contrastive (curl) step, so its median is "
                       "over steps with and without the actor update; nature_dqn = one Nature-DQN CNN TD step")
        return out
    finally:
        torch.set_num_threads(old)


def _continuous(name: str) -> bool:
    if name == "nature_dqn":
        return False
    from training import methods

    return methods.get(name).continuous


def _learn(name: str, agent, batch: dict, rng) -> None:
    """One gradient step: the SAC agents draw their crops and noise from ``rng``, the DQNs take the batch only."""
    if name in ("nature_dqn", "dqn_cnn_e2e"):
        agent.learn(batch)
    else:
        agent.learn(batch, rng)
