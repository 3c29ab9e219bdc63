"""VAE checkpoints: the format (``checkpoint.pt`` while training, ``vae.pt`` when done), and loading them.

A checkpoint is a ``torch.save`` dict (:func:`checkpoint_payload`): ``format`` (:data:`CKPT_FORMAT`),
``model`` (weights), ``config`` (the VAEConfig as a mapping), ``channel_spec`` (sumo_bev.channels: checked on
load), ``input_shape``, ``heads``, ``step``, ``epoch``, ``steps_per_epoch``; a resumable ``checkpoint.pt``
also holds the optimiser, RNG states, loader, split and validation history (training/vae/train.py).
:func:`load_vae` is the one place a checkpoint becomes a model.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from sumo_bev import channels as ch
from sumo_bev.atomic import torch_load, torch_save
from sumo_bev.config import from_dict, to_dict

from .config import VAEConfig, make_config, stored_config
from .model import Encoder, MultiHeadVAE, check_heads

CKPT_FORMAT = "sumo-bev-vae/1"
VAE_FIX = ("re-export or re-train it: a VAE run's vae.pt is rewritten from its checkpoint.pt by running the same "
           "training.vae command again; a damaged checkpoint.pt: move it away (with its .sha256) to start that run "
           "from 0")


def checkpoint_payload(model, cfg: VAEConfig, input_shape, step: int = 0, steps_per_epoch: int = 0) -> dict:
    """The dict every VAE checkpoint holds (format, weights, config, channel spec, input shape, heads, progress);
    a resumable checkpoint.pt adds the optimiser, RNG, loader, split and history to it."""
    return {"format": CKPT_FORMAT, "model": model.state_dict(), "config": to_dict(cfg), "channel_spec": ch.spec(),
            "input_shape": list(input_shape), "heads": list(check_heads(cfg.heads)), "step": step,
            "epoch": step // steps_per_epoch if steps_per_epoch else 0, "steps_per_epoch": steps_per_epoch}


def load_checkpoint(path, map_location="cpu") -> dict:
    """torch.load(weights_only=True) with errors that name the file; checks the format and channel spec."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint not found: {path}")
    ck = torch_load(path, "VAE checkpoint", map_location, fix=VAE_FIX)
    if not isinstance(ck, dict) or ck.get("format") != CKPT_FORMAT:
        raise ValueError(f"{path}: not a {CKPT_FORMAT} checkpoint")
    ch.check_spec(ck.get("channel_spec"), str(path))
    return ck


def build_model(cfg: VAEConfig, in_channels: int, height: int, width: int) -> MultiHeadVAE:
    """A fresh model of ``cfg`` for (in_channels, height, width) inputs."""
    return MultiHeadVAE(cfg.heads, in_channels, cfg.latent_dim, cfg.channels, height, width, pool=cfg.pool,
                        decoder_start=cfg.decoder_start, decoder=cfg.decoder)


def checkpoint_config(ck: dict, path) -> VAEConfig:
    """The VAEConfig a loaded checkpoint was trained with (:func:`stored_config` applied: a
    checkpoint from before loss presets reads as the paper loss); errors name ``path``."""
    return from_dict(VAEConfig, stored_config(ck["config"]), str(path))


def load_vae(path, device="cpu") -> tuple[MultiHeadVAE, VAEConfig, dict]:
    """``(MultiHeadVAE in eval mode without gradients on device, VAEConfig, checkpoint dict)`` of a
    checkpoint (checkpoint.pt or vae.pt); format and channel spec checked as :func:`load_checkpoint` does.

    The one place a VAE checkpoint becomes a model (:func:`load_encoder`, ``training.latent``,
    ``training.latent_env.FrozenRepresentation``).
    """
    device = torch.device(device) if not isinstance(device, torch.device) else device
    ck = load_checkpoint(path, map_location=device)
    cfg = checkpoint_config(ck, path)
    c, h, w = ck["input_shape"]
    model = build_model(cfg, c, h, w)
    model.load_state_dict(ck["model"])
    model.to(device).eval().requires_grad_(False)
    return model, cfg, ck


def load_encoder(path, device="cpu"):
    """Frozen encoder of a checkpoint (checkpoint.pt or vae.pt): ``(encoder in eval mode, VAEConfig, channel_spec)``.

    The channel spec stored in the checkpoint must equal this code's (``sumo_bev.channels``),
    else ValueError naming the file. The encoder maps float (N, 11, H, W) in [0, 1] to
    (mu, logvar); use :func:`encode` for uint8 observations.
    """
    model, cfg, ck = load_vae(path, device)
    return model.encoder, cfg, ck["channel_spec"]


def write_untrained_checkpoint(path, heads=("rec", "plan", "pred"), profile: str = "cpu", height: int = 64,
                               width: int = 64, seed: int = 0, **overrides) -> Path:
    """Write a ``vae.pt`` of a freshly initialised model (same format as a trained one).

    For tests and speed benchmarks of code that consumes an encoder, where training does
    not matter. ``overrides`` are VAEConfig fields (e.g. ``channels=8``).
    """
    cfg = make_config(profile, heads=list(heads), seed=seed, progress=False, **overrides)
    torch.manual_seed(seed)
    model = build_model(cfg, len(ch.CHANNELS), height, width)
    path = Path(path)
    torch_save(checkpoint_payload(model, cfg, [len(ch.CHANNELS), height, width]), path, "VAE checkpoint")
    return path


@torch.no_grad()
def encode(encoder: Encoder, bev, device=None) -> torch.Tensor:
    """mu (N, latent_dim) float32 of uint8 BEV (N, 11, H, W) or (11, H, W) (numpy or tensor)."""
    dev = device or next(encoder.parameters()).device
    x = torch.as_tensor(np.asarray(bev) if not isinstance(bev, torch.Tensor) else bev)
    if x.dim() == 3:
        x = x.unsqueeze(0)
    x = x.to(dev).float().mul_(1.0 / 255.0)
    return encoder(x)[0].float()
