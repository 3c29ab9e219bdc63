"""The paper's RL state: s = (mu_z, h) from a frozen multi-head VAE (§IV-C, §IV-D).

* ``hazard(route, pred)``: h = -scale * sum_i (route_i - pred_i)^2 / 2 over the pixels
  (paper eq. 9), with route = the BEV's route channel / 255 and pred = sigmoid of the
  prediction head's logits at z = mu, both in [0, 1]. ``scale`` defaults to 1 / (H*W), i.e.
  the per-pixel mean instead of the sum: the same signal, in [-0.5, 0], so it sits on the
  scale of the latent means as a DQN input. ``hazard_scale=1.0`` gives the paper's raw sum.
* :class:`FrozenRepresentation`: encoder (+ prediction head when the hazard is used) from a
  VAE checkpoint, eval mode, no gradients; maps uint8 BEV batches to float32 states.
* :class:`LatentObservation` (one env) and :class:`LatentVectorObservation` (vector env:
  all environments' observations are encoded in one batch) replace the BEV observation by
  the state, ``(latent_dim + 1,)`` with the hazard, ``(latent_dim,)`` without (baselines); the plan
  extent g and the BEV affordances (training/affordances.py) follow when they are on.
  The last BEV stays available as ``wrapper.last_bev`` for recording.
"""
from __future__ import annotations

import time
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

from sumo_bev import channels

ROUTE = channels.INDEX["route"]


def hazard(route, pred, scale: float | None = None):
    """h = -scale * sum_i (route_i - pred_i)^2 / 2 per image; route, pred in [0, 1], shape (..., H, W).

    Works on numpy arrays and torch tensors; scale None = 1 / (H*W).
    """
    if scale is None:
        scale = 1.0 / (route.shape[-1] * route.shape[-2])
    d = route - pred
    return -scale * 0.5 * (d * d).sum(axis=(-2, -1)) if isinstance(d, np.ndarray) else \
        -scale * 0.5 * (d * d).sum(dim=(-2, -1))


class _StateNet(torch.nn.Module):
    """Encoder mu + hazard h + plan extent g of a float BEV batch (B, 11, H, W) in [0, 1], channels-last, in one
    module, so that it runs as one traced and frozen TorchScript graph (:func:`_traced`)."""

    def __init__(self, encoder, pred_head, plan_head, hazard_scale):
        super().__init__()
        self.encoder, self.pred_head, self.plan_head = encoder, pred_head, plan_head
        self.hazard_scale = hazard_scale

    def forward(self, x):
        mu, _ = self.encoder(x)
        parts = [mu.float()]
        if self.pred_head is not None:
            pred = torch.sigmoid(self.pred_head(mu).float())[:, 0]
            parts.append(hazard(x[:, ROUTE], pred, self.hazard_scale)[:, None])
        if self.plan_head is not None:
            parts.append(plan_extent(torch.sigmoid(self.plan_head(mu).float())[:, 0])[:, None])
        return torch.cat(parts, dim=1)


def _traced(net: torch.nn.Module, example: torch.Tensor):
    """``net`` traced on ``example`` and frozen (TorchScript): the same numbers as eager, without Python's per-layer
    dispatch (1.3-1.7x less time per batch on one CPU thread at 64x64, ``make bench`` section ``agent``)."""
    with warnings.catch_warnings(), torch.no_grad():
        warnings.simplefilter("ignore")  # TracerWarning of the input-shape check, and TorchScript's deprecation note
        return torch.jit.freeze(torch.jit.trace(net.eval(), example, check_trace=False))


class FrozenRepresentation:
    """uint8 BEV (B, 11, H, W) -> float32 states (B, state_dim) with a frozen VAE: (mu[, h][, g][, affordances])."""

    def __init__(self, checkpoint, use_hazard: bool = True, device: str = "cpu", hazard_scale: float | None = None,
                 use_plan: bool = False, affordances=None):
        """affordances: a :class:`training.affordances.BEVAffordances` whose readings are appended to
        the state, or None."""
        from training.vae.checkpoint import load_vae
        from training.vae.model import for_inference

        path = Path(checkpoint)
        self.device = torch.device(device)
        model, cfg, ck = load_vae(path, self.device)
        heads = model.heads
        if use_hazard and "pred" not in heads:
            raise ValueError(f"{path}: the hazard needs a prediction head, but this VAE has heads {list(heads)}")
        if use_plan and "plan" not in heads:
            raise ValueError(f"{path}: the plan extent needs a planning head, but this VAE has heads {list(heads)}")
        c, h, w = ck["input_shape"]
        self.encoder = for_inference(model.encoder)   # BN folded, channels-last: same numbers, less time
        self.pred_head = for_inference(model.decoders["pred"]) if use_hazard else None
        self.use_hazard = use_hazard
        self.plan_head = for_inference(model.decoders["plan"]) if use_plan else None
        self.use_plan = use_plan
        self.affordances = affordances
        self.latent_dim = cfg.latent_dim
        self.input_shape = (c, h, w)
        self.hazard_scale = hazard_scale
        self.heads = heads
        self.checkpoint = str(path)
        self.model = model
        self.seconds = 0.0  # time spent encoding (for throughput accounting)
        self._net = _StateNet(self.encoder, self.pred_head, self.plan_head, hazard_scale)
        self._graph = None  # the traced _net, made at the first batch (:func:`_traced`)

    @property
    def state_dim(self) -> int:
        return self.latent_dim + int(self.use_hazard) + int(self.use_plan) + (self.affordances.dim if self.affordances else 0)

    @property
    def state_shape(self) -> tuple[int]:
        return (self.state_dim,)

    def describe(self) -> dict:
        return {"encoder": self.checkpoint, "heads": list(self.heads), "use_hazard": self.use_hazard,
                "use_plan": self.use_plan, "affordances": self.affordances.geometry if self.affordances else None,
                "state_dim": self.state_dim}

    def __call__(self, bev: np.ndarray) -> np.ndarray:
        t0 = time.perf_counter()
        try:
            return self.encode(bev)
        finally:
            self.seconds += time.perf_counter() - t0

    @torch.no_grad()
    def encode(self, bev: np.ndarray) -> np.ndarray:
        """States of a uint8 BEV batch (B, 11, H, W) or one BEV (11, H, W) -> (B, state_dim) float32."""
        x = torch.as_tensor(np.ascontiguousarray(bev))
        if x.dim() == 3:
            x = x.unsqueeze(0)
        if tuple(x.shape[1:]) != self.input_shape:
            raise ValueError(f"observation shape {tuple(x.shape[1:])} does not match the encoder's input {self.input_shape} "
                             f"({self.checkpoint})")
        x = x.to(self.device).float().mul_(1.0 / 255.0).contiguous(memory_format=torch.channels_last)
        if self._graph is None:
            self._graph = _traced(self._net, x)
        state = self._graph(x)
        if self.affordances is not None:
            state = torch.cat([state, self.affordances(x)], dim=1)
        return state.cpu().numpy()

    def encode_eager(self, bev: np.ndarray) -> np.ndarray:
        """:meth:`encode` without the traced graph (layer by layer, as PyTorch runs the modules): the reference the
        tests and the benchmark compare it with."""
        graph, self._graph = self._graph, _EagerGraph(self._net)
        try:
            return self.encode(bev)
        finally:
            self._graph = graph


class _EagerGraph:
    def __init__(self, net):
        self.net = net

    def __call__(self, x):
        return self.net(x)


def plan_extent(plan):
    """g = mean over the pixels of the planning head's mask probabilities, shape (..., H, W) -> (...), in [0, 1]."""
    return plan.mean(axis=(-2, -1)) if isinstance(plan, np.ndarray) else plan.mean(dim=(-2, -1))


def _box(dim: int) -> gym.spaces.Box:
    return gym.spaces.Box(-np.inf, np.inf, (dim,), np.float32)


class LatentObservation(gym.ObservationWrapper):
    """One env: BEV observation -> (mu_z[, h][, g]) float32."""

    def __init__(self, env: gym.Env, rep: FrozenRepresentation):
        super().__init__(env)
        self.rep = rep
        self.observation_space = _box(rep.state_dim)
        self.last_bev = None

    def observation(self, obs):
        self.last_bev = obs
        return self.rep(obs)[0]


class LatentVectorObservation(gym.vector.VectorObservationWrapper):
    """Vector env: every environment's BEV encoded in one batch -> (num_envs, state_dim) float32."""

    def __init__(self, env: gym.vector.VectorEnv, rep: FrozenRepresentation):
        super().__init__(env)
        self.rep = rep
        self.single_observation_space = _box(rep.state_dim)
        self.observation_space = gym.vector.utils.batch_space(self.single_observation_space, env.num_envs)
        self.last_bev = None

    def observations(self, observations):
        self.last_bev = observations
        return self.rep(observations)

    def step_async(self, actions):
        """Start the inner vector env's step (training.vector.start_step); :meth:`step_wait` encodes its BEVs."""
        from .vector_step import start_step

        self._wait = start_step(self.env, actions)

    def step_wait(self):
        obs, reward, term, trunc, info = self._wait()
        self._wait = None
        return self.observations(obs), reward, term, trunc, info
