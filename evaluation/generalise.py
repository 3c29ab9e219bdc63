"""Generalisation (paper §V-G, Table IV): policies trained on one scenario, evaluated on another, no further training.

    python -m evaluation.generalise --policy runs/rl/intersection5/ours/seed0/policy.pt \\
        --policy runs/rl/intersection5/dqn_rec/seed0/policy.pt --out runs/eval/generalise

Same protocol, options and output files as :mod:`evaluation.evaluate` (the default test
scenario is ``intersection4``, held out from the dataset and from training); ``tables.md``
starts with one Table IV-shaped table (blocks of rows per metric: crash %, success %,
red-light passing %; columns = vehicle counts) followed by the per-metric tables.
``config.json`` records the training scenario of every policy.
"""
from __future__ import annotations

import sys
from pathlib import Path

from evaluation.evaluate import build_parser, run_cli


def training_scenarios(policies) -> dict:
    """policy spec -> the scenario it was trained on (None for scripted policies)."""
    from evaluation.policies import is_scripted
    from training.policy_file import read_policy_file

    out = {}
    for p in policies:
        if is_scripted(p):
            out[str(p)] = None
            continue
        out[str(p)] = (read_policy_file(p)["config"] or {}).get("scenario")
    return out


def generalisation_title(trained: dict, scenario) -> str:
    """The tables' title: where the policies were trained (``trained``: policy -> scenario) and where evaluated."""
    srcs = sorted({str(s) for s in trained.values() if s})
    return f"Generalisation: trained on {', '.join(srcs) or '?'}, evaluated on {scenario} without further training"


def generalise(policies, out, scenario: str = "intersection4", **kw) -> dict:
    """:func:`evaluation.episodes.evaluate` on the held-out scenario with Table IV-shaped tables."""
    from evaluation.episodes import evaluate

    trained = training_scenarios(policies)
    extra = {"generalisation": {"evaluated_on": str(scenario), "trained_on": trained}}
    return evaluate(policies, out, scenario=scenario, style="generalise",
                    title=generalisation_title(trained, scenario), extra_config=extra, **kw)


def main(argv=None) -> int:
    ap = build_parser("python -m evaluation.generalise", __doc__.split("\n\n")[0], "intersection4")
    a = ap.parse_args(argv)
    try:
        trained = training_scenarios(a.policy)
    except (FileNotFoundError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    same = [p for p, s in trained.items() if s is not None and Path(str(s)).stem == Path(str(a.scenario)).stem]
    if same:
        print(f"warning: {', '.join(same)} {'was' if len(same) == 1 else 'were'} trained on {a.scenario} itself: "
              f"this is not a generalisation test", file=sys.stderr)
    title = generalisation_title(trained, a.scenario)
    extra = {"generalisation": {"evaluated_on": str(a.scenario), "trained_on": trained}}
    return run_cli(a, style="generalise", title=title, extra_config=extra)


if __name__ == "__main__":
    sys.exit(main())
