"""Diagnostic: does the VAE's state carry the ego's speed? (validation seeds only)

Drives the privileged rule driver for a few validation episodes (seeds 1,200,000,100 + episode) and fits a
ridge regression from the frozen VAE's ours_plan state (mu, h, g) to the ego speed (m/s) on 2/3 of the
frames; reports R^2 and the mean absolute error on the rest, what the probe reads on the frames where the
ego stands (< 0.3 m/s), and the same errors for the speed read from the BEV's ego_history channel
(training/affordances.py ``BEVAffordances.speed``: a mean over the last 1.5 s, so it lags).

    python experiments/speed_probe.py runs/cpu/vae_bal_s0/rec_plan_pred/vae.pt \
        --scenario roundabout --aggressive 0.2
"""
from __future__ import annotations

import argparse

import numpy as np
import torch

import sumo_bev
from evaluation.policies import load_policy
from sumo_bev.config import EnvConfig
from training.affordances import BEVAffordances
from training.latent_env import FrozenRepresentation


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("vae")
    ap.add_argument("--scenario", default="intersection5")
    ap.add_argument("--vehicles", type=int, default=50)
    ap.add_argument("--aggressive", type=float, default=0.5)
    ap.add_argument("--episodes", type=int, default=4)
    a = ap.parse_args()
    rep = FrozenRepresentation(a.vae, use_hazard=True, use_plan=True)
    ec = EnvConfig()
    aff = BEVAffordances(ec.bev, ec.ego.length_m, step_length=ec.sim.step_length)
    pol = load_policy("rule", control="speed")
    env = sumo_bev.make(scenario=a.scenario, vehicles=a.vehicles, aggressive=a.aggressive, control="speed")
    states, speeds, read = [], [], []
    try:
        for ep in range(a.episodes):
            obs, _ = env.reset(seed=1_200_000_100 + ep, options={"vehicles": a.vehicles, "aggressive": a.aggressive})
            pol.reset(ep)
            pol.attach(env.unwrapped)
            while True:
                obs, _, term, trunc, info = env.step(int(pol.act(obs)[0]))
                states.append(rep(obs[None])[0])
                speeds.append(info["speed"])
                read.append(float(aff.speed(torch.as_tensor(obs[None]).float() / 255)[0]))
                if term or trunc:
                    break
    finally:
        env.close()
    X, v, r = np.array(states), np.array(speeds), np.array(read)
    n = len(v)
    idx = np.random.default_rng(0).permutation(n)
    tr, te = idx[: 2 * n // 3], idx[2 * n // 3:]
    A = np.c_[X, np.ones(n)]
    w = np.linalg.solve(A[tr].T @ A[tr] + 1e-2 * np.eye(A.shape[1]), A[tr].T @ v[tr])
    p = A[te] @ w
    stand = v[te] < 0.3
    print(f"{a.scenario}: {n} frames, mean speed {v.mean():.2f} m/s, standing in {100 * (v < 0.3).mean():.0f} %")
    print(f"ridge probe state -> speed: R^2 {1 - ((p - v[te]) ** 2).mean() / v[te].var():.2f}, "
          f"MAE {np.abs(p - v[te]).mean():.2f} m/s, reads {p[stand].mean():.2f} m/s on standing frames")
    print(f"BEV history reading: MAE {np.abs(r - v).mean():.2f} m/s, correlation {np.corrcoef(r, v)[0, 1]:.3f}, "
          f"reads {r[v < 0.3].mean():.2f} m/s on standing frames")


if __name__ == "__main__":
    main()
