"""Multi-head VAE of the paper (Kargar & Kyrki, §IV-B, §V-B): ResNet-18 encoder, mirrored decoders.

Architecture
------------
* **Encoder** ``q(z|x)``: ResNet-18 (BasicBlock, layers [2, 2, 2, 2]) whose first convolution
  takes the 11-channel BEV (7x7 stride 2, then 3x3 max-pool stride 2, as in ResNet-18).
  Stage widths are ``c, 2c, 4c, 8c`` with ``c = channels`` (64 = the paper's ResNet-18, whose
  pooled feature is 512-d). Global average pooling gives the ``8c`` feature; two fully
  connected layers map it to ``mu`` and ``log sigma^2`` of a ``latent_dim``-d Gaussian
  (20 in the paper). ``z = mu + sigma * eps`` (reparameterisation).
* **Decoder heads** ``p(.|z)``, one per configured head, same structure, separate weights:
  a fully connected layer maps ``z`` to an ``8c x H/32 x W/32`` map (2x2 at 64 px), then
  ResNet-18 "in inverse order": four stages of two residual blocks each (``8c -> 4c -> 2c ->
  c``), the second block of the first three stages up-sampling x2 (nearest neighbour + 3x3
  convolution, 1x1 convolution on the up-sampled shortcut), then two x2 up-sampling
  convolutions that mirror the stem (max-pool and strided 7x7 conv) back to ``H x W``.
  Outputs are **logits**: ``rec`` 3 channels (RGB), ``plan`` 1, ``pred`` 1.
* Input height and width must be multiples of 32 (64 by default; 128 and 256 work).

Loss (paper eq. 7)
------------------
``L = w_rec * NLL(rgb) + w_plan * NLL(plan) + w_pred * NLL(pred) + w_kl * KL(q(z|x) || N(0, I))``
with weights from ``training.vae.config.LOSS_PRESETS`` (the paper's 1, 1, 50, 50 under ``loss: paper``).
Only configured heads contribute. ``pos_weight`` optionally weighs the positive pixels of the
plan / pred masks in the optimised total (the returned terms stay the plain NLL).

* plan and pred masks (stored 0/255) are targets in {0, 1} under a per-pixel **Bernoulli**
  likelihood: ``NLL = binary_cross_entropy_with_logits``.
* RGB (stored 0..255) is scaled to [0, 1]. ``rec_likelihood='bce'`` (default) uses the same
  per-pixel Bernoulli cross-entropy on the soft targets (its minimum is the targets' entropy,
  not 0: grey road pixels cost ~0.58 nats even when reconstructed exactly);
  ``rec_likelihood='mse'`` is a Gaussian with fixed variance 1/2 on ``sigmoid(logits)``,
  i.e. squared error.
* Normalisation (``reduction``): ``'sum'`` (default) sums each term over the pixels (and
  channels) of an image, which is the image's negative log-likelihood as in the ELBO, and
  averages over the batch; ``'mean'`` averages over pixels as well (then the KL weight must be
  much smaller: 50 would collapse the posterior). The KL term is always
  ``0.5 * sum_j (mu_j^2 + sigma_j^2 - log sigma_j^2 - 1)`` summed over the latent dimensions
  and averaged over the batch, so ``w_kl`` is the beta of a beta-VAE when ``reduction='sum'``.
"""
from __future__ import annotations

import copy

import torch
import torch.nn.functional as F
from torch import nn
from torch.nn.utils.fusion import fuse_conv_bn_eval

HEADS = ("rec", "plan", "pred")
HEAD_CHANNELS = {"rec": 3, "plan": 1, "pred": 1}
# Initial output bias (logit of a typical pixel mean: dark RGB, sparse masks) so training
# does not start with large cross-entropies on the mostly empty targets.
HEAD_BIAS = {"rec": -1.5, "plan": -4.0, "pred": -3.0}
ALLOWED_HEADS = ({"rec"}, {"rec", "plan"}, {"rec", "pred"}, {"rec", "plan", "pred"})


POOLS = ("avg", "flatten")
"""How the encoder turns its last feature map into the vector fc_mu / fc_logvar read (see Encoder)."""
DECODER_STARTS = (32, 16, 8)
"""Strides of the first decoder map the latent's linear layer may write (see Decoder)."""
DECODERS = ("resnet", "broadcast")
"""Decoder kinds: the mirrored ResNet-18 (Decoder, the paper) or the spatial-broadcast one (BroadcastDecoder)."""


def check_heads(heads) -> tuple[str, ...]:
    """Canonical tuple (in HEADS order) of a head set; ValueError unless it is one of the paper's."""
    hs = set(heads)
    if hs not in ALLOWED_HEADS:
        raise ValueError(f"heads {sorted(hs)} not supported: choose one of "
                         f"{[','.join(h for h in HEADS if h in a) for a in ALLOWED_HEADS]}")
    return tuple(h for h in HEADS if h in hs)


class BasicBlock(nn.Module):
    """ResNet BasicBlock: two 3x3 convs, identity or 1x1-conv shortcut."""

    def __init__(self, cin: int, cout: int, stride: int = 1):
        super().__init__()
        self.conv1 = nn.Conv2d(cin, cout, 3, stride, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(cout)
        self.conv2 = nn.Conv2d(cout, cout, 3, 1, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(cout)
        self.shortcut = None
        if stride != 1 or cin != cout:
            self.shortcut = nn.Sequential(nn.Conv2d(cin, cout, 1, stride, bias=False), nn.BatchNorm2d(cout))

    def forward(self, x):
        out = F.relu(self.bn1(self.conv1(x)), inplace=True)
        out = self.bn2(self.conv2(out))
        idn = x if self.shortcut is None else self.shortcut(x)
        return F.relu(out + idn, inplace=True)


class UpBlock(nn.Module):
    """Mirror of BasicBlock: optional x2 nearest up-sampling, two 3x3 convs, shortcut."""

    def __init__(self, cin: int, cout: int, up: bool = False):
        super().__init__()
        self.up = up
        self.conv1 = nn.Conv2d(cin, cout, 3, 1, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(cout)
        self.conv2 = nn.Conv2d(cout, cout, 3, 1, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(cout)
        self.shortcut = None
        if up or cin != cout:
            self.shortcut = nn.Sequential(nn.Conv2d(cin, cout, 1, bias=False), nn.BatchNorm2d(cout))

    def forward(self, x):
        if self.up:
            x = F.interpolate(x, scale_factor=2.0, mode="nearest")
        out = F.relu(self.bn1(self.conv1(x)), inplace=True)
        out = self.bn2(self.conv2(out))
        idn = x if self.shortcut is None else self.shortcut(x)
        return F.relu(out + idn, inplace=True)


def _check_hw(height: int, width: int):
    if height % 32 or width % 32 or height <= 0 or width <= 0:
        raise ValueError(f"input size {height}x{width}: height and width must be positive multiples of 32")


class Encoder(nn.Module):
    """ResNet-18 encoder: (N, in_channels, H, W) float in [0, 1] -> (mu, logvar), each (N, latent_dim)."""

    def __init__(self, in_channels: int = 11, latent_dim: int = 20, channels: int = 64,
                 height: int = 64, width: int = 64, blocks=(2, 2, 2, 2), pool: str = "avg"):
        super().__init__()
        _check_hw(height, width)
        if pool not in POOLS:
            raise ValueError(f"pool must be one of {POOLS}, got {pool!r}")
        self.in_channels, self.latent_dim, self.height, self.width = in_channels, latent_dim, height, width
        self.pool = pool
        c = channels
        self.stem = nn.Sequential(nn.Conv2d(in_channels, c, 7, 2, 3, bias=False), nn.BatchNorm2d(c),
                                  nn.ReLU(inplace=True), nn.MaxPool2d(3, 2, 1))
        widths = [c, 2 * c, 4 * c, 8 * c]
        layers, cin = [], c
        for i, (w, n) in enumerate(zip(widths, blocks)):
            stride = 1 if i == 0 else 2
            layers.append(nn.Sequential(*[BasicBlock(cin if k == 0 else w, w, stride if k == 0 else 1) for k in range(n)]))
            cin = w
        self.layers = nn.Sequential(*layers)
        # 'avg': ResNet's global average pool (8c features; where a vehicle is survives only through padding
        # effects); 'flatten': the (8c, H/32, W/32) map flattened, which keeps the coarse position.
        self.feature_dim = widths[-1] * (1 if pool == "avg" else (height // 32) * (width // 32))
        self.fc_mu = nn.Linear(self.feature_dim, latent_dim)
        self.fc_logvar = nn.Linear(self.feature_dim, latent_dim)
        _init(self)

    def features(self, x):
        h = self.layers(self.stem(x))
        return torch.flatten(F.adaptive_avg_pool2d(h, 1) if self.pool == "avg" else h, 1)

    def forward(self, x):
        if x.dim() != 4 or x.shape[1] != self.in_channels:
            raise ValueError(f"encoder expects (N, {self.in_channels}, H, W) input, got {tuple(x.shape)}")
        h = self.features(x).float()
        with torch.autocast(device_type=h.device.type, enabled=False):   # the latent heads stay fp32
            return self.fc_mu(h), self.fc_logvar(h)


class Decoder(nn.Module):
    """Mirrored ResNet-18 decoder: (N, latent_dim) -> (N, out_channels, H, W) logits.

    ``start``: the stride (32, 16 or 8) of the map the first linear layer writes: H/32 x W/32 mirrors the
    encoder; at 16 or 8 the linear layer places features at a finer grid and the first one or two stages
    keep that size instead of up-sampling (more FLOPs, same stages and widths).
    """

    def __init__(self, out_channels: int, latent_dim: int = 20, channels: int = 64,
                 height: int = 64, width: int = 64, blocks=(2, 2, 2, 2), start: int = 32):
        super().__init__()
        _check_hw(height, width)
        if start not in DECODER_STARTS:
            raise ValueError(f"decoder start must be one of {DECODER_STARTS}, got {start!r}")
        c = channels
        self.c0, self.h0, self.w0 = 8 * c, height // start, width // start
        self.fc = nn.Linear(latent_dim, self.c0 * self.h0 * self.w0)
        self.bn0 = nn.BatchNorm2d(self.c0)
        widths = [8 * c, 4 * c, 2 * c, c]        # stage i ends at widths[i+1] (last stays c)
        keep = DECODER_STARTS.index(start)       # leading stages that keep their size (0 at H/32, 2 at H/8)
        layers = []
        for i, n in enumerate(reversed(blocks)):
            w = widths[i]
            w_out = widths[i + 1] if i + 1 < len(widths) else c
            up = keep <= i < len(widths) - 1       # up to H/4 by the third stage; the last stage keeps H/4
            stage = [UpBlock(w, w) for _ in range(n - 1)] + [UpBlock(w, w_out, up=up)]
            layers.append(nn.Sequential(*stage))
        self.layers = nn.Sequential(*layers)
        # mirror of the stem: max-pool (H/4 -> H/2) and strided conv (H/2 -> H)
        self.up1 = nn.Sequential(nn.Upsample(scale_factor=2.0, mode="nearest"), nn.Conv2d(c, c, 3, 1, 1, bias=False),
                                 nn.BatchNorm2d(c), nn.ReLU(inplace=True))
        self.up2 = nn.Sequential(nn.Upsample(scale_factor=2.0, mode="nearest"), nn.Conv2d(c, out_channels, 3, 1, 1))
        _init(self)

    def forward(self, z):
        h = self.fc(z).view(z.shape[0], self.c0, self.h0, self.w0)
        h = F.relu(self.bn0(h), inplace=True)
        return self.up2(self.up1(self.layers(h)))


class BroadcastDecoder(nn.Module):
    """Spatial-broadcast decoder (Watters et al. 2019): (N, latent_dim) -> (N, out_channels, H, W) logits.

    z is tiled over an H/8 x W/8 grid and concatenated with two coordinate channels (column and row,
    each in [-1, 1], image axes), so the convolutions read *where* from the grid and *what* from z
    instead of drawing positions out of a linear layer. Residual stages at H/8 (4c) and H/4 (2c, c),
    then the stem mirror of `Decoder` (H/4 -> H/2 -> H).
    """

    def __init__(self, out_channels: int, latent_dim: int = 20, channels: int = 64,
                 height: int = 64, width: int = 64):
        super().__init__()
        _check_hw(height, width)
        c = channels
        h8, w8 = height // 8, width // 8
        ys = torch.linspace(-1.0, 1.0, h8).view(1, 1, h8, 1).expand(1, 1, h8, w8)
        xs = torch.linspace(-1.0, 1.0, w8).view(1, 1, 1, w8).expand(1, 1, h8, w8)
        self.register_buffer("grid", torch.cat([xs, ys], 1).contiguous(), persistent=False)
        self.inp = nn.Sequential(nn.Conv2d(latent_dim + 2, 4 * c, 1, bias=False), nn.BatchNorm2d(4 * c),
                                 nn.ReLU(inplace=True))
        self.layers = nn.Sequential(UpBlock(4 * c, 4 * c), UpBlock(4 * c, 2 * c, up=True),
                                    UpBlock(2 * c, c), UpBlock(c, c))
        self.up1 = nn.Sequential(nn.Upsample(scale_factor=2.0, mode="nearest"), nn.Conv2d(c, c, 3, 1, 1, bias=False),
                                 nn.BatchNorm2d(c), nn.ReLU(inplace=True))
        self.up2 = nn.Sequential(nn.Upsample(scale_factor=2.0, mode="nearest"), nn.Conv2d(c, out_channels, 3, 1, 1))
        _init(self)

    def forward(self, z):
        n, (h8, w8) = z.shape[0], self.grid.shape[-2:]
        tiled = z.view(n, -1, 1, 1).expand(n, z.shape[1], h8, w8)
        h = self.inp(torch.cat([tiled, self.grid.to(z.dtype).expand(n, -1, -1, -1)], 1))
        return self.up2(self.up1(self.layers(h)))


def _init(module: nn.Module):
    for m in module.modules():
        if isinstance(m, nn.Conv2d):
            nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
        elif isinstance(m, nn.BatchNorm2d):
            nn.init.ones_(m.weight)
            nn.init.zeros_(m.bias)
    # zero-init the last BN of each residual branch (start as identity; standard ResNet trick)
    for m in module.modules():
        if isinstance(m, (BasicBlock, UpBlock)):
            nn.init.zeros_(m.bn2.weight)


class MultiHeadVAE(nn.Module):
    """Encoder + one decoder per head in ``heads`` (a paper ablation: rec / rec+plan / rec+pred / all)."""

    def __init__(self, heads=HEADS, in_channels: int = 11, latent_dim: int = 20, channels: int = 64,
                 height: int = 64, width: int = 64, pool: str = "avg", decoder_start: int = 32,
                 decoder: str = "resnet"):
        super().__init__()
        self.heads = check_heads(heads)
        if decoder not in DECODERS:
            raise ValueError(f"decoder must be one of {DECODERS}, got {decoder!r}")
        self.encoder = Encoder(in_channels, latent_dim, channels, height, width, pool=pool)

        def make(h):
            if decoder == "broadcast":
                return BroadcastDecoder(HEAD_CHANNELS[h], latent_dim, channels, height, width)
            return Decoder(HEAD_CHANNELS[h], latent_dim, channels, height, width, start=decoder_start)

        self.decoders = nn.ModuleDict({h: make(h) for h in self.heads})
        for h, dec in self.decoders.items():
            last = dec.up2[-1]
            nn.init.normal_(last.weight, std=1e-3)
            nn.init.constant_(last.bias, HEAD_BIAS[h])

    def forward(self, x, sample: bool = True, generator: torch.Generator | None = None) -> dict:
        """x: float (N, C, H, W) in [0, 1]. Returns mu, logvar, z and one logits tensor per head."""
        mu, logvar = self.encoder(x)
        if sample:
            eps = torch.randn(mu.shape, dtype=mu.dtype, device=mu.device, generator=generator)
            z = mu + torch.exp(0.5 * logvar) * eps
        else:
            z = mu
        out = {"mu": mu, "logvar": logvar, "z": z}
        for h, dec in self.decoders.items():
            out[h] = dec(z)
        return out


def for_inference(module: nn.Module) -> nn.Module:
    """A frozen copy of an Encoder / Decoder for fast inference: eval mode, every BatchNorm2d that
    follows a Conv2d folded into the convolution's weights and bias, parameters in channels-last
    memory order. Same outputs to float rounding (~1e-5 on logits); 25-30 % less time per image
    on one CPU thread at 64x64 (``make bench``, section ``vae``). Not for training."""
    m = copy.deepcopy(module).eval()
    for sub in list(m.modules()):
        if isinstance(sub, (BasicBlock, UpBlock)):
            for c, b in (("conv1", "bn1"), ("conv2", "bn2")):
                setattr(sub, c, fuse_conv_bn_eval(getattr(sub, c), getattr(sub, b)))
                setattr(sub, b, nn.Identity())
        elif isinstance(sub, nn.Sequential):
            for i in range(len(sub) - 1):
                if isinstance(sub[i], nn.Conv2d) and isinstance(sub[i + 1], nn.BatchNorm2d):
                    sub[i], sub[i + 1] = fuse_conv_bn_eval(sub[i], sub[i + 1]), nn.Identity()
    for p in m.parameters():
        p.requires_grad_(False)
    return m.to(memory_format=torch.channels_last)


def kl_per_dim(mu, logvar):
    """KL(N(mu, sigma^2) || N(0, 1)) per latent dimension, averaged over the batch: (latent_dim,)."""
    mu, logvar = mu.float(), logvar.float()
    return (0.5 * (mu.pow(2) + logvar.exp() - logvar - 1.0)).mean(0)


def vae_loss(out: dict, targets: dict, weights: dict, rec_likelihood: str = "bce",
             reduction: str = "sum", kl_weight_scale: float = 1.0, pos_weight: dict | None = None,
             rec_pixel_weight=None):
    """Paper eq. 7. ``targets``: float tensors in [0, 1] ('rec' (N,3,H,W), 'plan'/'pred' (N,1,H,W)).

    ``weights`` maps 'rec', 'plan', 'pred', 'kl' to w1..w4. Returns ``(total, terms)``; ``terms``
    holds the unweighted NLL of each configured head and 'kl' (detached floats are the
    caller's business). ``kl_weight_scale`` multiplies w4 (KL warm-up). ``pos_weight`` maps
    'plan' / 'pred' to a weight of the cross-entropy of that mask's positive pixels in the
    optimised total (absent or 1 = the plain NLL of eq. 7); ``rec_pixel_weight`` (N, 1, H, W) weighs
    the colour reconstruction's pixels in the optimised total (None = all 1); ``terms`` always
    report the plain NLL.
    """
    if reduction not in ("sum", "mean"):
        raise ValueError(f"reduction must be 'sum' or 'mean', got {reduction!r}")
    terms, optimised = {}, {}
    for h in HEADS:
        if h not in out:
            continue
        logits = out[h].float()
        y = targets[h]
        if h == "rec" and rec_likelihood == "mse":
            per = (torch.sigmoid(logits) - y).pow(2)
        elif h == "rec" and rec_likelihood != "bce":
            raise ValueError(f"rec_likelihood must be 'bce' or 'mse', got {rec_likelihood!r}")
        else:
            per = F.binary_cross_entropy_with_logits(logits, y, reduction="none")
        terms[h] = _reduce(per, reduction)
        pw = (pos_weight or {}).get(h, 1.0) if h != "rec" else 1.0
        if h == "rec" and rec_pixel_weight is not None:
            optimised[h] = terms[h] + _reduce(per * (rec_pixel_weight.float() - 1.0), reduction)
        elif pw != 1.0:
            # BCE with the positive pixels weighted: NLL + (w - 1) * y * softplus(-logits)
            optimised[h] = terms[h] + (pw - 1.0) * _reduce(y * F.softplus(-logits), reduction)
        else:
            optimised[h] = terms[h]
    terms["kl"] = kl_per_dim(out["mu"], out["logvar"]).sum()
    total = sum(weights[k] * v for k, v in optimised.items()) + weights["kl"] * kl_weight_scale * terms["kl"]
    return total, terms


def _reduce(per, reduction: str):
    """Per-pixel values (N, ...) -> batch mean of the per-image sum ('sum') or per-image mean ('mean')."""
    return (per.flatten(1).sum(1) if reduction == "sum" else per.flatten(1).mean(1)).mean()


def count_parameters(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())
