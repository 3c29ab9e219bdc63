"""The pipeline's command line: ``python -m evaluation.pipeline --profile demo|cpu|paper|FILE [--root R] [--plan]
[--executor local|ray [--ray-address ADDR]] ...``."""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from sumo_bev.distributed import ExecutorError, add_executor_args

from . import __doc__ as PIPELINE_DOC
from .plan import is_done, plan
from .profiles import load_profile, profile_names
from .runner import UnitBusy, _exit_on_sigterm, run, run_unit


def _print_plan(units, prefix: str = "") -> None:
    for u in units:
        print(f"{'done' if is_done(u) else 'todo'}  {prefix}{u.key}" + (f"  (needs {', '.join(u.deps)})" if u.deps else ""))


def main(argv=None) -> int:
    import signal

    signal.signal(signal.SIGTERM, _exit_on_sigterm)  # so that the scheduler's cleanup runs on `kill`
    ap = argparse.ArgumentParser(prog="python -m evaluation.pipeline", description=PIPELINE_DOC.split("\n\n")[0])
    ap.add_argument("--profile", default="demo", metavar="NAME|FILE",
                    help=f"a shipped profile ({', '.join(profile_names())}) or a profile YAML file (default demo)")
    ap.add_argument("--root", default=None, help="output folder (default runs/<profile>)")
    ap.add_argument("--device", default="auto", help="auto | cpu | cuda")
    ap.add_argument("--jobs", type=int, default=None, help="units at once (default: the profile's)")
    ap.add_argument("--only", default=None, metavar="KEY[,KEY...]",
                    help="run only these units and the units under them (rl/roundabout = every agent of the roundabout; "
                         "the others count as done if they are)")
    ap.add_argument("--plan", action="store_true", help="list the units, done or not, and exit")
    add_executor_args(ap, "units in child processes here, --jobs at once",
                      "each ready unit a Ray task with its CPUs (and a GPU for VAEs and agents on cuda), side by side "
                      "on the cluster", "start Ray here with --jobs CPUs")
    ap.add_argument("--unit", default=None, help=argparse.SUPPRESS)  # the scheduler's child processes
    ap.add_argument("--no-lock", action="store_true", help=argparse.SUPPRESS)  # a Ray task's child: the driver holds it
    a = ap.parse_args(argv)
    if a.ray_address and a.executor != "ray":
        ap.error("--ray-address needs --executor ray")
    try:
        prof = load_profile(a.profile)
        root = Path(a.root or f"runs/{prof.name}")
        if a.unit:  # a child of the scheduler: the profile the parent wrote (it may be a custom one)
            prof = load_profile(root / "profile.yaml")
        if prof.budgets and not a.unit:  # the budget study: one pipeline per budget (evaluation.pipeline.budget)
            from .budget import budget_dir, budget_profile, run_study

            if a.plan:
                for b in prof.budgets:
                    _print_plan(plan(budget_profile(prof, b, root), root / budget_dir(b), a.device), f"{budget_dir(b)}/")
                return 0
            outputs = run_study(prof, root, a.device, a.jobs, a.only, executor=a.executor, ray_address=a.ray_address)
        elif a.unit or a.plan:
            units = plan(prof, root, a.device)
            if a.plan:
                _print_plan(units)
                return 0
            unit = {u.key: u for u in units}.get(a.unit)
            if unit is None:
                print(f"error: no unit {a.unit!r} in profile {prof.name}", file=sys.stderr)
                return 2
            try:
                info = run_unit(unit, root, lock=not a.no_lock)
            except UnitBusy as e:
                print(f"error: {e}", file=sys.stderr)
                return 3
            print(f"[unit {unit.key}] done: {json.dumps(info, default=str)[:400]}", flush=True)
            return 0
        else:
            outputs = run(prof, root, a.device, a.jobs, a.only, executor=a.executor, ray_address=a.ray_address)
    except (ValueError, FileNotFoundError, ExecutorError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print("\nOutputs:")
    for k, v in outputs.items():
        print(f"  {k}: {v}")
    return 1 if outputs.get("failed") else 0


if __name__ == "__main__":
    sys.exit(main())
