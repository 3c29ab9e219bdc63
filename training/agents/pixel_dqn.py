"""``dqn_cnn_e2e``: DQN whose CNN encoder learns end to end from the 11-channel uint8 BEV (paper §V-C baseline).

No VAE: the Q-network is a small convolutional encoder (Nature-DQN shaped, Mnih et al.
2015, narrowed for a CPU) followed by the same MLP head as the latent DQN, trained by the TD
loss alone (the gradient flows into the encoder). Everything else is the latent DQN's
(:class:`training.agents.dqn.DQNAgent`: Double DQN, Huber loss, hard target copies, epsilon-greedy),
so the two differ only in the representation. Its config, :class:`PixelDQNAgentConfig`, is the DQN's
plus the encoder's (``cnn``). The conv helpers here (``conv_layers``, ``conv_sizes``, ``pixels_in``)
are the convolutional part of every pixel encoder (sac_ae and curl too).

Encoder (defaults of :class:`CNNConfig`), on a (B, 11, 64, 64) batch scaled to [0, 1]:
conv 11->32 8x8/4 (15x15) -> ReLU -> conv 32->64 4x4/2 (6x6) -> ReLU -> conv 64->64 3x3/1
(4x4) -> ReLU -> flatten (1024) -> linear 256 -> ReLU; then the Q head 256 -> hidden -> actions.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch
from torch import nn

from sumo_bev.config import checker

from .base import LoopSettings, mlp
from .dqn import DQNAgent, DQNAgentConfig


@dataclass
class CNNConfig:
    """Pixel encoder of ``dqn_cnn_e2e`` (conv layers, then one linear feature layer)."""

    channels: list[int] = field(default_factory=lambda: [32, 64, 64])
    """Output channels of the conv layers (Nature DQN: 32, 64, 64)."""
    kernels: list[int] = field(default_factory=lambda: [8, 4, 3])
    """Kernel sizes, one per conv layer."""
    strides: list[int] = field(default_factory=lambda: [4, 2, 1])
    """Strides, one per conv layer."""
    features: int = 256
    """Width of the feature layer after the convolutions (Nature DQN: 512; halved for the CPU)."""

    def validate(self, where=""):
        need = checker(where)
        need(len(self.channels) == len(self.kernels) == len(self.strides) >= 1, "channels/kernels/strides",
             "need one entry per conv layer, at least one layer")
        need(all(v >= 1 for v in self.channels + self.kernels + self.strides) and self.features >= 1,
             "channels/kernels/strides/features", "must be >= 1")


def conv_layers(in_channels: int, cfg: CNNConfig) -> list[nn.Module]:
    """Conv-ReLU layers of ``cfg`` (no padding), the convolutional part of every pixel encoder
    (dqn_cnn_e2e here, sac_ae and curl in training/agents/sac.py)."""
    layers, c = [], int(in_channels)
    for out, k, s in zip(cfg.channels, cfg.kernels, cfg.strides):
        layers += [nn.Conv2d(c, out, k, s), nn.ReLU()]
        c = out
    return layers


def conv_sizes(obs_shape, cfg: CNNConfig) -> list[tuple[int, int]]:
    """Spatial sizes (H, W) of the input and after each conv layer of ``cfg`` (no padding)."""
    h, w = int(obs_shape[-2]), int(obs_shape[-1])
    out = [(h, w)]
    for k, s in zip(cfg.kernels, cfg.strides):
        h, w = (h - k) // s + 1, (w - k) // s + 1
        if h < 1 or w < 1:
            raise ValueError(f"pixel encoder: input {tuple(obs_shape)} is too small for conv kernels {cfg.kernels} "
                             f"with strides {cfg.strides}")
        out.append((h, w))
    return out


def pixels_in(x: torch.Tensor) -> torch.Tensor:
    """uint8-valued (B, C, H, W) BEV pixel values -> float in [0, 1] in channels-last memory order, the order the
    pixel encoders' conv weights are kept in (faster convolutions on a CPU; the values are the same)."""
    x = x.contiguous(memory_format=torch.channels_last)  # reordered as uint8 (a quarter of the bytes), then one float copy
    return x * (1.0 / 255.0) if x.is_floating_point() else x.float().mul_(1.0 / 255.0)


class PixelEncoder(nn.Module):
    """uint8-valued BEV (B, C, H, W) in 0..255 -> features (B, cfg.features)."""

    def __init__(self, obs_shape, cfg: CNNConfig):
        super().__init__()
        self.conv = nn.Sequential(*conv_layers(obs_shape[0], cfg), nn.Flatten()).to(memory_format=torch.channels_last)
        h, w = conv_sizes(obs_shape, cfg)[-1]
        flat = cfg.channels[-1] * h * w
        self.fc = nn.Sequential(nn.Linear(flat, cfg.features), nn.ReLU())
        self.features = cfg.features

    def forward(self, x):
        return self.fc(self.conv(pixels_in(x)))


class PixelQNetwork(nn.Module):
    """:class:`PixelEncoder` + the latent DQN's MLP head: BEV pixel values -> Q-values."""

    def __init__(self, obs_shape, n_actions: int, hidden=(128, 64), cfg: CNNConfig | None = None):
        super().__init__()
        self.encoder = PixelEncoder(tuple(obs_shape), cfg or CNNConfig())
        self.head = mlp(self.encoder.features, hidden, n_actions)

    def forward(self, x):
        return self.head(self.encoder(x))


@dataclass
class PixelDQNAgentConfig(DQNAgentConfig):
    """Hyper-parameters of the pixel DQN: the DQN's (:class:`DQNAgentConfig`) and its CNN encoder's."""

    cnn: CNNConfig = field(default_factory=CNNConfig)
    """Pixel encoder (conv layers, then one linear feature layer)."""

    LEGACY_KEYS = DQNAgentConfig.LEGACY_KEYS + ("cnn",)


class PixelDQNAgent(DQNAgent):
    """DQN on BEV pixels: the online network (encoder included) learns from the TD loss; the target
    network is a hard copy of all of it. Observations stay uint8 up to the network (4x less to move
    to a GPU than float32)."""

    config_class = PixelDQNAgentConfig
    """The ``agent:`` section of a run of this agent."""

    def __init__(self, obs_shape, n_actions: int, hidden=(128, 64), cnn: CNNConfig | None = None, **dqn):
        self.obs_shape, self.cnn = tuple(int(d) for d in obs_shape), cnn or CNNConfig()
        super().__init__(0, n_actions, hidden, q=PixelQNetwork(self.obs_shape, n_actions, hidden, self.cnn), **dqn)

    @classmethod
    def from_config(cls, obs_shape, n_actions: int, cfg: PixelDQNAgentConfig, run: LoopSettings,
                    device) -> "PixelDQNAgent":
        return cls(obs_shape, n_actions, cfg.hidden, cfg.cnn, **cls.schedule(cfg, run, device))

    @torch.no_grad()
    def greedy(self, obs: np.ndarray) -> np.ndarray:
        q = self.q(torch.as_tensor(np.ascontiguousarray(obs), device=self.device))
        return q.argmax(dim=1).cpu().numpy()

    def observe(self, obs: np.ndarray) -> None:
        """Nothing to track: pixels are scaled by 1/255, no running standardisation."""

    def export(self) -> dict:
        from sumo_bev.config import to_dict

        return {"q": self.q.state_dict(), "hidden": list(self.hidden), "obs_shape": list(self.obs_shape),
                "cnn": to_dict(self.cnn)}

    @staticmethod
    def greedy_network(payload: dict, state_dim: int, n_actions: int) -> nn.Module:
        from sumo_bev.config import from_dict

        q = PixelQNetwork(payload["obs_shape"], n_actions, payload["hidden"], from_dict(CNNConfig, payload["cnn"]))
        q.load_state_dict(payload["q"])
        return q
