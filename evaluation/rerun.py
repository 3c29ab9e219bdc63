"""Rerun a training run's last episodes with the policy it ended with.

    python -m evaluation.rerun --run runs/rl/intersection5/dqn_cnn_e2e/seed1 --last 10 [--act behaviour]

Does the final policy still drive the episodes that training just drove? Each of the run's last
N training episodes is run again, same seed, same traffic count, same env settings as in
training, by ``policy.pt`` (greedily, or ``--act behaviour``: as at the end of training, see
evaluation.policies). A final policy that stands where the training episodes reached the goal
changed in the last updates; one that drives them but not the evaluation seeds meets
situations in evaluation that training did not show it.

Seeds: episodes.csv's ``seed`` column. A run that logged none (begun before the column
existed) gets them reconstructed from the trainer's seeding: the vector env is reset once
with ``base = default_rng(cfg.seed).integers(0, 2**30)``, env i's first episode has seed
``base + i`` and each later one a draw ``integers(0, 2**30)`` of the env's generator (seeded
with ``base + i``). That holds only for a run that was never resumed: a run whose
``summary.json`` says it was (``starts`` > 1, or, in older summaries, fewer steps in its last
start than in all) is refused. Writes ``RUN/replay_{act}.csv`` (training's outcome beside the
rerun's per episode; the file keeps the name it had when this command was ``evaluation.replay``)
and prints it.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from sumo_bev.config import ConfigError
from sumo_bev.csvio import read_csv, write_csv_atomic

COLUMNS = ["episode", "env", "seed", "vehicles", "train_success", "train_crash", "train_length_s", "success", "crash",
           "timeout", "length_s", "progress_m"]


def reconstructed_seeds(rows: list[dict], seed: int, num_envs: int) -> list[int]:
    """Episode seeds of a run's episodes.csv rows, from the trainer's seeding (see module docstring)."""
    base = int(np.random.default_rng(seed).integers(0, 2**30))
    gens = [np.random.default_rng(base + i) for i in range(num_envs)]
    seen = [0] * num_envs
    out = []
    for r in rows:
        i = int(r["env"])
        out.append(base + i if seen[i] == 0 else int(gens[i].integers(0, 2**30)))
        seen[i] += 1
    return out


def resumed_from(summary_path: Path) -> int:
    """The step a finished run's last start began at (0 = never resumed), from its summary.json: ``starts`` where it
    is recorded, else steps - steps_per_s x the start's seconds (the start's own rate). FileNotFoundError without it."""
    import json

    if not summary_path.is_file():
        raise FileNotFoundError(f"{summary_path}: not found (a finished run writes it): cannot tell whether the run "
                                f"was resumed")
    s = json.loads(summary_path.read_text())
    if int(s.get("starts", 1)) > 1:
        return -1
    return max(0, int(round(s["steps"] - s["steps_per_s"] * s["time_s"]["total"])))


def rerun(run, last: int = 10, act: str = "greedy", device: str = "cpu") -> list[dict]:
    """Rerun the last ``last`` training episodes of ``run`` (see module docstring); returns the rows written."""
    import sumo_bev
    from sumo_bev.config import from_dict

    from evaluation.episodes import run_episode
    from evaluation.policies import load_policy
    from training.loop import TrainConfig, env_kwargs

    run = Path(run)
    rows = read_csv(run / "episodes.csv")
    if not rows:
        raise FileNotFoundError(f"{run / 'episodes.csv'}: no training episodes to rerun")
    if last < 1:
        raise ValueError(f"--last must be >= 1, got {last}")
    pol = load_policy(run / "policy.pt", device=device, act=act)
    cfg = from_dict(TrainConfig, pol.meta["config"])
    if all(r.get("seed") not in (None, "") for r in rows):
        seeds = [int(r["seed"]) for r in rows]
    else:
        resumed_at = resumed_from(run / "summary.json")
        if resumed_at:
            raise ValueError(f"{run}: episodes.csv has no seed column and the run was resumed ("
                             f"{'from step ' + str(resumed_at) if resumed_at > 0 else 'starts > 1'}), so its seeds cannot be reconstructed")
        print(f"warning: {run / 'episodes.csv'} has no seed column: seeds reconstructed from the trainer's seeding "
              f"(the run was not resumed)", file=sys.stderr)
        seeds = reconstructed_seeds(rows, cfg.seed, cfg.num_envs)
    out, env, env_vehicles = [], None, None
    try:
        for r, seed in list(zip(rows, seeds))[-last:]:
            v = int(r["vehicles"])
            if env is None or v != env_vehicles:
                if env is not None:
                    env.close()
                env, env_vehicles = sumo_bev.make(**env_kwargs(cfg, v)), v
            res = run_episode(env, pol, seed, v, cfg.aggressive)
            out.append({"episode": r["episode"], "env": r["env"], "seed": seed, "vehicles": v,
                        "train_success": r["success"], "train_crash": r["crash"], "train_length_s": r["length_s"],
                        **{k: res[k] for k in ("success", "crash", "timeout", "length_s", "progress_m")}})
    finally:
        if env is not None:
            env.close()
    write_csv_atomic(run / f"replay_{act}.csv", COLUMNS, out)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m evaluation.rerun", description=__doc__.split("\n\n")[0])
    ap.add_argument("--run", required=True, help="training run directory (policy.pt, episodes.csv)")
    ap.add_argument("--last", type=int, default=10, help="how many of the last training episodes (default 10)")
    ap.add_argument("--act", choices=["greedy", "behaviour"], default="greedy", help="how the policy acts (default greedy)")
    ap.add_argument("--device", default="cpu", help="device of the networks: cpu (default), cuda, auto")
    a = ap.parse_args(argv)
    try:
        rows = rerun(a.run, a.last, a.act, a.device)
    except (ConfigError, FileNotFoundError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    for r in rows:
        print(f"episode {r['episode']:>4} seed {r['seed']:>10}  training: success {r['train_success']} crash "
              f"{r['train_crash']} {float(r['train_length_s']):6.1f} s   rerun: success {r['success']} crash {r['crash']} "
              f"timeout {r['timeout']} {r['length_s']:6.1f} s")
    train_s = sum(int(r["train_success"]) for r in rows)
    print(f"{len(rows)} episodes: training reached the goal in {train_s}, the final policy ({a.act}) in "
          f"{sum(int(r['success']) for r in rows)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
