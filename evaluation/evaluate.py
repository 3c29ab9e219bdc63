"""Evaluate trained policies with the paper's protocol (§V-C, Tables I-III).

    python -m evaluation.evaluate --policy runs/rl/intersection5/ours/seed0/policy.pt \\
        --policy runs/rl/intersection5/dqn_rec/seed0/policy.pt --scenario intersection5 \\
        --vehicles 10,50,100 --runs 3 --episodes 100 --aggressive 0.5 --control speed --out runs/eval/NAME

For every vehicle count, every policy drives ``runs`` x ``episodes`` episodes greedily
(``--act behaviour``: as at the end of training instead, a diagnostic; see evaluation.policies). The
episode seeds are fixed, the same for every method and vehicle count, and disjoint from
training (the env draws its own seeds below ``SELF_SEED_LIMIT = 2**30``):
``seed = 2**30 + run * 100_000 + episode`` (``--seed-base`` changes the 2**30).

Per run: crash % (episodes ending in a collision), success % (goal reached; an episode that
ran a red light and then reached the goal counts as a success, as in the paper),
red-light % (episodes with at least one red-light crossing), off-road %, timeout %
(time limit without an ending event), mean episode reward and mean episode length (s).
Tables report mean +- std over the runs (population std, ddof=0).

Writes into OUT (each file atomically; running the same command again skips the
(method, vehicles, run) units already in results.csv, so an interrupted evaluation resumes
and more methods, vehicle counts or runs can be added later):

* ``episodes.csv``: one row per episode (method, vehicles, run, episode, seed, reward, ...);
* ``results.csv``: one row per method x vehicles x run (the metrics above);
* ``summary.csv``: one row per method x vehicles (mean and std over the runs of each metric);
* ``tables.md``: Markdown tables shaped like the paper's (rows = methods, columns = vehicle
  counts), one per metric; then why episodes end (crashes and timeouts by kind, red-light
  passes by phase: :mod:`sumo_bev.outcomes`) and the paired differences (A - B per evaluation
  seed in success and crash, bootstrap 95 % intervals) of ``ours`` - ``dqn_rec``, every learned
  row - ``rule`` and each ``--pair A,B`` (also in ``paired.csv``);
* ``config.json``: the resolved settings (policies, encoders, scenario, seeds, env overrides);
* ``gifs/`` with ``--record N``: the first N episodes of run 0 of every method and vehicle
  count (see :mod:`evaluation.record`).

Methods are named by the policy's ``method`` (or ``--label``, given once per ``--policy``).
``--policy`` also takes a scripted baseline (``always_brake``, ``always_accelerate``,
``always_coast``, ``random``) or a privileged reference driver (``rule``, ``autopilot``; see
:mod:`sumo_bev.drivers`). ``--references`` (default ``rule,autopilot,always_brake``) adds the
ceiling and floor rows to every table. ``--seed-base N`` evaluates on another seed set:
``seed = N + run * 100_000 + episode``.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from sumo_bev.bridge import SimulationError
from sumo_bev.config import CONTROLS, ConfigError, parse_sets
from sumo_bev.distributed import ExecutorError
from sumo_bev.procs import WorkerDied

from .episodes import evaluate
from .protocol import EVAL_SEED_BASE, REFERENCES, RUN_STRIDE, add_protocol_args


def build_parser(prog: str, description: str, default_scenario: str) -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog=prog, description=description, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--policy", action="append", default=[],
                    help="policy.pt of training.train (or its checkpoint.pt), a scripted baseline (always_brake, "
                         "always_accelerate, always_coast, random) or a reference driver (rule, autopilot); repeat for more")
    ap.add_argument("--references", default=",".join(REFERENCES),
                    help=f"reference rows added to the tables (default {','.join(REFERENCES)}; 'none' for none)")
    ap.add_argument("--seeds-as-runs", action="store_true",
                    help="policies with the same label (the seeds of one method) form one row; the i-th seed drives "
                         "run i, so mean ± std is over training seeds (runs = the number of seeds)")
    ap.add_argument("--seed-base", type=int, default=EVAL_SEED_BASE,
                    help=f"first evaluation seed; seeds are BASE + run * {RUN_STRIDE} + episode (default 2**30 = {EVAL_SEED_BASE}, "
                         f"disjoint from training)")
    ap.add_argument("--pair", action="append", default=[], metavar="A,B",
                    help="also compare rows A and B seed by seed in tables.md's paired differences (repeat for more; "
                         "ours,dqn_rec and every learned row against rule are always there)")
    ap.add_argument("--label", action="append", help="name of the method in the tables, once per --policy (default: its method)")
    ap.add_argument("--encoder", action="append", help="VAE checkpoint to use instead of the one stored in the policy, once per --policy")
    ap.add_argument("--act", action="append", choices=["greedy", "behaviour"],
                    help="how a trained policy acts, once per --policy: greedy (default, the tables' protocol) or "
                         "behaviour (as at the end of training: DQN epsilon-greedy with its eps_end, SAC sampling "
                         "its actor; a diagnostic; default label METHOD_behaviour)")
    ap.add_argument("--scenario", default=default_scenario, help=f"scenario name or YAML (default {default_scenario})")
    ap.add_argument("--aggressive", type=float, default=0.2,
                    help="share of aggressive drivers (default 0.2; the paper's 5-way intersection tables use 0.5)")
    ap.add_argument("--control", choices=list(CONTROLS), help="control mode (default: the policies'; the paper's "
                    "tables: speed; accel: the continuous methods and scripted / reference drivers)")
    ap.add_argument("--out", required=True, help="output directory (resumed if it holds results.csv)")
    ap.add_argument("--record", type=int, default=0, metavar="N", help="GIFs of the first N episodes of run 0 per method and vehicle count")
    ap.add_argument("--record-every", type=int, default=2, help="steps between recorded frames (default 2)")
    ap.add_argument("--record-scale", type=int, default=2, help="pixel scale of the recorded BEV panels (default 2)")
    add_protocol_args(ap, runs=3, episodes=100)
    return ap


def with_references(policies, references: str) -> list[str]:
    """The --policy list plus the --references names not already in it."""
    refs = [] if str(references).strip().lower() in ("", "none") else [r.strip() for r in str(references).split(",") if r.strip()]
    from evaluation.policies import REFERENCE, SCRIPTED

    bad = [r for r in refs if r not in SCRIPTED + REFERENCE]
    if bad:
        raise ValueError(f"--references: unknown name(s) {bad}: choose from {', '.join(SCRIPTED + REFERENCE)} or 'none'")
    pols = list(policies or [])
    return pols + [r for r in refs if r not in pols]


def run_cli(a, style: str = "separate", title: str = "", extra_config: dict | None = None) -> int:
    try:
        policies = with_references(a.policy, a.references)
        per = {}  # the once-per---policy options, padded with None for the reference rows
        for name, given in (("label", a.label), ("encoder", a.encoder), ("act", a.act)):
            if given and len(given) != len(a.policy):
                raise ValueError(f"--{name} given {len(given)} times for {len(a.policy)} --policy: give it once per "
                                 f"policy or not at all")
            per[name] = (given + [None] * (len(policies) - len(a.policy))) if given else None
        res = evaluate(policies, a.out, seed_base=a.seed_base, seeds_as_runs=a.seeds_as_runs, scenario=a.scenario, vehicles=a.vehicles, runs=a.runs, episodes=a.episodes,
                       aggressive=a.aggressive, control=a.control, env=parse_sets(a.set, "sim.episode_length_s=30"), labels=per["label"],
                       encoders=per["encoder"], device=a.device, record=a.record, record_every=a.record_every,
                       record_scale=a.record_scale, workers=a.workers, threads=a.threads, progress=not a.no_progress,
                       style=style, title=title, extra_config=extra_config, acts=per["act"],
                       executor=a.executor, ray_address=a.ray_address, pairs=a.pair)
    except (ConfigError, ExecutorError, ValueError, WorkerDied, OSError, SimulationError) as e:  # OSError: FileNotFoundError, OutputError
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(Path(res["out"], "tables.md").read_text())
    print(json.dumps({k: res[k] for k in ("out", "units_run", "episodes_run", "seconds", "control")}
                     | {"gifs": len(res["gifs"])}, indent=1))
    return 0


def main(argv=None) -> int:
    ap = build_parser("python -m evaluation.evaluate", __doc__.split("\n\n")[0], "intersection5")
    a = ap.parse_args(argv)
    return run_cli(a, title=f"Evaluation on {a.scenario}")


if __name__ == "__main__":
    sys.exit(main())
