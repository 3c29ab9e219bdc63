"""IoU of the plan/pred heads at several probability thresholds on the validation frames of a VAE run.

    python experiments/vae_head_thresholds.py runs/cpu/vae/rec_plan_pred/vae.pt [--data runs/cpu/data]
"""
import argparse

import torch

from training.data import BEVDataset, split_episodes, keys_for_heads
from training.data import evenly_spaced, to_tensors
from training.vae.checkpoint import load_vae


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("vae", help="vae.pt of a VAE with plan and pred heads")
    ap.add_argument("--data", default="runs/cpu/data", help="the BEV dataset it was trained on")
    a = ap.parse_args(argv)
    torch.set_num_threads(1)
    model, cfg = load_vae(a.vae)[:2]
    ds = BEVDataset(a.data, keys=keys_for_heads(tuple(cfg.heads)))
    _, val_eps = split_episodes(ds.episodes, cfg.val_fraction, cfg.split_seed, cfg.fraction)
    sel = evenly_spaced(ds.frame_indices(val_eps), 512)
    arr = ds.read(sel, keys_for_heads(tuple(cfg.heads)))
    x, tg = to_tensors(arr, torch.device("cpu"), False)
    with torch.no_grad():
        out = model(x, sample=False)
    for h in ("plan", "pred"):
        p = torch.sigmoid(out[h].float()); t = tg[h] > 0.5
        print(h, " ".join(f"{th}:{float(((p > th) & t).sum() / ((p > th) | t).sum()):.3f}" for th in (0.1, 0.2, 0.3, 0.4, 0.5, 0.6)))


if __name__ == "__main__":
    main()
