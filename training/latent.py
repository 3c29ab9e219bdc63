"""The paper's Fig. 9: what the latent space holds.

    python -m training.latent --checkpoint runs/vae/rec_plan_pred/vae.pt --data data/bev [--out DIR]

Writes into ``--out`` (default: the checkpoint's folder):
* ``latent_violin.png``: a violin per latent dimension of mu_i over (up to ``--frames``)
  training frames (the episode split of the checkpoint's config, so no validation frame);
* ``latent_traversal.png``: for each dimension i, the decoding of every head the VAE has
  (rec as RGB, plan and pred masks) at mu_i + k * sigma_i, k in {-2, -1, 0, 1, 2}, where the
  other dimensions stay at a reference frame's mu and sigma_i is the spread of mu_i over
  the frames (the paper's "mu_i +- sigma_i" traversal);
* ``latent_stats.json``: per-dimension mean and std of mu, KL per dimension, active units.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch


@torch.no_grad()
def latent_stats(model, data_dir, cfg, frames: int = 4000, batch: int = 128, seed: int = 0):
    """mu and logvar (N, d) of up to `frames` evenly spaced training frames, and one reference BEV."""
    from sumo_bev.channels import INDEX
    from training.data import BEVDataset, evenly_spaced, split_episodes

    ds = BEVDataset(data_dir, keys=("bev",))
    train_eps, _ = split_episodes(ds.episodes, cfg.val_fraction, cfg.split_seed, cfg.fraction)
    idx = evenly_spaced(ds.frame_indices(train_eps), frames)
    mus, lvs = [], []
    dev = next(model.parameters()).device
    busy = [INDEX[c] for c in ("vehicles", "tl_green", "tl_yellow", "tl_red")]
    ref, ref_score = None, -1.0
    for a in range(0, len(idx), batch):
        bev = ds.read(idx[a:a + batch], ("bev",))["bev"]
        score = bev[:, busy].reshape(len(bev), -1).mean(1)  # reference: the busiest frame (traffic, signals)
        if score.max() > ref_score:
            ref_score, ref = float(score.max()), bev[int(score.argmax())][None]
        mu, lv = model.encoder(torch.as_tensor(bev).to(dev).float() / 255.0)
        mus.append(mu.float().cpu().numpy())
        lvs.append(lv.float().cpu().numpy())
    return np.concatenate(mus), np.concatenate(lvs), ref


def _save(fig, path: Path):
    from sumo_bev.atomic import replacing

    with replacing(path) as tmp:
        fig.savefig(tmp, dpi=110)


@torch.no_grad()
def make_figures(checkpoint, data_dir, out_dir=None, frames: int = 4000, steps=(-2, -1, 0, 1, 2), device="cpu") -> dict:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from sumo_bev.channels import INDEX

    from training.vae.checkpoint import load_vae

    model, cfg, _ = load_vae(checkpoint, device)
    out = Path(out_dir or Path(checkpoint).parent)
    out.mkdir(parents=True, exist_ok=True)
    mu, logvar, ref = latent_stats(model, data_dir, cfg, frames)
    d = mu.shape[1]
    spread = mu.std(axis=0)
    kl = (0.5 * (mu ** 2 + np.exp(logvar) - logvar - 1)).mean(axis=0)

    # violins
    fig, ax = plt.subplots(figsize=(max(6, 0.45 * d), 3.2))
    ax.violinplot([mu[:, i] for i in range(d)], positions=np.arange(d), showmedians=True, widths=0.8)
    ax.set_xticks(np.arange(d))
    ax.set_xlabel("latent dimension i")
    ax.set_ylabel("mu_i")
    ax.set_title(f"latent means over {len(mu)} training frames ({', '.join(model.heads)})")
    fig.tight_layout()
    violin = out / "latent_violin.png"
    _save(fig, violin)
    plt.close(fig)

    # traversals around a reference frame, decoded by every head
    x = torch.as_tensor(ref).to(device).float() / 255.0
    base = model.encoder(x)[0][0].float()
    heads = list(model.heads)
    cols = len(steps) * len(heads)
    fig, axes = plt.subplots(d, cols, figsize=(cols * 0.9, d * 0.9), squeeze=False)
    for i in range(d):
        zs = base.repeat(len(steps), 1)
        zs[:, i] = base[i] + torch.tensor(steps, dtype=zs.dtype) * float(spread[i])
        for h_k, head in enumerate(heads):
            img = torch.sigmoid(model.decoders[head](zs).float()).cpu().numpy()
            for s_k in range(len(steps)):
                ax = axes[i, h_k * len(steps) + s_k]
                if head == "rec":
                    ax.imshow(img[s_k].transpose(1, 2, 0))
                else:
                    route = ref[0, INDEX["route"]] / 255.0
                    ax.imshow(np.stack([img[s_k, 0], img[s_k, 0] * 0.6, route * 0.6], axis=-1).clip(0, 1))
                ax.set_xticks([]), ax.set_yticks([])
                if i == 0:
                    ax.set_title(f"{head} {steps[s_k]:+d}σ", fontsize=6)
                if h_k == 0 and s_k == 0:
                    ax.set_ylabel(f"z{i}", fontsize=7)
    fig.suptitle("traversals mu_i + k sigma_i (columns: head, k)", fontsize=8)
    fig.tight_layout()
    trav = out / "latent_traversal.png"
    _save(fig, trav)
    plt.close(fig)
    stats = {"frames": int(len(mu)), "heads": heads, "mu_mean": mu.mean(0).round(4).tolist(),
             "mu_std": spread.round(4).tolist(), "kl_per_dim": kl.round(4).tolist(),
             "active_units": int((mu.var(0) > 0.01).sum()), "violin": str(violin), "traversal": str(trav)}
    (out / "latent_stats.json").write_text(json.dumps(stats, indent=1))
    return stats


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m training.latent", description=__doc__.split("\n\n")[0])
    ap.add_argument("--checkpoint", required=True, help="VAE checkpoint (vae.pt or checkpoint.pt)")
    ap.add_argument("--data", required=True, help="dataset directory")
    ap.add_argument("--out", default=None, help="output folder (default: the checkpoint's)")
    ap.add_argument("--frames", type=int, default=4000, help="training frames for the statistics")
    ap.add_argument("--device", default="cpu")
    a = ap.parse_args(argv)
    try:
        stats = make_figures(a.checkpoint, a.data, a.out, a.frames, device=a.device)
    except (ValueError, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(json.dumps({k: stats[k] for k in ("frames", "active_units", "violin", "traversal")}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
