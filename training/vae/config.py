"""The VAE's settings: :class:`VAEConfig` (one docstring per field), its loss presets and profiles.

Precedence (:func:`make_config`): dataclass defaults (= the paper profile) < profile overrides
(:data:`PROFILES`) < a YAML file < keyword overrides. :func:`stored_config` reads the config stored
in a checkpoint written before loss presets existed.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

from sumo_bev.config import ConfigError, checker, from_dict, load_yaml

from .model import DECODER_STARTS, DECODERS, POOLS, check_heads


# Named loss settings (``loss: NAME`` starts from one; fields given beside it still override).
LOSS_PRESETS: dict[str, dict] = {
    # Paper eq. 7: weights 1 / 1 / 50 / 50, every term the plain NLL summed over an image's pixels.
    "paper": {"w_rec": 1.0, "w_plan": 1.0, "w_pred": 50.0, "w_kl": 50.0, "plan_pos_weight": 1.0,
              "pred_pos_weight": 1.0, "pos_weight_decay_steps": 0},
    # Under "paper" the plan head can predict an empty mask for many epochs (0.7 % of its pixels
    # are path; measured: IoU 0 for all 8 epochs of the CPU profile in 3 seeds). Here the KL weight
    # is 10 instead of 50 (a wider bottleneck) and the positive mask pixels weigh 4x (plan) and 2x
    # (pred) for the first 2 steps only, decaying to the plain NLL: the setting the 3-seed
    # measurements ran with (docs/vae.md, docs/results/vae-heads.md).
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


def stored_config(ck_cfg: dict) -> dict:
    """A checkpoint's config dict; one written before loss presets existed was trained with the paper loss."""
    if "loss" in ck_cfg:
        return ck_cfg
    return {**LOSS_PRESETS["paper"], **ck_cfg, "loss": "paper"}
