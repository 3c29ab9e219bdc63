"""Choose a trained agent's policy among its checkpoint snapshots, on validation seeds.

    python -m training.train ... --out runs/rl/intersection5/ours/seed0 --keep-snapshots 5
    python -m evaluation.select --run runs/rl/intersection5/ours/seed0

A greedy policy can differ from the agent that earned its training returns: the last updates may
flip near-tied Q-values (or a SAC actor's argmax) into a policy that stands still. With
``TrainConfig.keep_snapshots = N`` the trainer keeps the greedy network of its last N checkpoints
(``snapshots/step_NNNNNNNNN.pt``, policy.pt's format); this command evaluates each of them and
``policy.pt`` greedily with the tables' protocol on *validation* seeds, picks the one with the
highest success % (mean over the vehicle counts; ties: fewer crashes, then the later step) and
copies it to ``RUN/policy_selected.pt``. The same rule for every method keeps the comparison fair.

Validation seeds: ``VALIDATION_SEED_BASE + run * 100_000 + episode`` with ``VALIDATION_SEED_BASE =
2**30 + 2**29``, disjoint from training's seeds (below 2**30) and from the evaluation seeds
(``2**30 + run * 100_000 + episode``, runs < 5368). The scenario and the share of aggressive
drivers default to the run's own (its config). Writes ``RUN/selection/`` (the evaluation's files:
per-snapshot tables, episodes, config), ``RUN/selection.json`` (the candidates' scores and the
choice) and ``RUN/policy_selected.pt``; running it again resumes the evaluation.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from sumo_bev.atomic import copy_verified, write_json
from sumo_bev.config import ConfigError, parse_sets
from sumo_bev.distributed import ExecutorError
from sumo_bev.procs import WorkerDied

from evaluation.episodes import evaluate
from evaluation.protocol import EVAL_SEED_BASE, add_protocol_args

VALIDATION_SEED_BASE = EVAL_SEED_BASE + 2**29


def candidates(run: Path) -> list[tuple[str, Path, int | None]]:
    """(label, file, training step) of every snapshot, oldest first, then policy.pt unless a snapshot holds the same
    step. FileNotFoundError when the run has neither."""
    from training.policy_file import read_policy_file

    out = []
    for p in sorted((run / "snapshots").glob("step_*.pt")):
        out.append((p.stem, p, int(p.stem.split("_", 1)[1])))
    final = run / "policy.pt"
    if final.is_file():
        step = read_policy_file(final)["export"].get("step")
        if step is None or int(step) not in {s for _, _, s in out}:
            out.append(("policy", final, None if step is None else int(step)))
    if not out:
        raise FileNotFoundError(f"{run}: no policy.pt and no snapshots/step_*.pt to choose from (train with "
                                f"--keep-snapshots N to keep snapshots)")
    return out


def score(summary: list[dict], label: str) -> tuple[float, float]:
    """(mean success %, mean crash %) of one candidate over the vehicle counts of ``summary``."""
    rows = [r for r in summary if r["method"] == label]
    return (sum(float(r["success_pct_mean"]) for r in rows) / len(rows),
            sum(float(r["crash_pct_mean"]) for r in rows) / len(rows))


def select(run, scenario: str | None = None, aggressive: float | None = None, vehicles=(10, 50, 100), runs: int = 1,
           episodes: int = 30, seed_base: int = VALIDATION_SEED_BASE, **kw) -> dict:
    """Evaluate the candidates of ``run`` (see module docstring) and choose one; returns selection.json's content.
    ``kw`` goes to :func:`evaluation.episodes.evaluate` (env, device, workers, progress, ...)."""
    from training.policy_file import read_policy_file

    run = Path(run)
    cands = candidates(run)
    train_cfg = read_policy_file(cands[-1][1])["config"] or {}
    scenario = scenario or train_cfg.get("scenario") or "intersection5"
    aggressive = float(train_cfg.get("aggressive", 0.2) if aggressive is None else aggressive)
    common = {"run": str(run), "scenario": str(scenario), "aggressive": aggressive}
    if len(cands) == 1:  # nothing to choose from (e.g. a run shorter than its checkpoint interval): no episodes
        label, path, step = cands[0]
        copy_verified(path, run / "policy_selected.pt", "policy file")  # with its sidecar
        out = {**common, "vehicles": sorted(int(v) for v in vehicles), "runs": 0, "episodes": 0, "seed_base": seed_base,
               "rule": "a single candidate: taken without evaluation",
               "candidates": [{"label": label, "file": str(path), "step": step}],
               "selected": label, "selected_file": str(path), "copied_to": str(run / "policy_selected.pt")}
        write_json(run / "selection.json", out)
        return out
    res = evaluate([str(p) for _, p, _ in cands], run / "selection", scenario=scenario, vehicles=vehicles, runs=runs,
                   episodes=episodes, aggressive=aggressive, labels=[lb for lb, _, _ in cands], seed_base=seed_base,
                   title=f"Snapshot selection of {run} on validation seeds", **kw)
    scored = []
    for order, (label, path, step) in enumerate(cands):
        success, crash = score(res["summary"], label)
        scored.append({"label": label, "file": str(path), "step": step, "success_pct": round(success, 2),
                       "crash_pct": round(crash, 2), "order": order})
    best = max(scored, key=lambda c: (c["success_pct"], -c["crash_pct"], c["order"]))
    copy_verified(best["file"], run / "policy_selected.pt", "policy file")  # with its sidecar
    out = {**common, "vehicles": sorted({int(r["vehicles"]) for r in res["summary"]}),
           "runs": runs, "episodes": episodes,
           "seed_base": seed_base, "rule": "highest mean success %, then fewer crashes, then the later step",
           "candidates": [{k: v for k, v in c.items() if k != "order"} for c in scored],
           "selected": best["label"], "selected_file": best["file"], "copied_to": str(run / "policy_selected.pt")}
    write_json(run / "selection.json", out)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m evaluation.select", description=__doc__.split("\n\n")[0])
    ap.add_argument("--run", required=True, help="training run directory (holds policy.pt and/or snapshots/)")
    ap.add_argument("--scenario", help="scenario name or YAML (default: the run's)")
    ap.add_argument("--aggressive", type=float, help="share of aggressive drivers (default: the run's)")
    ap.add_argument("--seed-base", type=int, default=VALIDATION_SEED_BASE,
                    help=f"first validation seed (default {VALIDATION_SEED_BASE} = 2**30 + 2**29)")
    add_protocol_args(ap, runs=1, episodes=30)
    a = ap.parse_args(argv)
    try:
        out = select(a.run, a.scenario, a.aggressive, a.vehicles, a.runs, a.episodes, a.seed_base,
                     env=parse_sets(a.set, "sim.episode_length_s=30"), device=a.device, workers=a.workers,
                     threads=a.threads, progress=not a.no_progress, executor=a.executor, ray_address=a.ray_address)
    except (ConfigError, ExecutorError, FileNotFoundError, ValueError, WorkerDied) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    for c in out["candidates"]:
        mark = "  <- selected" if c["label"] == out["selected"] else ""
        score_text = (f"success {c['success_pct']:6.2f} %  crash {c['crash_pct']:6.2f} %" if "success_pct" in c
                      else "(the only candidate)")
        print(f"{c['label']:>16}  {score_text}{mark}")
    print(f"copied {out['selected_file']} to {out['copied_to']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
