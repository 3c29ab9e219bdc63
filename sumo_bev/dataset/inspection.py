"""Inspect a dataset: counts, per-channel statistics, every frame read once, and a PNG grid of samples."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .. import channels
from ..atomic import replacing
from ..dataset_format import check_dataset, open_shard, read_rows, verify_shard


def inspect(path, png: str | None = None, samples: int = 8, seed: int = 0) -> dict:
    """Counts and per-channel statistics of a dataset; writes a PNG grid of random samples.

    Checks what the training reader checks (``dataset_format.check_dataset``) and reads every
    frame, so a damaged chunk is reported here (DatasetError naming the shard) and not in training.
    """
    root = Path(path)
    man, checked = check_dataset(root)
    rng = np.random.default_rng(seed)
    n_ch = len(channels.CHANNELS)
    sums = np.zeros(n_ch)
    nonzero = np.zeros(n_ch)
    mask_cover = {"plan": 0.0, "pred": 0.0, "route": 0.0}
    frames, scen_counts, speed = 0, {}, []
    picks = []
    for entry, shard in zip(man["shards"], checked):
        n = shard.frames
        if n == 0:
            continue
        with open_shard(shard.path) as f:
            verify_shard(f, shard.path)
            idx = np.sort(rng.choice(n, size=min(n, 64), replace=False))
            bev = read_rows(f, shard.path, "bev", idx)
            sums += bev.reshape(len(idx), n_ch, -1).mean(axis=(0, 2)) * len(idx)
            nonzero += (bev > 0).reshape(len(idx), n_ch, -1).mean(axis=(0, 2)) * len(idx)
            for k in mask_cover:
                mask_cover[k] += float((read_rows(f, shard.path, k, idx) > 0).mean()) * len(idx)
            frames += len(idx)
            scen_counts[entry["scenario"]] = scen_counts.get(entry["scenario"], 0) + n
            speed.append(read_rows(f, shard.path, "speed"))
            picks.extend((entry, int(i)) for i in idx[:samples])
    stats = {
        "frames": int(man["frames"]), "shards": len(man["shards"]),
        "episodes": int(sum(len(s["episodes"]) for s in man["shards"])),
        "episodes_without_frames": int(sum(e["frames"] == 0 for s in man["shards"] for e in s["episodes"])),
        "frames_by_scenario": scen_counts,
        "channel_mean": {c: float(sums[i] / max(frames, 1)) for i, c in enumerate(channels.CHANNELS)},
        "channel_nonzero_share": {c: float(nonzero[i] / max(frames, 1)) for i, c in enumerate(channels.CHANNELS)},
        "mask_cover_share": {k: v / max(frames, 1) for k, v in mask_cover.items()},
        "ego_speed_mean": float(np.concatenate(speed).mean()) if speed else 0.0,
    }
    if png and picks:
        rng.shuffle(picks)
        _sample_grid(root, picks[:samples], png)
        stats["png"] = str(png)
    return stats


def _sample_grid(root: Path, picks, png):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(channels.CHANNELS) + ["rgb", "plan", "pred"]
    fig, axes = plt.subplots(len(picks), len(names), figsize=(len(names) * 1.3, len(picks) * 1.4), squeeze=False)
    for r, (entry, i) in enumerate(picks):
        with open_shard(root / entry["file"]) as f:
            bev, rgb, plan, pred = (read_rows(f, root / entry["file"], k, i) for k in ("bev", "rgb", "plan", "pred"))
            step = int(f["step"][i])
        imgs = list(bev) + [rgb.transpose(1, 2, 0), plan, pred]
        for c, (name, img) in enumerate(zip(names, imgs)):
            ax = axes[r, c]
            ax.imshow(img, cmap=None if img.ndim == 3 else "gray", vmin=0, vmax=255)
            ax.set_xticks([]), ax.set_yticks([])
            if r == 0:
                ax.set_title(name, fontsize=7)
            if c == 0:
                ax.set_ylabel(f"{entry['scenario'][:6]}\nep{entry['episodes'][0]['episode']} t{step}", fontsize=6)
    fig.tight_layout()
    with replacing(png) as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)

