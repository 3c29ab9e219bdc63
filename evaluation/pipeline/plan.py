"""The pipeline's plan: the graph of units a profile asks for, and which of them are done.

:func:`plan` lists every unit of a profile (one dataset, one VAE per head set and dataset share,
one agent per scenario x method x seed, one evaluation per scenario x table row, ...) in the order
the runner starts them when they are ready. :func:`is_done` tells from a unit's final files
whether it has to run; :func:`read_units` reads ``<root>/units.csv``, the runner's record of every
unit's starts and wall time. The report reads these and the finished files; it runs nothing.

Methods are known by the registry (:data:`training.methods.METHODS`) alone: a profile names them,
the plan asks the registry what they need (their VAE, whether they learn from pixels).
"""
from __future__ import annotations

import csv
import json
import os
from dataclasses import dataclass, field
from pathlib import Path

from .profiles import Profile

UNIT_COLUMNS = ["unit", "stage", "status", "start", "wall_s", "starts", "wall_s_all", "log", "error"]
"""units.csv: ``start`` (epoch s) and ``wall_s`` are the unit's last start; ``starts`` and ``wall_s_all`` count
every start since it was last done (a unit stopped and resumed from its checkpoint: the run's whole cost);
``error`` says why a ``failed`` start failed (the unit, and under Ray the node and Ray's error)."""


@dataclass
class Unit:
    """One job of the graph: ``kind`` is the function that runs it (``_run_<kind>`` of the runner), ``args`` its
    inputs."""

    key: str
    kind: str
    args: dict
    deps: list[str] = field(default_factory=list)
    slots: int = 1

    @property
    def stage(self) -> str:
        return self.key.split("/")[0]


def learns_from_pixels(method: str) -> bool:
    """Whether the registry's ``method`` learns its own encoder from the BEV (no frozen VAE): the costly agents."""
    from training.methods import names

    return method in names("pixels")


def _vae_name(heads, fraction_name: str = "") -> str:
    from training.representations import heads_name

    return heads_name(heads) + (f"_{fraction_name}" if fraction_name else "")


def _fraction_heads(profile: Profile) -> tuple[str, ...]:
    """The heads of the dataset-size ablation's VAEs: those of the method trained on them."""
    from training.methods import get

    return tuple(get(profile.fraction_method).representation.heads)


def _threads(profile: Profile) -> int:
    return max(1, (os.cpu_count() or 1) // max(1, profile.jobs)) if profile.jobs > 1 else 0


def curve_dir(profile: Profile) -> str:
    """Folder (under the root) of the curves' agents: ``rl`` when they are the tables' agents, else ``rl_<control>``."""
    return "rl" if profile.curve_control == profile.control else f"rl_{profile.curve_control}"


def dataset_size_methods(profile: Profile) -> list[str]:
    """The dataset-size figure's rows: the baselines and the fraction method on the full data, then the fraction
    method on each share (none without shares)."""
    if not profile.fractions:
        return []
    m = profile.fraction_method
    return list(profile.fraction_baselines) + [m] + [f"{m}_{n}" for n in profile.fractions]


def plan(profile: Profile, root, device: str = "auto") -> list[Unit]:
    """Every unit of `profile` in the order they are started when ready (tables' agents first)."""
    from training.methods import vae_heads
    from training.vae.model import HEADS

    profile.validate()  # a profile made in code has not been through load_profile
    root = Path(root)
    curve_methods = list(dict.fromkeys(profile.ablation_methods + profile.table_methods))
    all_methods = list(dict.fromkeys(profile.table_methods + profile.ablation_methods
                                     + ([profile.fraction_method] if profile.fractions else [])))
    # VAEs: one per head set any method needs, and the dataset-size ablation's shares of the fraction method's VAE
    vaes: dict[str, dict] = {}
    for heads in vae_heads(all_methods):
        vaes[_vae_name(heads)] = {"heads": list(heads), "fraction": 1.0}
    for name, share in profile.fractions.items():
        heads = _fraction_heads(profile)
        vaes[_vae_name(heads, name)] = {"heads": list(heads), "fraction": float(share)}
    # the dataset, when a VAE to train or the latent figures need it (a profile of pixel methods alone has none)
    units = ([Unit("dataset", "dataset", {"out": str(root / "data"), "config": {**profile.dataset, "frames": profile.frames},
                                          "workers": profile.workers}, slots=max(1, profile.workers))]
             if (vaes and not profile.vae_from) or profile.latent_figures else [])
    table_vaes = {_vae_name(h) for h in vae_heads(profile.table_methods)}
    later_vaes = []  # the VAEs only the ablations need start after the tables' agents
    for name, v in vaes.items():
        if profile.vae_from:  # finished VAEs copied in (Profile.vae_from)
            units.append(Unit(f"vae/{name}", "vae_copy", {"src": str(Path(profile.vae_from) / name),
                                                         "out": str(root / "vae" / name)}))
            continue
        over = {**profile.vae_overrides, "heads": v["heads"], "data": str(root / "data"), "device": device,
                "fraction": v["fraction"], "progress": False}
        if profile.vae_max_steps:
            over["max_steps"] = profile.vae_max_steps
        if _threads(profile):
            over["threads"] = _threads(profile)
        (units if name in table_vaes else later_vaes).append(
            Unit(f"vae/{name}", "vae", {"profile": profile.vae_profile, "over": over, "out": str(root / "vae" / name)},
                 deps=["dataset"]))

    def agent(scenario, label, method, seed, control, sub="rl", encoder_vae=None, table=False) -> Unit:
        from training.methods import get as get_method

        rep = get_method(method).representation
        deps = []
        over = {**profile.rl_overrides, **profile.method_overrides.get(method, {})}
        if getattr(rep, "kind", "") == "frozen_vae":
            vname = encoder_vae or _vae_name(rep.heads)
            deps.append(f"vae/{vname}")
            if encoder_vae:
                over["encoder"] = str(root / "vae" / vname / "vae.pt")
        cfg = {**over, "scenario": scenario, "method": method, "vae_dir": str(root / "vae"),
               "control": get_method(method).control_under(control),
               "total_steps": profile.rl_steps, "num_envs": profile.num_envs, "seed": seed,
               "aggressive": profile.aggressive.get(scenario, 0.2), "device": device,
               "curriculum": [dict(s) for s in profile.curriculum]}
        if profile.snapshots and table:  # the tables' agents: snapshots to choose from (Profile.snapshots)
            cfg["keep_snapshots"] = profile.snapshots
        return Unit(f"{sub}/{scenario}/{label}/seed{seed}", "rl",
                    {"config_file": profile.rl_config, "config": cfg,
                     "out": str(root / sub / scenario / label / f"seed{seed}")}, deps=deps)

    table_rl, curve_rl = [], []
    curve_sub = curve_dir(profile)
    for seed in profile.seeds:  # seed-major: every method gets its first seed before any gets its second
        for scenario in profile.scenarios:
            for m in profile.table_methods:
                table_rl.append(agent(scenario, m, m, seed, profile.control, table=True))
            for m in curve_methods:
                if curve_sub != "rl" or m not in profile.table_methods:
                    curve_rl.append(agent(scenario, m, m, seed, profile.curve_control, curve_sub))
            for name in profile.fractions:
                curve_rl.append(agent(scenario, f"{profile.fraction_method}_{name}", profile.fraction_method, seed,
                                      profile.curve_control, curve_sub,
                                      encoder_vae=_vae_name(_fraction_heads(profile), name)))
    if profile.latent_figures:
        full = _vae_name(HEADS)  # Fig. 9: the VAE with every head
        units.append(Unit("figures/latent", "latent", {"vae": str(root / "vae" / full / "vae.pt"),
                                                       "data": str(root / "data"),
                                                       "out": str(root / "figures" / "latent")},
                          deps=["dataset", f"vae/{full}"]))
    pixel = lambda u: learns_from_pixels(u.args["config"]["method"])  # noqa: E731
    ev_env = eval_env(profile)
    # the snapshot selection of every table agent on validation seeds (Profile.snapshots), right after it
    selections = {}
    if profile.snapshots:
        for u in table_rl:
            c = u.args["config"]
            selections[u.key] = Unit("select/" + u.key.split("/", 1)[1], "select",
                                     {"run": u.args["out"], "scenario": c["scenario"], "aggressive": c["aggressive"],
                                      "vehicles": profile.eval_vehicles, "episodes": profile.select_episodes,
                                      "control": c["control"], "device": device, "workers": profile.workers,
                                      "env": ev_env}, deps=[u.key], slots=max(1, profile.workers))
    with_selection = lambda us: [x for u in us for x in (u, selections.get(u.key)) if x is not None]  # noqa: E731
    # the cheap agents first (frozen-VAE states) and their tables; the pixel methods' agents after them
    units += with_selection([u for u in table_rl if not pixel(u)]) + later_vaes

    # evaluations (before the curves' agents, so the tables come first): one unit per scenario x row, all rows of
    # a table in one folder (the scheduler runs one unit per folder at a time)
    ev_common = {"runs": profile.eval_runs, "episodes": profile.eval_episodes, "vehicles": profile.eval_vehicles,
                 "control": profile.control, "device": device, "workers": profile.workers, "seeds_as_runs": True,
                 "env": ev_env}
    targets = [(sc, sc, "eval") for sc in profile.scenarios]
    if profile.generalise and "intersection5" in profile.scenarios:
        targets.append(("intersection5", "intersection4", "generalise"))

    def table_rows(trained_on: str) -> list[tuple[str, list[str], list[str]]]:
        """(label, policies, units they need) of every table row: references, then one policy per seed of a method."""
        rows = [(r, [r], []) for r in profile.references]
        stage, policy = ("select", "policy_selected.pt") if profile.snapshots else ("rl", "policy.pt")
        return rows + [(m, [str(root / "rl" / trained_on / m / f"seed{s}" / policy) for s in profile.seeds],
                        [f"{stage}/{trained_on}/{m}/seed{s}" for s in profile.seeds]) for m in profile.table_methods]

    for trained_on, scenario, kind in targets:
        folder = root / "eval" / ("generalise" if kind == "generalise" else scenario)
        for label, pols, deps in table_rows(trained_on):
            key = f"{kind}/{scenario}/{label}"
            units.append(Unit(key, "evaluate", {**ev_common, "policies": pols, "label": label, "scenario": scenario,
                                                "aggressive": profile.aggressive.get(scenario, 0.2),
                                                "out": str(folder), "generalise": kind == "generalise"},
                              deps=deps, slots=max(1, profile.workers)))
    # then the curves' frozen-VAE agents (whole figures early) and the recordings (one unit per row, so those of the
    # frozen-VAE agents come before the pixel methods' agents have trained), the pixel methods' agents last
    units += [u for u in curve_rl if not pixel(u)]
    if profile.record:
        for scenario in profile.scenarios:
            for label, pols, deps in table_rows(scenario):  # the first seed's agent of each row
                units.append(Unit(f"record/{scenario}/{label}", "evaluate",
                                  {"policies": pols[:1], "label": label, "scenario": scenario, "runs": 1,
                                   "episodes": profile.record, "vehicles": [max(profile.eval_vehicles)],
                                   "control": profile.control, "device": device, "workers": 1, "seeds_as_runs": False,
                                   "env": ev_env, "aggressive": profile.aggressive.get(scenario, 0.2),
                                   "record": profile.record, "out": str(root / "eval" / f"recordings_{scenario}"),
                                   "generalise": False}, deps=deps[:1]))
    units += with_selection([u for u in table_rl if pixel(u)]) + [u for u in curve_rl if pixel(u)]
    return units


def eval_env(profile: Profile) -> dict:
    """The env overrides of every evaluation: the agents' observation and action settings (bev, ego, decision_s of
    ``rl_config`` + ``rl_overrides``, which the learned rows inherit anyway), so that the reference rows run the same
    episodes, then ``eval_env``."""
    from sumo_bev.config import deep_merge, load_yaml

    env = deep_merge((load_yaml(profile.rl_config) if profile.rl_config else {}).get("env") or {},
                     profile.rl_overrides.get("env") or {})
    return deep_merge({k: env[k] for k in ("bev", "ego", "decision_s") if k in env}, profile.eval_env)


# --------------------------------------------------------------------------------------
# done or not
# --------------------------------------------------------------------------------------


def agent_finished(run_dir, total_steps: int) -> bool:
    """Whether the training run in ``run_dir`` reached ``total_steps`` decisions: its ``summary.json`` says so (the
    trainer writes it at the end of every start, just after a finished run's ``policy.pt``)."""
    s = Path(run_dir) / "summary.json"
    return s.is_file() and int(json.loads(s.read_text()).get("steps", 0)) >= int(total_steps)


def is_done(unit: Unit, binaries: bool = True) -> bool:
    """Whether the unit's final files exist (nothing else is needed to skip it).

    binaries=False: without the model files (``vae.pt``, ``policy.pt``), which a published copy of a run leaves out:
    whether the unit finished, as its records (summaries, results) tell."""
    a = unit.args
    out = Path(a.get("out", a.get("run", "")))
    if unit.kind == "dataset":
        mp = out / "manifest.json"
        return mp.is_file() and int(json.loads(mp.read_text()).get("frames", 0)) >= int(a["config"]["frames"])
    if unit.kind in ("vae", "vae_copy"):
        return (not binaries or (out / "vae.pt").is_file()) and (out / "summary.json").is_file()
    if unit.kind == "rl":
        return (not binaries or (out / "policy.pt").is_file()) and agent_finished(out, a["config"]["total_steps"])
    if unit.kind == "evaluate":
        res = out / "results.csv"
        if not res.is_file():
            return False
        label = a["label"] or None
        with res.open(newline="") as f:
            have = {(r["method"], int(r["vehicles"]), int(r["run"])) for r in csv.DictReader(f)}
        labels = [label] if label else [_label_of(p) for p in a["policies"]]
        return all((lb, int(v), r) in have for lb in labels for v in a["vehicles"] for r in range(int(a["runs"])))
    if unit.kind == "select":
        return (not binaries or (out / "policy_selected.pt").is_file()) and (out / "selection.json").is_file()
    if unit.kind == "latent":
        return (out / "latent_violin.png").is_file() and (out / "latent_traversal.png").is_file()
    raise ValueError(f"unknown unit kind {unit.kind!r}")


def _label_of(policy: str) -> str:
    """The table label a policy path gets without --label: its method (training.train layout: <method>/seed<k>)."""
    p = Path(policy)
    return p.parent.parent.name if p.suffix == ".pt" else str(policy)


def read_units(path) -> dict:
    """units.csv as {unit: row}; rows written before ``starts`` / ``wall_s_all`` existed count one start."""
    path = Path(path)
    if not path.is_file():
        return {}
    with path.open(newline="") as f:
        return {r["unit"]: {**r, "start": float(r["start"]), "wall_s": float(r["wall_s"]),
                            "starts": int(r.get("starts") or 1), "wall_s_all": float(r.get("wall_s_all") or r["wall_s"])}
                for r in csv.DictReader(f)}


def finished_units(units: list[Unit], root) -> set[str]:
    """Keys of the units that have finished, as the report counts them: their records say so (:func:`is_done`
    without the model files), or ``units.csv`` last recorded them done (the dataset, which is never published).
    A published copy of a run, without its dataset and model files, reads as finished as the run itself."""
    recorded = read_units(Path(root) / "units.csv")
    return {u.key for u in units if is_done(u, binaries=False) or recorded.get(u.key, {}).get("status") == "done"}
