"""``sac_ae``: SAC-AE, discrete SAC on BEV pixels with a regularised auto-encoder, and its config.

SAC-AE (Yarats et al. 2019, "Improving sample efficiency in model-free
reinforcement learning from images"): a deterministic auto-encoder regularised as an RAE
(latent L2 penalty λ_z = 1e-6, decoder weight decay λ_θ = 1e-7) reconstructs the
(5-bit, centred) observation from the encoder's latent; the reconstruction loss and the
critic's loss train the encoder.

The discrete SAC core (actor, twin critics, α, targets) is :mod:`training.agents.sac`; the config is
its :class:`~training.agents.sac.SACConfig` plus the auto-encoder's section ``ae``.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from sumo_bev.config import checker

from .pixel_dqn import CNNConfig, conv_sizes
from .sac import SACAgent, SACConfig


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
        need = checker(where)
        need(self.encoder_lr > 0 and self.decoder_lr > 0, "encoder_lr/decoder_lr", "must be > 0")
        need(self.latent_lambda >= 0 and self.decoder_weight_lambda >= 0, "latent_lambda/decoder_weight_lambda",
             "must be >= 0")
        need(1 <= self.bits <= 8 and self.update_freq >= 1, "bits/update_freq", "bits in 1..8, update_freq >= 1")


@dataclass
class SACAEAgentConfig(SACConfig):
    """Hyper-parameters of the ``sac_ae`` agent: the discrete SAC core and the auto-encoder."""

    ae: SACAEConfig = field(default_factory=SACAEConfig)
    """The auto-encoder."""

    SECTION = "ae"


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
        self.deconv = nn.Sequential(*layers).to(memory_format=torch.channels_last)  # 1.3x faster on a CPU

    def forward(self, z):
        return self.deconv(F.relu(self.fc(z)).view(-1, *self.top).contiguous(memory_format=torch.channels_last))


class SACAEAgent(SACAgent):
    """``sac_ae``: discrete SAC + SAC-AE's regularised auto-encoder (reconstruction of the 5-bit observation)."""

    config_class = SACAEAgentConfig
    """The ``agent:`` section of a run of this agent."""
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
        level = torch.bitwise_right_shift(obs, 8 - self.sac.ae.bits).float()  # floor(obs / 2^(8-bits)), on uint8
        return torch.rand_like(level).add_(level).mul_(1.0 / bins).sub_(0.5)  # (level + U[0, 1)) / bins - 0.5

    def reconstruction_loss(self, obs: torch.Tensor, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Reconstruction MSE of the quantised ``obs`` (uint8) from its latent ``z``, and the latent L2 penalty."""
        rec = F.mse_loss(self.decoder(z), self.target(obs))
        return rec, (0.5 * z.pow(2).sum(1)).mean()

    def aux_due(self, step: int) -> bool:
        return step % self.sac.ae.update_freq == 0

    def aux_step(self, batch, obs, z, rng) -> dict:
        rec, latent = self.reconstruction_loss(obs, z)
        loss = rec + self.sac.ae.latent_lambda * latent
        for o in self.aux_opt.values():
            o.zero_grad(set_to_none=True)
        loss.backward()
        for o in self.aux_opt.values():
            o.step()
        return {"rec_loss": float(rec.detach()), "latent_l2": float(latent.detach())}
