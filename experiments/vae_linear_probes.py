"""Linear probes from mu: signal state on the route ahead (red vs not), ego speed, on validation episodes.

    python experiments/vae_linear_probes.py runs/cpu/vae/rec_plan_pred/vae.pt [--data runs/cpu/data]

Label: the BEV's tl_red (vs tl_green/tl_yellow) pixels that lie on the route channel in the 32 rows ahead of the ego.
Also ridge R^2 of each BEV affordance reading (training/affordances.py: exp(-d / scale) of the free / trail / stop
distances ahead, speed / 10 m/s), i.e. how much of what the driving agents read off the BEV a linear map of mu keeps.
"""
import argparse

import torch

from sumo_bev import channels as ch
from training.data import BEVDataset, split_episodes
from training.affordances import NAMES, BEVAffordances
from sumo_bev.config import BEVConfig, EgoConfig
from training.vae.checkpoint import load_vae


def fit_logreg(x, y, steps=500):
    w = torch.zeros(x.shape[1], requires_grad=True); b = torch.zeros(1, requires_grad=True)
    opt = torch.optim.LBFGS([w, b], max_iter=steps)
    def closure():
        opt.zero_grad(); l = torch.nn.functional.binary_cross_entropy_with_logits(x @ w + b, y) + 1e-3 * w.pow(2).sum(); l.backward(); return l
    opt.step(closure)
    return w.detach(), b.detach()

def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("vae", help="vae.pt of the VAE whose mu is probed")
    ap.add_argument("--data", default="runs/cpu/data", help="the BEV dataset (its episodes are split 50/50, seed 123)")
    a = ap.parse_args(argv)
    torch.set_num_threads(1)
    model, cfg = load_vae(a.vae)[:2]
    ds = BEVDataset(a.data, keys=("bev", "speed"))
    tr_eps, va_eps = split_episodes(ds.episodes, 0.5, 123, 1.0)
    res = {}
    feats = {}
    for name, eps in (("train", tr_eps), ("test", va_eps)):
        idx = ds.frame_indices(eps)
        a = ds.read(idx, ("bev", "speed"))
        bev = a["bev"]
        route = bev[:, ch.CHANNELS.index("route"), :40] > 0
        red = ((bev[:, ch.CHANNELS.index("tl_red"), :40] > 0) & route).sum((1, 2))
        go = (((bev[:, ch.CHANNELS.index("tl_green"), :40] > 0) | (bev[:, ch.CHANNELS.index("tl_yellow"), :40] > 0)) & route).sum((1, 2))
        keep = (red + go) > 0
        with torch.no_grad():
            mu = torch.cat([model.encoder(torch.from_numpy(bev[i:i + 256]).float() / 255)[0] for i in range(0, len(bev), 256)])
        aff = BEVAffordances(BEVConfig(), EgoConfig().length_m)
        reads = torch.cat([aff(torch.from_numpy(bev[i:i + 256]).float() / 255) for i in range(0, len(bev), 256)])
        feats[name] = (mu[torch.from_numpy(keep)], torch.from_numpy((red > go)[keep]).float(), mu, torch.from_numpy(a["speed"]).float(), reads)
    xtr, ytr, mtr, str_, atr = feats["train"]; xte, yte, mte, ste, ate = feats["test"]
    m, s = xtr.mean(0), xtr.std(0) + 1e-6
    w, b = fit_logreg((xtr - m) / s, ytr)
    acc = float((((xte - m) / s @ w + b > 0).float() == yte).float().mean())
    maj = float(max(yte.mean(), 1 - yte.mean()))
    # speed R^2 (ridge)
    M, S = mtr.mean(0), mtr.std(0) + 1e-6
    X = torch.cat([(mtr - M) / S, torch.ones(len(mtr), 1)], 1)
    beta = torch.linalg.solve(X.T @ X + 1e-2 * torch.eye(X.shape[1]), X.T @ str_)
    Xt = torch.cat([(mte - M) / S, torch.ones(len(mte), 1)], 1)
    r2 = 1 - float(((Xt @ beta - ste) ** 2).mean() / ste.var())
    B = torch.linalg.solve(X.T @ X + 1e-2 * torch.eye(X.shape[1]), X.T @ atr)
    r2_aff = 1 - ((Xt @ B - ate) ** 2).mean(0) / ate.var(0)
    aff_txt = " ".join(f"{n} R2 {float(v):.3f}" for n, v in zip(NAMES, r2_aff))
    print(f"{a.vae}: signal frames test {len(yte)} red share {float(yte.mean()):.3f} probe acc {acc:.3f} (majority {maj:.3f}); speed R2 {r2:.3f}; readings: {aff_txt}", flush=True)


if __name__ == "__main__":
    main()
