"""Train the multi-head VAE (paper §IV-B, §V-B) on a sumo-bev dataset; load its frozen encoder.

    python -m training.vae --data data/bev --out runs/vae/full                  # cpu profile
    python -m training.vae --data data/bev --out runs/vae/rec --heads rec
    python -m training.vae --data data/bev --out runs/vae/p --profile paper --device cuda
    python -m training.vae --bench [--data DIR]                                  # JSON speed figures

Hyper-parameters live in :class:`VAEConfig` (one docstring per field). Precedence:
dataclass defaults (= the paper profile) < ``--profile`` overrides < ``--config`` YAML <
command-line flags. The resolved configuration is written to ``OUT/config.yaml``.

A run writes into ``OUT``: ``checkpoint.pt`` (latest; resumable), ``vae.pt`` (final weights),
``config.yaml``, ``run.yaml`` (resolved device/precision/loader/split), ``train.csv`` (loss
terms every ``log_every`` steps), ``val.csv`` (per-head validation loss per epoch),
``val_curves.png`` (those per-head curves; a warning is printed after an epoch whose plan or
pred IoU is still ~0), ``tb/`` (TensorBoard), ``samples/epoch_XXX.png`` (validation frames vs
head outputs) and
``summary.json``. Running the same command again with an existing ``checkpoint.pt``
resumes it (the result equals an uninterrupted run); ``--epochs`` may be raised to extend.

Model and loss: see :mod:`training.models`. Data, split and loaders: :mod:`training.data`.
"""
from __future__ import annotations

import argparse
import contextlib
import json
import math
import random
import statistics
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from sumo_bev.atomic import replacing, torch_save
from sumo_bev import channels as ch
from sumo_bev.csvio import CSVLog
from sumo_bev.config import ConfigError, checker, from_dict, load_yaml, merge, parse_sets, to_dict, write_yaml

from .data import (BEVDataset, DatasetError, evenly_spaced, keys_for_heads, make_loader, split_episodes,
                   to_tensors)
from .device import resolve_device
from .models import DECODER_STARTS, DECODERS, POOLS, Encoder, MultiHeadVAE, check_heads, count_parameters, for_inference, vae_loss

CKPT_FORMAT = "sumo-bev-vae/1"


# Named loss settings (``loss: NAME`` starts from one; fields given beside it still override).
LOSS_PRESETS: dict[str, dict] = {
    # Paper eq. 7: weights 1 / 1 / 50 / 50, every term the plain NLL summed over an image's pixels.
    "paper": {"w_rec": 1.0, "w_plan": 1.0, "w_pred": 50.0, "w_kl": 50.0, "plan_pos_weight": 1.0,
              "pred_pos_weight": 1.0, "pos_weight_decay_steps": 0},
    # Under "paper" the plan head can predict an empty mask for many epochs (0.7 % of its pixels
    # are path; measured: IoU 0 for all 8 epochs of the CPU profile in 3 seeds). Here the KL weight
    # is 10 instead of 50 (a wider bottleneck) and the positive mask pixels weigh 4x (plan) and 2x
    # (pred) for the first 2 steps only, decaying to the plain NLL: the setting the 3-seed
    # measurements ran with (training/README.md, docs/results/vae/).
    "balanced": {"w_rec": 1.0, "w_plan": 1.0, "w_pred": 50.0, "w_kl": 10.0, "plan_pos_weight": 4.0,
                 "pred_pos_weight": 2.0, "pos_weight_decay_steps": 2},
}


@dataclass
class VAEConfig:
    """Multi-head VAE training. Defaults are the paper profile (ResNet-18 width 64, for a GPU)
    with the ``balanced`` loss (``loss: paper`` gives the paper's eq. 7 exactly)."""

    profile: str = "paper"
    """Which profile the values came from ('paper' or 'cpu'); informational."""
    data: str = ""
    """Dataset directory (manifest.json + shards); may change on resume."""
    heads: list[str] = field(default_factory=lambda: ["rec", "plan", "pred"])
    """Decoder heads: rec | rec,plan | rec,pred | rec,plan,pred (the paper's ablations)."""
    latent_dim: int = 20
    """Size of the latent z (paper: 20)."""
    channels: int = 64
    """Base width c of the ResNet-18 encoder (stages c, 2c, 4c, 8c; 64 = paper, feature 512-d) and of the mirrored decoders."""
    pool: str = "avg"
    """Encoder's last feature map to vector: 'avg' (ResNet-18's global average pool, the paper) or 'flatten'
    (the (8c, H/32, W/32) map flattened: keeps where things are at 1/32 resolution)."""
    decoder_start: int = 32
    """Stride of the first map each decoder's linear layer writes: 32 (H/32 x W/32, the mirror of the encoder),
    16 or 8 (a finer grid; the first stages then keep their size instead of up-sampling)."""
    decoder: str = "resnet"
    """Each head's decoder: 'resnet' (the mirrored ResNet-18, the paper; ``decoder_start`` applies) or 'broadcast'
    (z tiled over an H/8 x W/8 grid with two coordinate channels, then convolutions: a spatial-broadcast decoder)."""
    loss: str = "balanced"
    """Loss preset the loss fields below start from: 'balanced' (default) or 'paper' (eq. 7 exactly)."""
    w_rec: float = 1.0
    """w1: weight of the RGB reconstruction term."""
    w_plan: float = 1.0
    """w2: weight of the ego plan term."""
    w_pred: float = 50.0
    """w3: weight of the other vehicles' prediction term."""
    w_kl: float = 10.0
    """w4: weight of KL(q(z|x) || N(0, I)) (a beta-VAE beta with reduction='sum'). Paper: 50."""
    rec_likelihood: str = "bce"
    """RGB likelihood: 'bce' (Bernoulli cross-entropy on [0, 1] targets) or 'mse' (Gaussian, squared error)."""
    reduction: str = "sum"
    """'sum': each term summed over an image's pixels (its NLL), averaged over the batch; 'mean': averaged over pixels too."""
    plan_pos_weight: float = 4.0
    """Weight of the positive (path) pixels in the plan cross-entropy (1 = the paper's plain NLL)."""
    pred_pos_weight: float = 2.0
    """Weight of the positive (occupied) pixels in the pred cross-entropy (1 = the paper's plain NLL)."""
    pos_weight_decay_steps: int = 2
    """Optimisation steps over which both positive-pixel weights decay linearly to 1 (0 = they stay constant)."""
    signal_weight: float = 1.0
    """Weight of the colour reconstruction's pixels where the input shows a traffic light (tl_green, tl_yellow or
    tl_red on): a few dozen pixels of a 64x64 image that decide stop or go (1 = every pixel alike, the paper)."""
    kl_warmup_steps: int = 0
    """Steps over which the KL weight ramps linearly from 0 to w_kl (0 = constant)."""
    batch_size: int = 64
    """Frames per optimisation step."""
    lr: float = 1e-4
    """Adam learning rate (peak)."""
    lr_schedule: str = "constant"
    """'constant' or 'cosine' (from lr down to lr * lr_min_ratio at the last step; a function of the step, so resume-safe; raising --epochs on resume stretches it)."""
    lr_min_ratio: float = 0.05
    """Final learning rate of the cosine schedule as a share of lr."""
    weight_decay: float = 0.0
    """Adam (L2) weight decay."""
    grad_clip: float = 0.0
    """Clip the gradient norm to this value (0 = no clipping)."""
    epochs: int = 20
    """Passes over the training episodes; may be raised on resume."""
    max_steps: int = 0
    """Stop after this many optimisation steps in total (0 = epochs * steps per epoch)."""
    val_fraction: float = 0.1
    """Share of episodes held out for validation (split by episode, hash of the id)."""
    fraction: float = 1.0
    """Share of the training episodes used: 1.0 full, 0.5 half, 0.25 quarter (paper §V-E); nested subsets."""
    split_seed: int = 0
    """Salt of the episode hashes for the split and the fraction subset."""
    seed: int = 0
    """Seed of weights, reparameterisation noise and batch order."""
    loader: str = "auto"
    """'memory' (frames in RAM as uint8, full shuffle), 'stream' (chunk blocks + shuffle buffer), 'auto' (memory if it fits memory_limit_gb)."""
    memory_limit_gb: float = 16.0
    """'auto' loads the training frames into RAM when they need at most this many GiB."""
    block_frames: int = 0
    """Stream loader: frames per read block, a multiple of the HDF5 chunk (0 = chunk multiple >= 128)."""
    buffer_blocks: int = 16
    """Stream loader: blocks shuffled together."""
    device: str = "auto"
    """'auto' (cuda if available), 'cpu', 'cuda' or 'cuda:N'."""
    amp: str = "auto"
    """Mixed precision: 'bf16' autocast, 'fp32', or 'auto' (bf16 on CUDA if supported, and on CPUs with AMX/AVX512-BF16: measured 1.5-2x faster here)."""
    channels_last: str | bool = "auto"
    """Memory format 'on', 'off', or 'auto' (= on: measured faster on this CPU in fp32 and bf16)."""
    threads: int = 0
    """torch intra-op threads on CPU (0 = torch's default)."""
    val_max_frames: int = 2048
    """Validation frames evaluated each epoch (evenly spaced over the validation episodes)."""
    sample_frames: int = 4
    """Validation frames drawn in samples/epoch_XXX.png."""
    log_every: int = 20
    """Steps between train.csv / TensorBoard rows."""
    checkpoint_every: int = 500
    """Steps between checkpoints (one is also written after every epoch)."""
    checkpoint_minutes: float = 10.0
    """Also checkpoint when this many minutes passed since the last one."""
    progress: bool = True
    """Show tqdm progress bars."""

    PRESETS = LOSS_PRESETS     # (class attributes, not fields: from_dict starts from PRESETS[loss])
    PRESET_FIELD = "loss"

    def validate(self, where=""):
        need = checker(where)
        need(self.loss in LOSS_PRESETS, "loss", f"unknown preset {self.loss!r}: choose one of {', '.join(LOSS_PRESETS)}")
        try:
            check_heads(self.heads)
        except ValueError as e:
            raise ConfigError(f"{where + '.' if where else ''}heads: {e}") from None
        need(self.profile in PROFILES, "profile", f"must be one of {sorted(PROFILES)}, got {self.profile!r}")
        need(self.latent_dim >= 1, "latent_dim", "must be >= 1")
        need(self.decoder_start in DECODER_STARTS, "decoder_start", f"must be one of {DECODER_STARTS}, got {self.decoder_start!r}")
        need(self.decoder in DECODERS, "decoder", f"must be one of {', '.join(DECODERS)}, got {self.decoder!r}")
        need(self.pool in POOLS, "pool", f"must be one of {', '.join(POOLS)}, got {self.pool!r}")
        need(self.channels >= 2 and self.channels % 2 == 0, "channels", "must be an even number >= 2")
        for n in ("w_rec", "w_plan", "w_pred", "w_kl", "lr", "weight_decay", "grad_clip", "memory_limit_gb",
                  "checkpoint_minutes"):
            need(getattr(self, n) >= 0, n, "must be >= 0")
        need(self.lr > 0, "lr", "must be > 0")
        for n in ("plan_pos_weight", "pred_pos_weight"):
            need(math.isfinite(getattr(self, n)) and getattr(self, n) > 0, n, "must be a finite number > 0")
        need(self.lr_schedule in ("constant", "cosine"), "lr_schedule", f"must be 'constant' or 'cosine', got {self.lr_schedule!r}")
        need(0.0 <= self.lr_min_ratio <= 1.0, "lr_min_ratio", "must be in [0, 1]")
        need(self.rec_likelihood in ("bce", "mse"), "rec_likelihood", f"must be 'bce' or 'mse', got {self.rec_likelihood!r}")
        need(self.reduction in ("sum", "mean"), "reduction", f"must be 'sum' or 'mean', got {self.reduction!r}")
        need(self.batch_size >= 2, "batch_size", "must be >= 2 (batch norm)")
        need(self.epochs >= 1, "epochs", "must be >= 1")
        need(self.max_steps >= 0 and self.kl_warmup_steps >= 0, "max_steps/kl_warmup_steps", "must be >= 0")
        need(self.pos_weight_decay_steps >= 0, "pos_weight_decay_steps", "must be >= 0")
        need(self.signal_weight >= 1.0, "signal_weight", f"must be >= 1 (1 = plain), got {self.signal_weight}")
        need(0.0 <= self.val_fraction < 1.0, "val_fraction", "must be in [0, 1)")
        need(0.0 < self.fraction <= 1.0, "fraction", "must be in (0, 1]")
        need(self.loader in ("auto", "memory", "stream"), "loader", f"must be auto/memory/stream, got {self.loader!r}")
        need(self.amp in ("auto", "bf16", "fp32"), "amp", f"must be auto/bf16/fp32, got {self.amp!r}")
        if isinstance(self.channels_last, bool):      # YAML reads a bare on/off as a boolean
            self.channels_last = "on" if self.channels_last else "off"
        need(self.channels_last in ("auto", "on", "off"), "channels_last", f"must be auto/on/off, got {self.channels_last!r}")
        need(self.device == "auto" or self.device == "cpu" or self.device.startswith("cuda"), "device",
             f"must be auto, cpu or cuda[:N], got {self.device!r}")
        need(self.threads >= 0 and self.log_every >= 1 and self.checkpoint_every >= 1, "threads/log_every/checkpoint_every",
             "must be >= 0 / >= 1 / >= 1")


# Profile overrides on top of the dataclass defaults (which are the paper profile).
PROFILES: dict[str, dict] = {
    "paper": {"profile": "paper"},
    "cpu": {
        "profile": "cpu",
        "channels": 16,        # ResNet-18 stages 16-32-64-128 instead of 64-128-256-512 (~16x fewer FLOPs)
        "epochs": 8,           # 20k frames: ~7 min on 2 idle cores (~400 img/s)
        "lr": 1e-3,            # the small network trains faster at a larger step size
        "lr_schedule": "cosine",
        "val_max_frames": 1024,
        "memory_limit_gb": 4.0,  # this machine's RAM is shared
    },
}

# Fields that may differ between a checkpoint and the command that resumes it.
RESUMABLE_CHANGES = {"data", "epochs", "max_steps", "device", "amp", "channels_last", "threads", "val_max_frames",
                     "sample_frames", "log_every", "checkpoint_every", "checkpoint_minutes", "progress",
                     "memory_limit_gb", "loader", "block_frames", "buffer_blocks"}


def make_config(profile: str | None = "cpu", file=None, **overrides) -> VAEConfig:
    """Defaults < profile < YAML file < overrides, validated (ConfigError names the field/file).

    ``profile`` None: the file's ``profile`` field, else 'cpu'. A given profile wins over the file's.
    """
    fdata = load_yaml(file) if file is not None else {}
    if profile is None:
        profile = fdata.get("profile", "cpu")
    if profile not in PROFILES:
        raise ConfigError(f"profile: must be one of {sorted(PROFILES)}, got {profile!r}")
    data = dict(PROFILES[profile])
    fdata.pop("profile", None)
    if file is not None:
        try:
            from_dict(VAEConfig, {**data, **fdata})
        except ConfigError as e:
            raise ConfigError(f"{file}: {e}") from None
        data.update(fdata)
    data.update({k: v for k, v in overrides.items() if v is not None})
    return from_dict(VAEConfig, data)


# --------------------------------------------------------------------------------------
# Runtime resolution
# --------------------------------------------------------------------------------------


def resolve_precision(cfg: VAEConfig, device: torch.device) -> tuple[bool, bool]:
    """(use bf16 autocast, use channels_last) for this config on this device."""
    if cfg.amp == "auto":
        if device.type == "cuda":
            bf16 = torch.cuda.is_bf16_supported()
        else:
            bf16 = _cpu_has_bf16()
    else:
        bf16 = cfg.amp == "bf16"
    cl = True if cfg.channels_last == "auto" else cfg.channels_last == "on"
    return bf16, cl


def _cpu_has_bf16() -> bool:
    try:
        flags = Path("/proc/cpuinfo").read_text()
    except OSError:
        return False
    return "amx_bf16" in flags or "avx512_bf16" in flags


def _autocast(device: torch.device, bf16: bool):
    if not bf16:
        return contextlib.nullcontext()
    return torch.autocast(device_type=device.type, dtype=torch.bfloat16)


def _weights(cfg: VAEConfig) -> dict:
    return {"rec": cfg.w_rec, "plan": cfg.w_plan, "pred": cfg.w_pred, "kl": cfg.w_kl}


def _pos_weights(cfg: VAEConfig, step: int | None = None) -> dict:
    """Positive-pixel weights at optimisation `step` (None = after any decay)."""
    decay = cfg.pos_weight_decay_steps
    left = 1.0 if decay <= 0 else 0.0 if step is None else max(0.0, 1.0 - step / decay)
    return {"plan": 1.0 + (cfg.plan_pos_weight - 1.0) * left, "pred": 1.0 + (cfg.pred_pos_weight - 1.0) * left}


SIGNAL_CHANNELS = [ch.INDEX[c] for c in ("tl_green", "tl_yellow", "tl_red")]


def _rec_pixel_weight(cfg: VAEConfig, x):
    """(N, 1, H, W) weights of the colour reconstruction's pixels: ``signal_weight`` where a signal channel of the
    input x (float, [0, 1]) is on, 1 elsewhere; None when signal_weight is 1."""
    if cfg.signal_weight == 1.0:
        return None
    lit = (x[:, SIGNAL_CHANNELS].amax(dim=1, keepdim=True) > 0.5).float()
    return 1.0 + (cfg.signal_weight - 1.0) * lit


def _lr_at(cfg: VAEConfig, step: int, total_steps: int) -> float:
    if cfg.lr_schedule == "constant" or total_steps <= 1:
        return cfg.lr
    lo = cfg.lr * cfg.lr_min_ratio
    return lo + 0.5 * (cfg.lr - lo) * (1.0 + math.cos(math.pi * min(1.0, step / (total_steps - 1))))


def _kl_scale(cfg: VAEConfig, step: int) -> float:
    return 1.0 if cfg.kl_warmup_steps <= 0 else min(1.0, step / cfg.kl_warmup_steps)


# --------------------------------------------------------------------------------------
# Checkpoints
# --------------------------------------------------------------------------------------


def _rng_state() -> dict:
    st = np.random.get_state()
    return {"torch": torch.get_rng_state(),
            "cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else [],
            "numpy": [st[0], torch.from_numpy(st[1].astype(np.int64)), int(st[2]), int(st[3]), float(st[4])],
            "python": random.getstate()}


def _set_rng_state(st: dict):
    torch.set_rng_state(st["torch"])
    if st.get("cuda") and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(st["cuda"])
    n = st["numpy"]
    np.random.set_state((n[0], n[1].numpy().astype(np.uint32), n[2], n[3], n[4]))
    py = st["python"]
    random.setstate((py[0], tuple(py[1]), py[2]))


EMPTY_HEAD_IOU = 0.01   # a mask head below this validation IoU predicts (almost) nothing: warned after each epoch

save_atomic = torch_save  # torch.save to a temp file, fsync, os.replace (sumo_bev.atomic)


def load_checkpoint(path, map_location="cpu") -> dict:
    """torch.load(weights_only=True) with errors that name the file; checks the format and channel spec."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint not found: {path}")
    try:
        ck = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as e:  # noqa: BLE001 - torch raises many types for bad files
        raise ValueError(f"{path}: unreadable checkpoint: {e}") from None
    if not isinstance(ck, dict) or ck.get("format") != CKPT_FORMAT:
        raise ValueError(f"{path}: not a {CKPT_FORMAT} checkpoint")
    ch.check_spec(ck.get("channel_spec"), str(path))
    return ck


def _build_model(cfg: VAEConfig, in_channels: int, height: int, width: int) -> MultiHeadVAE:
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
    model = _build_model(cfg, c, h, w)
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
    model = _build_model(cfg, len(ch.CHANNELS), height, width)
    path = Path(path)
    save_atomic({"format": CKPT_FORMAT, "model": model.state_dict(), "config": to_dict(cfg),
                 "channel_spec": ch.spec(), "input_shape": [len(ch.CHANNELS), height, width],
                 "heads": list(check_heads(cfg.heads)), "step": 0, "epoch": 0, "steps_per_epoch": 0}, path)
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


# --------------------------------------------------------------------------------------
# Training
# --------------------------------------------------------------------------------------


class _Run:
    """Model, optimiser and one training step, shared by train() and bench()."""

    def __init__(self, cfg: VAEConfig, in_channels: int, height: int, width: int, device: torch.device):
        self.cfg, self.device = cfg, device
        self.bf16, self.channels_last = resolve_precision(cfg, device)
        self.model = _build_model(cfg, in_channels, height, width).to(device)
        if self.channels_last:
            self.model = self.model.to(memory_format=torch.channels_last)
        self.opt = torch.optim.Adam(self.model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
        self.weights = _weights(cfg)
        self.total_steps = 0          # set by the caller (cosine schedule)

    def tensors(self, batch):
        return to_tensors(batch, self.device, self.channels_last)

    def step(self, x, targets, step: int):
        self.model.train()
        lr = _lr_at(self.cfg, step, self.total_steps)
        for g in self.opt.param_groups:
            g["lr"] = lr
        with _autocast(self.device, self.bf16):
            out = self.model(x)
        loss, terms = vae_loss(out, targets, self.weights, self.cfg.rec_likelihood, self.cfg.reduction,
                               _kl_scale(self.cfg, step), _pos_weights(self.cfg, step), _rec_pixel_weight(self.cfg, x))
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        if self.cfg.grad_clip > 0:
            torch.nn.utils.clip_grad_norm_(self.model.parameters(), self.cfg.grad_clip)
        self.opt.step()
        return loss, terms

    @torch.no_grad()
    def evaluate(self, arrays: dict, batch_size: int) -> dict:
        """Validation metrics with z = mu: per-head NLL, KL, weighted loss (positive-pixel weights after their
        decay, so epochs compare), IoU of masks, active units."""
        self.model.eval()
        n = len(arrays["bev"])
        sums, mus = {}, []
        inter = {h: 0.0 for h in ("plan", "pred")}
        union = {h: 0.0 for h in ("plan", "pred")}
        for a in range(0, n, batch_size):
            batch = {k: v[a:a + batch_size] for k, v in arrays.items() if k in ("bev", "rgb", "plan", "pred")}
            x, targets = self.tensors(batch)
            with _autocast(self.device, self.bf16):
                out = self.model(x, sample=False)
            loss, terms = vae_loss(out, targets, self.weights, self.cfg.rec_likelihood, self.cfg.reduction,
                                   pos_weight=_pos_weights(self.cfg), rec_pixel_weight=_rec_pixel_weight(self.cfg, x))
            m = len(x)
            sums["loss"] = sums.get("loss", 0.0) + float(loss) * m
            for k, v in terms.items():
                sums[k] = sums.get(k, 0.0) + float(v) * m
            for h in inter:
                if h in out:
                    p = out[h].float() > 0
                    t = targets[h] > 0.5
                    inter[h] += float((p & t).sum())
                    union[h] += float((p | t).sum())
            mus.append(out["mu"].float().cpu())
        res = {k: v / n for k, v in sums.items()}
        for h in inter:
            if h in self.model.heads:
                res[f"{h}_iou"] = inter[h] / union[h] if union[h] > 0 else float("nan")
        mu = torch.cat(mus)
        res["active_units"] = int((mu.var(0) > 0.01).sum()) if len(mu) > 1 else 0
        return res


def stored_config(ck_cfg: dict) -> dict:
    """A checkpoint's config dict; one written before loss presets existed was trained with the paper loss."""
    if "loss" in ck_cfg:
        return ck_cfg
    return {**LOSS_PRESETS["paper"], **ck_cfg, "loss": "paper"}


def _check_resume_config(ck_cfg: dict, cfg: VAEConfig, path: Path):
    ck_cfg = stored_config(ck_cfg)
    new = to_dict(cfg)
    defaults = to_dict(VAEConfig())          # a field newer than the checkpoint counts as its default
    diff = [k for k in new if k not in RESUMABLE_CHANGES and ck_cfg.get(k, defaults[k]) != new[k]]
    if diff:
        detail = ", ".join(f"{k}: checkpoint {ck_cfg.get(k)!r} vs now {new[k]!r}" for k in diff)
        raise ConfigError(f"{path}: cannot resume with a different configuration ({detail}); "
                          f"use the same settings or a new --out directory")


def train(cfg: VAEConfig, out_dir, resume: bool | None = None, _kill_at_step: int | None = None) -> dict:
    """Train; returns a summary dict. ``resume``: None = resume if OUT/checkpoint.pt exists,
    True = require it, False = refuse to overwrite an existing checkpoint.

    ``_kill_at_step`` (tests) stops abruptly after that step, writing nothing more, as a kill would.
    """
    out = Path(out_dir)
    ck_path = out / "checkpoint.pt"
    ck = None
    if ck_path.is_file():
        if resume is False:
            raise ConfigError(f"{ck_path} exists: choose a new --out directory or resume it")
        ck = load_checkpoint(ck_path)
        _check_resume_config(ck["config"], cfg, ck_path)
    elif resume:
        raise ConfigError(f"--resume: no checkpoint in {out}")
    if not cfg.data:
        raise ConfigError("data: no dataset directory given (--data DIR)")
    out.mkdir(parents=True, exist_ok=True)
    device = resolve_device(cfg.device)
    threads_before = torch.get_num_threads()
    if cfg.threads > 0:
        torch.set_num_threads(cfg.threads)
    try:
        return _train(cfg, out, ck, ck_path, device, _kill_at_step)
    finally:
        torch.set_num_threads(threads_before)


def _train(cfg: VAEConfig, out: Path, ck, ck_path: Path, device: torch.device, _kill_at_step) -> dict:
    random.seed(cfg.seed)
    np.random.seed(cfg.seed % 2 ** 32)
    torch.manual_seed(cfg.seed)

    heads = check_heads(cfg.heads)
    keys = keys_for_heads(heads)
    ds = BEVDataset(cfg.data, keys=keys + ("route",))
    train_eps, val_eps = split_episodes(ds.episodes, cfg.val_fraction, cfg.split_seed, cfg.fraction)
    if len(train_eps) == 0:
        raise DatasetError(f"{ds.root}: no training episodes after the split")
    if ck is not None and ck.get("split", {}).get("val_episodes") is not None:
        if [int(e) for e in ck["split"]["val_episodes"]] != [int(e) for e in val_eps] or \
                int(ck["split"]["train_frames"]) != len(ds.frame_indices(train_eps)):
            raise DatasetError(f"{ds.root}: its episodes differ from those {ck_path} was trained on")
    train_idx = ds.frame_indices(train_eps)
    val_idx = ds.frame_indices(val_eps)
    if ck is not None:
        spe0 = len(train_idx) // cfg.batch_size
        total0 = cfg.epochs * spe0 if cfg.max_steps <= 0 else min(cfg.max_steps, cfg.epochs * spe0)
        if int(ck["step"]) >= total0 and (out / "vae.pt").is_file() and (out / "summary.json").is_file():
            print(f"{out}: already trained for {ck['step']} steps (raise --epochs to continue)", file=sys.stderr)
            return json.loads((out / "summary.json").read_text())
    loader_kind = cfg.loader
    if ck is not None and cfg.loader == "auto":
        loader_kind = ck.get("loader", "auto")
    loader = make_loader(ds, train_idx, keys, cfg.batch_size, cfg.seed, loader_kind, cfg.memory_limit_gb,
                         cfg.block_frames, cfg.buffer_blocks)
    val_sel = evenly_spaced(val_idx, cfg.val_max_frames)
    val = ds.read(val_sel, keys) if len(val_sel) else None
    sample_src = val_idx if len(val_idx) else train_idx
    sample_sel = evenly_spaced(sample_src, cfg.sample_frames) if cfg.sample_frames > 0 else sample_src[:0]
    samples = ds.read(sample_sel, keys + ("route",)) if len(sample_sel) else None

    if device.type == "cuda":
        torch.backends.cudnn.benchmark = True
    run = _Run(cfg, len(ch.CHANNELS), ds.height, ds.width, device)
    spe = loader.steps_per_epoch
    total_steps = cfg.epochs * spe if cfg.max_steps <= 0 else min(cfg.max_steps, cfg.epochs * spe)
    run.total_steps = total_steps
    step, history = 0, {}
    if ck is not None:
        run.model.load_state_dict(ck["model"])
        run.opt.load_state_dict(ck["optimizer"])
        _set_rng_state(ck["rng"])
        step = int(ck["step"])
        history = dict(ck.get("history", {}))
        if int(ck.get("steps_per_epoch", spe)) != spe:
            raise DatasetError(f"{ds.root}: {spe} steps per epoch, but {ck_path} has {ck['steps_per_epoch']}")
    split_info = {"train_episodes": int(len(train_eps)), "val_episodes": [int(e) for e in val_eps],
                  "train_frames": int(len(train_idx)), "val_frames": int(len(val_idx))}
    write_yaml(cfg, out / "config.yaml")
    write_yaml({"device": str(device), "bf16": run.bf16, "channels_last": run.channels_last, "loader": loader.kind,
                "torch": str(torch.__version__), "threads": torch.get_num_threads(), "dataset": str(ds.root),
                "dataset_frames": int(ds.frames), "input_shape": [len(ch.CHANNELS), ds.height, ds.width],
                "steps_per_epoch": spe, "total_steps": total_steps, "parameters": count_parameters(run.model),
                "encoder_parameters": count_parameters(run.model.encoder),
                "train_episodes": split_info["train_episodes"], "val_episodes": len(val_eps),
                "train_frames": split_info["train_frames"], "val_frames": split_info["val_frames"],
                "resumed_from_step": step if ck is not None else None}, out / "run.yaml")

    def checkpoint(path=ck_path, final=False):
        obj = {"format": CKPT_FORMAT, "model": run.model.state_dict(), "config": to_dict(cfg),
               "channel_spec": ch.spec(), "input_shape": [len(ch.CHANNELS), ds.height, ds.width],
               "heads": list(heads), "step": step, "epoch": step // spe, "steps_per_epoch": spe}
        if not final:
            obj.update({"optimizer": run.opt.state_dict(), "rng": _rng_state(), "loader": loader.kind,
                        "split": split_info, "history": history})
        save_atomic(obj, path)

    term_names = list(heads) + ["kl"]
    train_csv = CSVLog(out / "train.csv", ["step", "epoch", "loss"] + term_names + ["kl_scale", "lr", "img_per_s"],
                       step if ck is not None else None, float_format=".6g")
    val_cols = ["epoch", "step", "loss"] + term_names + [f"{h}_iou" for h in ("plan", "pred") if h in heads] + ["active_units"]
    val_csv = CSVLog(out / "val.csv", val_cols, step if ck is not None else None, float_format=".6g")
    from torch.utils.tensorboard import SummaryWriter
    tb = SummaryWriter(str(out / "tb"), purge_step=step if ck is not None else None)
    try:
        from tqdm import tqdm
    except ImportError:  # pragma: no cover
        tqdm = None

    t_last_ck = time.time()
    acc, acc_n, t_log, n_log = {}, 0, time.time(), 0
    t_start, step0 = time.time(), step
    try:
        while step < total_steps:
            epoch, start_batch = divmod(step, spe)
            bar = None
            if cfg.progress and tqdm is not None:
                bar = tqdm(total=min(spe, total_steps - epoch * spe), initial=start_batch,
                           desc=f"epoch {epoch + 1}/{cfg.epochs}", leave=False, dynamic_ncols=True)
            for batch in loader.epoch(epoch, start_batch):
                x, targets = run.tensors(batch)
                loss, terms = run.step(x, targets, step)
                step += 1
                for k, v in terms.items():           # accumulate on the device: no sync per step
                    acc[k] = acc.get(k, 0.0) + v.detach()
                acc["loss"] = acc.get("loss", 0.0) + loss.detach()
                acc_n += 1
                n_log += len(x)
                if bar is not None:
                    bar.update(1)
                    if step % 5 == 0:
                        bar.set_postfix(loss=f"{loss.item():.4g}")
                if step % cfg.log_every == 0 or step == total_steps:
                    dt = time.time() - t_log
                    row = {k: float(v) / acc_n for k, v in acc.items()}
                    row.update(step=step, epoch=epoch, kl_scale=_kl_scale(cfg, step - 1), lr=_lr_at(cfg, step - 1, total_steps),
                               img_per_s=n_log / dt if dt > 0 else float("nan"))
                    train_csv.write(row)
                    for k in ["loss"] + term_names:
                        tb.add_scalar(f"train/{k}", row[k], step)
                    tb.add_scalar("train/img_per_s", row["img_per_s"], step)
                    acc, acc_n, t_log, n_log = {}, 0, time.time(), 0
                if _kill_at_step is not None and step >= _kill_at_step:
                    return {"killed_at_step": step}
                epoch_end = step % spe == 0
                if not epoch_end and step < total_steps and (
                        step % cfg.checkpoint_every == 0 or time.time() - t_last_ck > 60 * cfg.checkpoint_minutes):
                    checkpoint()
                    t_last_ck = time.time()
                if step >= total_steps:
                    break
            if bar is not None:
                bar.close()
            done_epoch = (step - 1) // spe
            if val is not None:
                res = run.evaluate(val, cfg.batch_size)
                res.update(epoch=done_epoch, step=step)
                val_csv.write(res)
                for k, v in res.items():
                    if k not in ("epoch", "step"):
                        tb.add_scalar(f"val/{k}", v, step)
                history[str(done_epoch)] = {k: float(v) for k, v in res.items()}
                for h in ("plan", "pred"):
                    if res.get(f"{h}_iou", 1.0) < EMPTY_HEAD_IOU:
                        print(f"warning: {out}: {h} head validation IoU {res[f'{h}_iou']:.3f} after epoch {done_epoch + 1}: "
                              f"it still predicts an (almost) empty mask", file=sys.stderr, flush=True)
                save_val_curves(history, heads, out / "val_curves.png")
                if cfg.progress:
                    print(f"epoch {done_epoch + 1}: val " + " ".join(
                        f"{k}={res[k]:.4g}" for k in ["loss"] + term_names + [c for c in val_cols if c.endswith("_iou")]
                        + ["active_units"]), file=sys.stderr, flush=True)
            if samples is not None:
                save_samples(run, samples, out / "samples" / f"epoch_{done_epoch + 1:03d}.png",
                             title=f"epoch {done_epoch + 1}, step {step}")
            tb.flush()
            checkpoint()
            t_last_ck = time.time()
    finally:
        loader.close()
        tb.close()
    checkpoint(out / "vae.pt", final=True)
    elapsed = time.time() - t_start
    last_val = history.get(str((step - 1) // spe)) if history else None
    summary = {"steps": step, "epochs": step / spe, "seconds": elapsed,
               "img_per_s": (step - step0) * cfg.batch_size / elapsed if elapsed > 0 and step > step0 else None,
               "val": last_val, "out": str(out)}
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    return summary


def save_val_curves(history: dict, heads, path: Path):
    """PNG of the validation curves per epoch: each head's NLL (nats per image) and the plan/pred IoU."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    epochs = sorted(int(e) for e in history)
    rows = [history[str(e)] for e in epochs]
    x = [e + 1 for e in epochs]
    masks = [h for h in ("plan", "pred") if h in heads]
    fig, axes = plt.subplots(1, 2 if masks else 1, figsize=(10 if masks else 5, 3.6), squeeze=False)
    ax = axes[0, 0]
    for k in list(heads) + ["kl"]:
        ax.plot(x, [r[k] for r in rows], marker="o", label=k)
    ax.set(xlabel="epoch", ylabel="validation NLL / KL (nats per image)", yscale="log", title="loss terms")
    ax.legend()
    if masks:
        ax = axes[0, 1]
        for h in masks:
            ax.plot(x, [r[f"{h}_iou"] for r in rows], marker="o", label=f"{h} IoU")
        ax.set(xlabel="epoch", ylabel="validation IoU (logit > 0)", ylim=(0, 1), title="mask heads")
        ax.legend()
    for a in axes[0]:
        a.grid(alpha=0.3)
    fig.tight_layout()
    with replacing(path) as tmp:
        fig.savefig(tmp, dpi=90)
    plt.close(fig)


def save_samples(run: _Run, samples: dict, path: Path, title: str = ""):
    """PNG grid: per frame the input colour view, RGB target vs reconstruction, route, plan/pred targets vs outputs."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    run.model.eval()
    with torch.no_grad():
        x, _ = run.tensors({"bev": samples["bev"]})
        with _autocast(run.device, run.bf16):
            out = run.model(x, sample=False)
    cols = [("rgb target", None)]
    if "rec" in out:
        cols.append(("rgb reconstruction", None))
    cols.append(("route", None))
    for h in ("plan", "pred"):
        if h in out:
            cols += [(f"{h} target", None), (f"{h} output", None)]
    n = len(samples["bev"])
    fig, axes = plt.subplots(n, len(cols), figsize=(1.7 * len(cols), 1.8 * n), squeeze=False)
    for i in range(n):
        imgs = [samples["rgb"][i].transpose(1, 2, 0) if "rgb" in samples else ch.to_rgb(samples["bev"][i])]
        if "rec" in out:
            imgs.append((torch.sigmoid(out["rec"][i].float()).cpu().numpy().transpose(1, 2, 0) * 255).astype(np.uint8))
        imgs.append(samples["route"][i])
        for h in ("plan", "pred"):
            if h in out:
                imgs += [samples[h][i], (torch.sigmoid(out[h][i, 0].float()).cpu().numpy() * 255).astype(np.uint8)]
        for j, (name, _) in enumerate(cols):
            ax = axes[i, j]
            img = imgs[j]
            if img is not None:
                ax.imshow(img, cmap=None if img.ndim == 3 else "gray", vmin=0, vmax=255, interpolation="nearest")
            ax.set_xticks([])
            ax.set_yticks([])
            if i == 0:
                ax.set_title(name, fontsize=7)
    if title:
        fig.suptitle(title, fontsize=8)
    fig.tight_layout()
    with replacing(path) as tmp:
        fig.savefig(tmp, dpi=80)
    plt.close(fig)


# --------------------------------------------------------------------------------------
# Benchmark
# --------------------------------------------------------------------------------------


def bench(data_dir=None, steps: int = 60, profile: str = "cpu", block: int = 10, device: str = "cpu",
          config: VAEConfig | None = None, encoder_reps: int = 40) -> dict:
    """Speed figures of the VAE (cpu profile by default), medians over repeated blocks.

    train_img_per_s_loader: optimisation steps fed by the real loader (read, gather, uint8->float);
    train_img_per_s_memory: the same steps on one batch already on the device as float tensors
    (blocks of the two are interleaved, so machine load hits both alike); loader_over_compute:
    median of the per-pair ratios; encoder_ms_b1 / _b16: frozen encoder forward (eval, no grad,
    fp32 input from uint8) at batch 1 and 16; inference_encoder_ms_*: the same encoder as
    :func:`training.models.for_inference` makes it (what the DQN's frozen representation runs),
    timed interleaved with it; eager_over_inference_*: median of the per-pair ratios. ``data_dir`` None: a temporary synthetic dataset.
    """
    cfg = config or make_config(profile, device=device, progress=False)
    tmp = None
    threads_before = torch.get_num_threads()
    if data_dir is None:
        from .synthetic import write_synthetic_dataset
        tmp = tempfile.TemporaryDirectory(prefix="vae-bench-")
        data_dir = write_synthetic_dataset(Path(tmp.name) / "ds", episodes=16, frames_per_episode=64, shards=2)
    try:
        dev = resolve_device(cfg.device)
        if cfg.threads > 0:
            torch.set_num_threads(cfg.threads)
        torch.manual_seed(cfg.seed)
        keys = keys_for_heads(cfg.heads)
        ds = BEVDataset(data_dir, keys=keys)
        train_eps, _ = split_episodes(ds.episodes, cfg.val_fraction, cfg.split_seed, cfg.fraction)
        loader = make_loader(ds, ds.frame_indices(train_eps), keys, cfg.batch_size, cfg.seed, cfg.loader,
                             cfg.memory_limit_gb, cfg.block_frames, cfg.buffer_blocks)
        run = _Run(cfg, len(ch.CHANNELS), ds.height, ds.width, dev)

        def batches():
            e = 0
            while True:
                yield from loader.epoch(e)
                e += 1

        it = batches()
        first = next(it)
        xm, tm = run.tensors(first)

        def sync():
            if dev.type == "cuda":
                torch.cuda.synchronize(dev)

        for _ in range(3):                 # warm-up (allocator, oneDNN primitive cache)
            run.step(xm, tm, 0)
        rates_l, rates_m, ratios = [], [], []
        nblocks = max(1, steps // (2 * block))
        for _ in range(nblocks):
            sync()
            t0 = time.perf_counter()
            for _ in range(block):
                x, t = run.tensors(next(it))
                loss, _ = run.step(x, t, 0)
            loss.item()
            sync()
            rl = block * cfg.batch_size / (time.perf_counter() - t0)
            t0 = time.perf_counter()
            for _ in range(block):
                loss, _ = run.step(xm, tm, 0)
            loss.item()
            sync()
            rm = block * cfg.batch_size / (time.perf_counter() - t0)
            rates_l.append(rl)
            rates_m.append(rm)
            ratios.append(rl / rm)
        loader.close()
        # the encoder as load_encoder() returns it: fp32, default memory format, eval, no grad
        enc = Encoder(len(ch.CHANNELS), cfg.latent_dim, cfg.channels, ds.height, ds.width, pool=cfg.pool).to(dev)
        enc.load_state_dict({k: v.contiguous() for k, v in run.model.encoder.state_dict().items()})
        enc.eval().requires_grad_(False)
        fast = for_inference(enc)   # what FrozenRepresentation runs: BN folded, channels-last
        ms, ms_fast, speedup = {}, {}, {}

        def forward(net, channels_last: bool):
            x = xb.to(dev).float().mul_(1 / 255)
            net(x.contiguous(memory_format=torch.channels_last) if channels_last else x)

        with torch.no_grad():
            for b in (1, 16):
                xb = torch.from_numpy(np.ascontiguousarray(first["bev"][:b]))
                for _ in range(5):
                    forward(enc, False)
                    forward(fast, True)
                times, times_fast = [], []
                for _ in range(encoder_reps):   # interleaved: machine load hits both alike
                    for net, cl, out in ((enc, False, times), (fast, True, times_fast)):
                        sync()
                        t0 = time.perf_counter()
                        forward(net, cl)
                        sync()
                        out.append((time.perf_counter() - t0) * 1000)
                ms[b], ms_fast[b] = statistics.median(times), statistics.median(times_fast)
                speedup[b] = statistics.median([a / f for a, f in zip(times, times_fast)])
        return {"profile": cfg.profile, "channels": cfg.channels, "batch_size": cfg.batch_size,
                "device": str(dev), "bf16": run.bf16, "channels_last": run.channels_last, "loader": loader.kind,
                "threads": torch.get_num_threads(), "parameters": count_parameters(run.model),
                "dataset": "synthetic" if tmp is not None else str(data_dir),
                "train_img_per_s_loader": statistics.median(rates_l),
                "train_img_per_s_memory": statistics.median(rates_m),
                "loader_over_compute": statistics.median(ratios),
                "encoder_ms_b1": ms[1], "encoder_ms_b16": ms[16],
                "inference_encoder_ms_b1": ms_fast[1], "inference_encoder_ms_b16": ms_fast[16],
                "eager_over_inference_b1": speedup[1], "eager_over_inference_b16": speedup[16], "blocks": nblocks, "block_steps": block}
    finally:
        torch.set_num_threads(threads_before)
        if tmp is not None:
            tmp.cleanup()


# --------------------------------------------------------------------------------------
# Command line
# --------------------------------------------------------------------------------------


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m training.vae", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog="Any VAEConfig field can be set with --set FIELD=VALUE (YAML value).")
    p.add_argument("--data", help="dataset directory (manifest.json + shards)")
    p.add_argument("--out", help="run directory, e.g. runs/vae/NAME (resumed if it holds checkpoint.pt)")
    p.add_argument("--profile", choices=sorted(PROFILES), default=None,
                   help="cpu (reduced, default for new runs) or paper (ResNet-18 width 64, for a GPU)")
    p.add_argument("--config", help="YAML file of VAEConfig fields (applied after the profile)")
    p.add_argument("--heads", help="rec | rec,plan | rec,pred | rec,plan,pred")
    p.add_argument("--fraction", type=float, help="share of training episodes: 1.0, 0.5, 0.25")
    p.add_argument("--device", help="auto | cpu | cuda[:N]")
    p.add_argument("--epochs", type=int)
    p.add_argument("--max-steps", type=int)
    p.add_argument("--batch-size", type=int)
    p.add_argument("--lr", type=float)
    p.add_argument("--channels", type=int, help="encoder/decoder base width")
    p.add_argument("--latent-dim", type=int)
    p.add_argument("--seed", type=int)
    p.add_argument("--loader", choices=["auto", "memory", "stream"])
    p.add_argument("--set", action="append", metavar="FIELD=VALUE", help="override any config field")
    p.add_argument("--resume", action="store_true", help="require and continue OUT/checkpoint.pt")
    p.add_argument("--no-progress", action="store_true", help="no tqdm bars")
    p.add_argument("--bench", action="store_true", help="print speed figures as JSON and exit")
    p.add_argument("--bench-steps", type=int, default=60)
    a = p.parse_args(argv)
    try:
        over = parse_sets(a.set)
        for name in ("heads", "fraction", "device", "epochs", "max_steps", "batch_size", "lr", "channels",
                     "latent_dim", "seed", "loader", "data"):
            v = getattr(a, name)
            if v is not None:
                over[name] = [h.strip() for h in v.split(",") if h.strip()] if name == "heads" else v
        if a.no_progress:
            over["progress"] = False
        if a.bench:
            cfg = make_config(a.profile, a.config, **{k: v for k, v in over.items() if k != "data"})
            print(json.dumps(bench(a.data, steps=a.bench_steps, config=cfg), indent=1))
            return 0
        if not a.out:
            p.error("--out is required")
        ck_path = Path(a.out) / "checkpoint.pt"
        if ck_path.is_file() and a.profile is None and a.config is None:
            # resuming without restating the settings: start from the checkpoint's configuration
            base = checkpoint_config(load_checkpoint(ck_path), ck_path)
            cfg = merge(base, over)
        else:
            cfg = make_config(a.profile, a.config, **over)
        summary = train(cfg, a.out, resume=True if a.resume else None)
    except (ConfigError, DatasetError, FileNotFoundError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(json.dumps(summary, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
