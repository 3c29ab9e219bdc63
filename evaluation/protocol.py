"""The evaluation protocol's fixed parts: the episode seeds, the reference rows, the settings a resumed
evaluation must keep, the files of an evaluation folder, and the options every evaluating command shares.

Episode seeds are fixed, the same for every method and vehicle count, and disjoint from training
(the env draws its own seeds below ``SELF_SEED_LIMIT = 2**30``): ``seed = base + run * RUN_STRIDE
+ episode`` with ``base = EVAL_SEED_BASE = 2**30`` (``--seed-base`` changes it). The protocol as a
whole (what is counted, the tables) is described in :mod:`evaluation.evaluate`.
"""
from __future__ import annotations

import argparse

from sumo_bev.distributed import add_executor_args
from sumo_bev.env import SELF_SEED_LIMIT

# --------------------------------------------------------------------------------------
# seeds and rows
# --------------------------------------------------------------------------------------


EVAL_SEED_BASE = SELF_SEED_LIMIT
RUN_STRIDE = 100_000

REFERENCES = ("rule", "autopilot", "always_brake")
"""Reference rows added to every table by default (ceiling: rule, autopilot; floor: always_brake)."""


def eval_seed(run: int, episode: int, base: int = EVAL_SEED_BASE) -> int:
    """Seed of evaluation episode `episode` of run `run`: the same for every method and vehicle count."""
    return int(base) + int(run) * RUN_STRIDE + int(episode)


# settings that must not change when an OUT directory is resumed (not the executor, workers or threads: where
# the episodes run changes no number, so a folder started locally resumes on Ray and back)
PROTOCOL_KEYS = ("scenario", "episodes", "aggressive", "control", "env", "seeds", "seeds_as_runs")


# --------------------------------------------------------------------------------------
# the files of an evaluation folder
# --------------------------------------------------------------------------------------


EPISODE_COLUMNS = ["method", "vehicles", "run", "episode", "seed", "reward", "steps", "length_s", "success", "crash",
                   "off_road", "red_lights", "red_light", "timeout", "ego_removed", "progress_m", "yellow_lights", "cause"]
"""``cause``: why the episode ended (:mod:`sumo_bev.outcomes`); ``yellow_lights``: stop lines crossed on yellow.
Both are empty in folders written before they existed (their tables say "not recorded")."""
RESULT_COLUMNS = ["scenario", "method", "vehicles", "run", "episodes", "crash_pct", "success_pct", "red_light_pct",
                  "off_road_pct", "timeout_pct", "mean_reward", "mean_length_s", "red_lights_per_episode", "first_seed"]


def _safe(s: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in str(s))


def gif_name(label: str, vehicles, run, episode) -> str:
    """File name (under ``OUT/gifs/``) of a recorded episode."""
    return f"{_safe(label)}_{vehicles}veh_run{run}_ep{episode}.gif"


# --------------------------------------------------------------------------------------
# what an evaluating command is given
# --------------------------------------------------------------------------------------


def parse_vehicles(text) -> list[int]:
    if isinstance(text, (list, tuple)):
        vals = list(text)
    else:
        vals = [v.strip() for v in str(text).split(",") if v.strip()]
    try:
        out = [int(v) for v in vals]
    except (TypeError, ValueError):
        raise ValueError(f"--vehicles: expected comma-separated integers, got {text!r}") from None
    if not out or any(v < 0 for v in out):
        raise ValueError(f"--vehicles: needs one or more counts >= 0, got {text!r}")
    return list(dict.fromkeys(out))


def policy_entries(policies, labels=None, encoders=None, acts=None) -> list[dict]:
    """Picklable descriptions of the policies to evaluate: {'spec', 'label', 'encoder', 'act'}."""
    policies = [str(p) for p in policies]
    if not policies:
        raise ValueError("no policy given: pass --policy PATH (policy.pt) or a scripted name")
    labels, encoders, acts = list(labels or []), list(encoders or []), list(acts or [])
    for name, lst in (("--label", labels), ("--encoder", encoders), ("--act", acts)):
        if lst and len(lst) != len(policies):
            raise ValueError(f"{name} given {len(lst)} times for {len(policies)} --policy: give it once per policy or not at all")
    return [{"spec": p, "label": labels[i] if labels else None, "encoder": encoders[i] if encoders else None,
             "act": (acts[i] if acts else None) or "greedy"} for i, p in enumerate(policies)]


def add_protocol_args(ap: argparse.ArgumentParser, runs: int, episodes: int) -> None:
    """The options every evaluating command shares: vehicle counts, runs, episodes, device, processes (local or
    Ray), env overrides."""
    ap.add_argument("--vehicles", default="10,50,100", help="comma-separated background vehicle counts (default 10,50,100)")
    ap.add_argument("--runs", type=int, default=runs, help=f"runs per vehicle count (default {runs})")
    ap.add_argument("--episodes", type=int, default=episodes, help=f"episodes per run (default {episodes})")
    ap.add_argument("--device", default="cpu", help="device of the encoders and Q-networks: cpu (default), cuda, auto")
    ap.add_argument("--workers", type=int, default=1, help="parallel evaluation processes, one SUMO each (default 1)")
    add_executor_args(ap, "the episodes run in this machine's processes",
                      "one Ray actor per --workers, each one process and one CPU",
                      "start Ray on this machine with --workers CPUs")
    ap.add_argument("--threads", type=int, default=1, help="torch threads per process (default 1: beside SUMO more threads spin)")
    ap.add_argument("--set", action="append", metavar="KEY=VALUE",
                    help="environment override, e.g. sim.episode_length_s=30 or reward.collision=-100 (YAML value)")
    ap.add_argument("--no-progress", action="store_true", help="no tqdm bar")

