"""``curl``: CURL, discrete SAC on random crops of BEV pixels with a contrastive loss, and its config.

CURL (Laskin et al. 2020, "Contrastive unsupervised representations for
reinforcement learning"): random crops of each frame; a bilinear InfoNCE loss (learned W)
between the query (online encoder, crop 1) and the key (momentum encoder = the critic's
target encoder, an EMA, crop 2) trains the encoder beside the critic's loss. Stored at
64×64, cropped to 56×56 (``agent.curl.crop``; CURL: 100 -> 84); acting uses the centre crop.

The discrete SAC core (actor, twin critics, α, targets) is :mod:`training.agents.sac`; the config is
its :class:`~training.agents.sac.SACConfig` plus the contrastive part's section ``curl``.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from sumo_bev.config import checker

from .sac import SACAgent, SACConfig, SACEncoder, SACPolicy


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
        need = checker(where)
        need(self.crop >= 8 and self.pad >= 0, "crop/pad", "crop >= 8 pixels, pad >= 0")
        need(self.encoder_lr > 0 and self.update_freq >= 1, "encoder_lr/update_freq", "lr > 0, update_freq >= 1")


@dataclass
class CURLAgentConfig(SACConfig):
    """Hyper-parameters of the ``curl`` agent: the discrete SAC core and the crops and contrastive loss."""

    curl: CURLConfig = field(default_factory=CURLConfig)
    """The crops and the contrastive loss."""

    SECTION = "curl"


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


class CURLPolicy(SACPolicy):
    """CURL's greedy network: the centre crop of the (padded) frame, then the encoder and the actor."""

    def __init__(self, encoder: SACEncoder, actor: nn.Module, crop: int, pad: int = 0):
        super().__init__(encoder, actor)
        self.crop, self.pad = crop, pad

    def view(self, x):
        return crop_at(x, self.crop, self.pad)


class CURLAgent(SACAgent):
    """``curl``: discrete SAC on random crops + CURL's bilinear InfoNCE with a momentum (target) encoder."""

    config_class = CURLAgentConfig
    """The ``agent:`` section of a run of this agent."""
    tanh = False

    @staticmethod
    def encoder_input_shape(obs_shape, sac: CURLAgentConfig):
        c = sac.curl
        if c.crop > min(obs_shape[-2:]) + 2 * c.pad:
            raise ValueError(f"curl: crop {c.crop} is larger than the frame {tuple(obs_shape[-2:])} padded by {c.pad}")
        return (obs_shape[0], c.crop, c.crop)

    @staticmethod
    def make_policy(encoder, actor, sac: CURLAgentConfig) -> "CURLPolicy":
        return CURLPolicy(encoder, actor, crop=sac.curl.crop, pad=sac.curl.pad)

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

    def contrastive_loss(self, q: torch.Tensor, positive: torch.Tensor) -> torch.Tensor:
        """InfoNCE with bilinear logits q^T W k: query ``q`` = the online encoder's latent of the anchor crop, key =
        momentum encoder(positive); the positives are the diagonal of the (B, B) logits."""
        with torch.no_grad():
            k = self.encoder_target(positive)
        logits = q @ (self.curl_w.W @ k.T)
        logits = logits - logits.max(dim=1, keepdim=True).values
        return F.cross_entropy(logits, torch.arange(len(logits), device=logits.device))

    def aux_due(self, step: int) -> bool:
        return step % self.sac.curl.update_freq == 0

    def aux_step(self, batch, obs, z, rng) -> dict:
        loss = self.contrastive_loss(z, self.crop(batch["state"], rng))  # anchor = the critic's crop
        opt = self.aux_opt["cpc"]
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        return {"curl_loss": float(loss.detach())}
