"""Issue 11: how high can the prediction head's IoU go at all on this dataset and budget?

A deterministic U-Net (no latent bottleneck, skip connections at every scale) maps the 11-channel BEV straight to
the 2 s prediction mask, trained like the CPU-profile VAE: the same dataset and episode split, batch 64, Adam lr 1e-3
with the same cosine schedule, 8 epochs, plain per-pixel BCE; validation IoU of logit > 0 pooled over the same
1,024 evenly spaced validation frames after each epoch. If this model, which is free of the VAE's 20-d bottleneck,
stays below an IoU of 0.70, the bar is above what one frame of this BEV tells about the traffic in 2 s.

    python experiments/pred_unet_bound.py --out runs/exp11/unet [--width 16] [--seed 0]

Writes OUT/val.csv (epoch, step, pred_iou, pred_nll, seconds) and OUT/summary.json.
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import time
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from training.data import BEVDataset, MemoryLoader, evenly_spaced, split_episodes
from training.vae.config import make_config


def block(cin, cout):
    return nn.Sequential(nn.Conv2d(cin, cout, 3, 1, 1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True),
                         nn.Conv2d(cout, cout, 3, 1, 1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True))


class UNet(nn.Module):
    """64x64 -> 8x8 and back, widths w, 2w, 4w, 8w, skip connections at each scale; 1 output logit per pixel."""

    def __init__(self, cin: int = 11, w: int = 16):
        super().__init__()
        ws = [w, 2 * w, 4 * w, 8 * w]
        self.down = nn.ModuleList([block(cin, ws[0])] + [block(ws[i], ws[i + 1]) for i in range(3)])
        self.up = nn.ModuleList([block(ws[i + 1] + ws[i], ws[i]) for i in reversed(range(3))])
        self.out = nn.Conv2d(ws[0], 1, 1)
        nn.init.constant_(self.out.bias, -3.0)   # as the VAE's pred head: start at a sparse mask

    def forward(self, x):
        skips = []
        for i, d in enumerate(self.down):
            x = d(x if i == 0 else F.max_pool2d(x, 2))
            skips.append(x)
        for u, s in zip(self.up, reversed(skips[:-1])):
            x = u(torch.cat([F.interpolate(x, scale_factor=2.0, mode="nearest"), s], 1))
        return self.out(x)


def tensors(batch):
    x = torch.from_numpy(np.ascontiguousarray(batch["bev"])).float().mul_(1 / 255)
    y = torch.from_numpy(np.ascontiguousarray(batch["pred"])).float().mul_(1 / 255)[:, None]
    return x, y


@torch.no_grad()
def validate(model, val, bs=128):
    model.eval()
    inter = union = nll = 0.0
    n = len(val["bev"])
    for a in range(0, n, bs):
        x, y = tensors({k: v[a:a + bs] for k, v in val.items()})
        logits = model(x)
        nll += float(F.binary_cross_entropy_with_logits(logits, y, reduction="sum"))
        p, t = logits > 0, y > 0.5
        inter += float((p & t).sum())
        union += float((p | t).sum())
    return inter / max(union, 1.0), nll / n


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", default="runs/cpu/data")
    ap.add_argument("--out", required=True)
    ap.add_argument("--width", type=int, default=16)
    ap.add_argument("--epochs", type=int, default=8)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=1)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    torch.manual_seed(a.seed)
    cfg = make_config("cpu", data=a.data)         # the VAE's split, batch, lr and schedule
    ds = BEVDataset(a.data, keys=("bev", "pred"))
    train_eps, val_eps = split_episodes(ds.episodes, cfg.val_fraction, cfg.split_seed, cfg.fraction)
    val = ds.read(evenly_spaced(ds.frame_indices(val_eps), cfg.val_max_frames), ("bev", "pred"))
    loader = MemoryLoader(ds, ds.frame_indices(train_eps), ("bev", "pred"), cfg.batch_size, a.seed)
    model = UNet(w=a.width)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    total = a.epochs * loader.steps_per_epoch
    lo = cfg.lr * cfg.lr_min_ratio
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    rows, step, t0 = [], 0, time.time()
    for epoch in range(a.epochs):
        model.train()
        for batch in loader.epoch(epoch):
            for g in opt.param_groups:
                g["lr"] = lo + 0.5 * (cfg.lr - lo) * (1 + math.cos(math.pi * min(1.0, step / (total - 1))))
            x, y = tensors(batch)
            loss = F.binary_cross_entropy_with_logits(model(x), y, reduction="sum") / len(x)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            step += 1
        iou, nll = validate(model, val)
        rows.append({"epoch": epoch + 1, "step": step, "pred_iou": round(iou, 4), "pred_nll": round(nll, 2),
                     "seconds": round(time.time() - t0, 1)})
        print(rows[-1], flush=True)
        with (out / "val.csv").open("w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(rows[0]))
            w.writeheader()
            w.writerows(rows)
    params = sum(p.numel() for p in model.parameters())
    (out / "summary.json").write_text(json.dumps({"width": a.width, "seed": a.seed, "parameters": params,
                                                  "epochs": a.epochs, "steps": step, "val_frames": len(val["bev"]),
                                                  "rows": rows}, indent=1))


if __name__ == "__main__":
    main()
