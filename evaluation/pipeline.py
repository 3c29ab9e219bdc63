"""The paper's experiments end to end: dataset -> VAEs -> agents -> tables, curves, figures, report.

    python -m evaluation.pipeline --profile demo       # make demo: small, minutes on a laptop CPU
    python -m evaluation.pipeline --profile cpu        # make reproduce: the paper's experiments, reduced for a CPU
    python -m evaluation.pipeline --profile paper      # make reproduce PROFILE=paper: paper scale, for a GPU
    python -m evaluation.pipeline --profile cpu --plan # what is done, what is left, and the order

The work is a graph of units (one dataset, one VAE per head set and dataset share, one agent
per scenario x method x seed, one evaluation per scenario x method, ...), run by up to
``--jobs`` processes at once, each unit when the units it needs are done. A unit is done when
its final files exist, so the pipeline resumes at the unit where it stopped, also from a fresh
clone that holds the finished files of an earlier run (the dataset, checkpoints and TensorBoard
logs are never needed for that): an interrupted VAE or agent continues from its checkpoint, an
interrupted evaluation from its ``results.csv``. Each unit logs to ``<root>/logs/<unit>.log``;
``<root>/units.csv`` holds every unit's wall time; ``<root>/README.md`` is the report (tables
next to the paper's numbers, figures, timings), rewritten at the end of every run.

Outputs under ``--root`` (default ``runs/<profile>``): ``data/``, ``vae/<heads>[_<share>]/``,
``rl/<scenario>/<method>/seed<k>/``, ``eval/<scenario>/`` (Tables I-III), ``eval/generalise/``
(Table IV), ``eval/recordings_<scenario>/``, ``figures/`` (learning curves, Fig. 9).
"""
from __future__ import annotations

import argparse
import csv
import json
import os
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from sumo_bev.config import to_dict, write_yaml

PIXEL_METHODS = ("dqn_cnn_e2e", "sac_ae", "curl")


@dataclass
class Profile:
    """Sizes of one pipeline run (every field is reported in ``<root>/profile.yaml``)."""

    name: str
    frames: int
    """Dataset frames (paper: ~200k)."""
    vae_profile: str
    """'cpu' or 'paper' (training/vae.py PROFILES)."""
    vae_max_steps: int
    """Cap on VAE optimisation steps (0 = the profile's epochs)."""
    table_methods: list[str]
    """The methods of Tables I-IV and of the state-of-the-art curves (paper Fig. 6)."""
    scenarios: list[str]
    """Training scenarios of the agents (the VAE sees roundabout + intersection5)."""
    seeds: list[int]
    rl_steps: int
    """Agent decisions per run, the same for every method."""
    curriculum: list[dict]
    ablation_methods: list[str] = field(default_factory=list)
    """The head ablation (paper Fig. 5): learning curves only."""
    fractions: dict = field(default_factory=dict)
    """Dataset-size ablation (paper Fig. 8): name -> share of the training episodes of a full-head VAE; the agent
    ``ours_<name>`` is ``ours`` on it (curves beside ``ours`` and ``dqn_rec`` on the full dataset)."""
    control: str = "speed"
    """Control of the tables' agents (the paper's tables: DQN on acceleration, tracker on steering)."""
    curve_control: str = "speed"
    """Control of the curves' agents (the paper's charts: 'full'). When it differs from ``control`` the curves'
    methods are trained a second time under ``rl_<curve_control>/``."""
    num_envs: int = 2
    jobs: int = 1
    """Units at once (processes); an evaluation unit takes ``workers`` of them."""
    eval_vehicles: list[int] = field(default_factory=lambda: [10, 50, 100])
    eval_runs: int = 3
    """Runs per table cell; with several training seeds, run i is the agent of seed i (so runs = seeds)."""
    eval_episodes: int = 100
    aggressive: dict = field(default_factory=lambda: {"roundabout": 0.2, "intersection5": 0.5, "intersection4": 0.5})
    """Aggressive share in training and evaluation (the paper's 5-way tables use 50 %)."""
    generalise: bool = True
    """Evaluate intersection5 agents on intersection4 (paper Table IV)."""
    record: int = 1
    """Recorded evaluation episodes per table method and scenario (GIFs, 100 vehicles)."""
    workers: int = 2
    """Parallel processes of the dataset builder and of each evaluation."""
    references: list[str] = field(default_factory=lambda: ["rule", "autopilot", "always_brake"])
    """Reference rows of every table (privileged drivers = ceiling, always_brake = floor)."""
    rl_config: str = ""
    """DQNConfig YAML the agents start from (before the fields the profile sets)."""
    method_overrides: dict = field(default_factory=dict)
    """DQNConfig fields per method on top of ``rl_config`` (e.g. the pixel methods' ``train_every``)."""
    dataset: dict = field(default_factory=dict)
    """DatasetConfig fields on top of its defaults (besides ``frames``)."""
    vae_overrides: dict = field(default_factory=dict)
    """VAEConfig fields on top of ``vae_profile``."""
    rl_overrides: dict = field(default_factory=dict)
    """DQNConfig fields for every agent, on top of ``rl_config`` (``method_overrides`` go on top of these)."""
    eval_env: dict = field(default_factory=dict)
    """EnvConfig overrides of every evaluation (on top of what the policies were trained with)."""
    latent_figures: bool = True
    """Paper Fig. 9 (latent violins and traversals) of the full-head VAE."""
    description: str = ""
    """What this profile cuts from the paper's protocol, and why (copied into the report)."""


_CURRICULUM = [{"vehicles": 0, "steps": 2_000}, {"vehicles": 10, "steps": 7_000}, {"vehicles": 50, "steps": 14_000},
               {"vehicles": 100, "steps": 0}]
_HEAD_ABLATION = ["dqn_rec", "dqn_rec_plan", "dqn_rec_pred", "dqn_rec_plan_pred", "ours"]
_TABLE_METHODS = ["dqn_cnn_e2e", "sac_ae", "curl", "dqn_rec", "ours"]

PROFILES = {
    "demo": Profile(
        name="demo", frames=3000, vae_profile="cpu", vae_max_steps=300, table_methods=["ours"],
        scenarios=["intersection5"], seeds=[0], rl_steps=2000,
        curriculum=[{"vehicles": 0, "steps": 500}, {"vehicles": 10, "steps": 500}, {"vehicles": 50, "steps": 500},
                    {"vehicles": 100, "steps": 0}],
        eval_vehicles=[10, 100], eval_runs=1, eval_episodes=5, generalise=False, record=1, references=["rule"],
        latent_figures=False, description="A smoke run of every stage in minutes; its numbers mean nothing."),
    "cpu": Profile(
        name="cpu", frames=20000, vae_profile="cpu", vae_max_steps=0, table_methods=list(_TABLE_METHODS),
        ablation_methods=list(_HEAD_ABLATION), fractions={"half": 0.5, "quarter": 0.25},
        scenarios=["roundabout", "intersection5"], seeds=[0, 1, 2], rl_steps=45_000, curriculum=list(_CURRICULUM),
        num_envs=1, jobs=3, eval_runs=3, eval_episodes=30, rl_config="training/configs/cpu_drive.yaml",
        method_overrides={m: {"train_every": 4, "batch_size": 32} for m in PIXEL_METHODS},
        description=(
            "The paper's protocol cut to about a working day on a 2-core CPU: a 20 k-frame dataset and the CPU VAE "
            "(ResNet-18 at 1/4 width, 8 epochs); 45 k decisions per agent (0.5 s each, 6.25 h simulated) for every "
            "method with the CPU driving recipe (training/configs/cpu_drive.yaml: speed control, headway term); 3 "
            "seeds; the curves' agents are the tables' agents (speed control; the paper's charts use full control); "
            "the pixel methods (dqn_cnn_e2e, sac_ae, curl) train on the Nature-DQN schedule, one gradient step on 32 "
            "transitions per 4 decisions, instead of one on 64 per decision (their CNN update is 87-95 % of their "
            "step; dqn_cnn_e2e ran at 8-9 decisions/s with 64 per 4 decisions beside three other jobs, about 1.5 h "
            "an agent, and a batch of 32 costs a third to a half of one of 64): 8 sampled transitions per stored one "
            "against the frozen-VAE methods' 64; tables of 3 runs x 30 episodes (the paper: x 100), run i = the "
            "agent of training seed i.")),
    "paper": Profile(
        name="paper", frames=200_000, vae_profile="paper", vae_max_steps=0, table_methods=list(_TABLE_METHODS),
        ablation_methods=list(_HEAD_ABLATION), fractions={"half": 0.5, "quarter": 0.25},
        scenarios=["roundabout", "intersection5"], seeds=[0, 1, 2, 3, 4], rl_steps=500_000,
        curriculum=[{"vehicles": 0, "steps": 50_000}, {"vehicles": 10, "steps": 100_000},
                    {"vehicles": 50, "steps": 150_000}, {"vehicles": 100, "steps": 0}], curve_control="full",
        num_envs=4, jobs=2, workers=4, description="The paper's scale, for a GPU machine."),
}


# --------------------------------------------------------------------------------------
# the units
# --------------------------------------------------------------------------------------


@dataclass
class Unit:
    """One job of the graph: ``kind`` is the function that runs it (``_run_<kind>``), ``args`` its inputs."""

    key: str
    kind: str
    args: dict
    deps: list[str] = field(default_factory=list)
    slots: int = 1

    @property
    def stage(self) -> str:
        return self.key.split("/")[0]


def _vae_name(heads, fraction_name: str = "") -> str:
    from training.representations import heads_name

    return heads_name(heads) + (f"_{fraction_name}" if fraction_name else "")


def _threads(profile: Profile) -> int:
    return max(1, (os.cpu_count() or 1) // max(1, profile.jobs)) if profile.jobs > 1 else 0


def curve_dir(profile: Profile) -> str:
    """Folder (under the root) of the curves' agents: ``rl`` when they are the tables' agents, else ``rl_<control>``."""
    return "rl" if profile.curve_control == profile.control else f"rl_{profile.curve_control}"


def dataset_size_methods(profile: Profile) -> list[str]:
    """The dataset-size figure's rows: dqn_rec and ours on the full data, ours on each share (none without shares)."""
    return (["dqn_rec", "ours"] + [f"ours_{n}" for n in profile.fractions]) if profile.fractions else []


def plan(profile: Profile, root, device: str = "auto") -> list[Unit]:
    """Every unit of `profile` in the order they are started when ready (tables' agents first)."""
    from training.methods import METHODS, vae_heads

    unknown = [m for m in profile.table_methods + profile.ablation_methods if m not in METHODS]
    if unknown:
        raise ValueError(f"profile {profile.name!r}: unknown method(s) {unknown} (known: {', '.join(METHODS)})")
    root = Path(root)
    units = [Unit("dataset", "dataset", {"out": str(root / "data"), "config": {**profile.dataset, "frames": profile.frames},
                                         "workers": profile.workers}, slots=max(1, profile.workers))]
    curve_methods = list(dict.fromkeys(profile.ablation_methods + profile.table_methods))
    all_methods = list(dict.fromkeys(profile.table_methods + profile.ablation_methods
                                     + (["ours"] if profile.fractions else [])))
    # VAEs: one per head set any method needs, and the dataset-size ablation's shares of the full-head VAE
    vaes: dict[str, dict] = {}
    for heads in vae_heads(all_methods):
        vaes[_vae_name(heads)] = {"heads": list(heads), "fraction": 1.0}
    for name, share in profile.fractions.items():
        vaes[_vae_name(("rec", "plan", "pred"), name)] = {"heads": ["rec", "plan", "pred"], "fraction": float(share)}
    table_vaes = {_vae_name(h) for h in vae_heads(profile.table_methods)}
    later_vaes = []  # the VAEs only the ablations need start after the tables' agents
    for name, v in vaes.items():
        over = {**profile.vae_overrides, "heads": v["heads"], "data": str(root / "data"), "device": device,
                "fraction": v["fraction"], "progress": False}
        if profile.vae_max_steps:
            over["max_steps"] = profile.vae_max_steps
        if _threads(profile):
            over["threads"] = _threads(profile)
        (units if name in table_vaes else later_vaes).append(
            Unit(f"vae/{name}", "vae", {"profile": profile.vae_profile, "over": over, "out": str(root / "vae" / name)},
                 deps=["dataset"]))

    def agent(scenario, label, method, seed, control, sub="rl", encoder_vae=None) -> Unit:
        from training.methods import get as get_method

        rep = get_method(method).representation
        deps = []
        over = {**profile.rl_overrides, **profile.method_overrides.get(method, {})}
        if getattr(rep, "kind", "") == "frozen_vae":
            vname = encoder_vae or _vae_name(rep.heads)
            deps.append(f"vae/{vname}")
            if encoder_vae:
                over["encoder"] = str(root / "vae" / vname / "vae.pt")
        cfg = {**over, "scenario": scenario, "method": method, "vae_dir": str(root / "vae"), "control": control,
               "total_steps": profile.rl_steps, "num_envs": profile.num_envs, "seed": seed,
               "aggressive": profile.aggressive.get(scenario, 0.2), "device": device,
               "curriculum": [dict(s) for s in profile.curriculum]}
        return Unit(f"{sub}/{scenario}/{label}/seed{seed}", "rl",
                    {"config_file": profile.rl_config, "config": cfg,
                     "out": str(root / sub / scenario / label / f"seed{seed}")}, deps=deps)

    table_rl, curve_rl = [], []
    curve_sub = curve_dir(profile)
    for seed in profile.seeds:  # seed-major: every method gets its first seed before any gets its second
        for scenario in profile.scenarios:
            for m in profile.table_methods:
                table_rl.append(agent(scenario, m, m, seed, profile.control))
            for m in curve_methods:
                if curve_sub != "rl" or m not in profile.table_methods:
                    curve_rl.append(agent(scenario, m, m, seed, profile.curve_control, curve_sub))
            for name in profile.fractions:
                curve_rl.append(agent(scenario, f"ours_{name}", "ours", seed, profile.curve_control, curve_sub,
                                      encoder_vae=_vae_name(("rec", "plan", "pred"), name)))
    if profile.latent_figures:
        units.append(Unit("figures/latent", "latent", {"vae": str(root / "vae" / "rec_plan_pred" / "vae.pt"),
                                                       "data": str(root / "data"),
                                                       "out": str(root / "figures" / "latent")},
                          deps=["dataset", "vae/rec_plan_pred"]))
    # the cheap agents first (frozen-VAE states) and their tables; the pixel methods' agents after them
    units += [u for u in table_rl if u.args["config"]["method"] not in PIXEL_METHODS] + later_vaes

    # evaluations (before the curves' agents, so the tables come first): one unit per scenario x row, all rows of
    # a table in one folder (the scheduler runs one unit per folder at a time)
    ev_env = eval_env(profile)
    ev_common = {"runs": profile.eval_runs, "episodes": profile.eval_episodes, "vehicles": profile.eval_vehicles,
                 "control": profile.control, "device": device, "workers": profile.workers, "seeds_as_runs": True,
                 "env": ev_env}
    targets = [(sc, sc, "eval") for sc in profile.scenarios]
    if profile.generalise and "intersection5" in profile.scenarios:
        targets.append(("intersection5", "intersection4", "generalise"))

    def table_rows(trained_on: str) -> list[tuple[str, list[str], list[str]]]:
        """(label, policies, units they need) of every table row: references, then one policy per seed of a method."""
        rows = [(r, [r], []) for r in profile.references]
        return rows + [(m, [str(root / "rl" / trained_on / m / f"seed{s}" / "policy.pt") for s in profile.seeds],
                        [f"rl/{trained_on}/{m}/seed{s}" for s in profile.seeds]) for m in profile.table_methods]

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
    pixel = lambda u: u.args["config"]["method"] in PIXEL_METHODS  # noqa: E731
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
    units += [u for u in table_rl if pixel(u)] + [u for u in curve_rl if pixel(u)]
    return units


def eval_env(profile: Profile) -> dict:
    """The env overrides of every evaluation: the agents' observation and action settings (bev, ego, decision_s of
    ``rl_config`` + ``rl_overrides``, which the learned rows inherit anyway), so that the reference rows run the same
    episodes, then ``eval_env``."""
    from sumo_bev.config import deep_merge, load_yaml

    env = deep_merge((load_yaml(profile.rl_config) if profile.rl_config else {}).get("env") or {},
                     profile.rl_overrides.get("env") or {})
    return deep_merge({k: env[k] for k in ("bev", "ego", "decision_s") if k in env}, profile.eval_env)


def is_done(unit: Unit) -> bool:
    """Whether the unit's final files exist (nothing else is needed to skip it)."""
    a = unit.args
    out = Path(a.get("out", ""))
    if unit.kind == "dataset":
        mp = out / "manifest.json"
        return mp.is_file() and int(json.loads(mp.read_text()).get("frames", 0)) >= int(a["config"]["frames"])
    if unit.kind == "vae":
        return (out / "vae.pt").is_file() and (out / "summary.json").is_file()
    if unit.kind == "rl":
        s = out / "summary.json"
        return (out / "policy.pt").is_file() and s.is_file() and \
            int(json.loads(s.read_text()).get("steps", 0)) >= int(a["config"]["total_steps"])
    if unit.kind == "evaluate":
        res = out / "results.csv"
        if not res.is_file():
            return False
        label = a["label"] or None
        with res.open(newline="") as f:
            have = {(r["method"], int(r["vehicles"]), int(r["run"])) for r in csv.DictReader(f)}
        labels = [label] if label else [_label_of(p) for p in a["policies"]]
        return all((lb, int(v), r) in have for lb in labels for v in a["vehicles"] for r in range(int(a["runs"])))
    if unit.kind == "latent":
        return (out / "latent_violin.png").is_file() and (out / "latent_traversal.png").is_file()
    raise ValueError(f"unknown unit kind {unit.kind!r}")


def _label_of(policy: str) -> str:
    """The table label a policy path gets without --label: its method (training.dqn layout: <method>/seed<k>)."""
    p = Path(policy)
    return p.parent.parent.name if p.suffix == ".pt" else str(policy)


# --------------------------------------------------------------------------------------
# running one unit (in this process)
# --------------------------------------------------------------------------------------


def _run_dataset(a: dict):
    from sumo_bev.config import from_dict
    from sumo_bev.dataset import DatasetConfig, build

    man = build(a["out"], from_dict(DatasetConfig, a["config"], "profile.dataset"), workers=a["workers"], progress=False)
    return {"frames": man["frames"]}


def _run_vae(a: dict):
    from training.vae.config import make_config
    from training.vae.train import train

    summary = train(make_config(a["profile"], **a["over"]), a["out"])
    return summary.get("val", {})


def _run_rl(a: dict):
    from training.loop import train
    from training.train import make_config

    summary = train(make_config(a["config_file"] or None, **a["config"]), a["out"])
    return {k: summary.get(k) for k in ("steps", "episodes", "steps_per_s")}


def _run_evaluate(a: dict):
    from evaluation.evaluate import evaluate
    from evaluation.generalise import generalise

    kw = dict(scenario=a["scenario"], vehicles=a["vehicles"], runs=a["runs"], episodes=a["episodes"],
              aggressive=a["aggressive"], control=a["control"], device=a["device"], workers=a["workers"],
              threads=1, progress=False, seeds_as_runs=a["seeds_as_runs"], record=a.get("record", 0),
              env=a.get("env") or None)
    labels = [a["label"]] * len(a["policies"]) if a["label"] else None
    fn = generalise if a["generalise"] else evaluate
    res = fn(a["policies"], a["out"], labels=labels, **kw)
    return {"units_run": res["units_run"], "gifs": len(res.get("gifs") or [])}


def _run_latent(a: dict):
    from training.latent import make_figures

    return make_figures(a["vae"], a["data"], a["out"])


class UnitBusy(RuntimeError):
    """Another live process is running this unit (a second pipeline on the same root)."""


def _lock_path(root, key: str) -> Path:
    return Path(root) / "locks" / (key.replace("/", "__") + ".pid")


def unit_holder(root, key: str) -> int | None:
    """The pid of a live process that holds the unit's lock, else None (no lock, or a stale one)."""
    try:
        pid = int(_lock_path(root, key).read_text().strip())
    except (OSError, ValueError):
        return None
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return None
    except PermissionError:
        pass
    return pid


def run_unit(unit: Unit, root) -> dict:
    """Run one unit in this process under its lock (``<root>/locks/<unit>.pid``): a unit another live process
    runs raises UnitBusy; a lock left by a dead process is taken over."""
    path = _lock_path(root, unit.key)
    path.parent.mkdir(parents=True, exist_ok=True)
    for _ in range(2):
        try:
            fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
            break
        except FileExistsError:
            holder = unit_holder(root, unit.key)
            if holder is not None and holder != os.getpid():
                raise UnitBusy(f"unit {unit.key} is being run by process {holder}") from None
            path.unlink(missing_ok=True)
    else:
        raise UnitBusy(f"unit {unit.key}: could not take {path}")
    os.write(fd, str(os.getpid()).encode())
    os.close(fd)
    try:
        return globals()[f"_run_{unit.kind}"](unit.args)
    finally:
        path.unlink(missing_ok=True)


# --------------------------------------------------------------------------------------
# the scheduler
# --------------------------------------------------------------------------------------


def _say(msg: str):
    print(f"[pipeline {time.strftime('%H:%M:%S')}] {msg}", flush=True)


UNIT_COLUMNS = ["unit", "stage", "status", "start", "wall_s", "starts", "wall_s_all", "log"]
"""units.csv: ``start`` (epoch s) and ``wall_s`` are the unit's last start; ``starts`` and ``wall_s_all`` count
every start since it was last done (a unit stopped and resumed from its checkpoint: the run's whole cost)."""


def _record_unit(path: Path, row: dict):
    """Set ``row`` (one unit's timing: unit, stage, status, start, wall_s, log) in ``path`` (units.csv), keeping
    the other units' rows: read, change and replace under an exclusive lock, so that pipelines sharing a root do
    not drop each other's rows. A unit whose earlier row is not ``done`` (stopped, failed) adds this start to it."""
    import fcntl

    from sumo_bev.csvio import write_csv_atomic

    with open(path.with_name(path.name + ".lock"), "a") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        rows = _read_units(path)
        prev = rows.get(row["unit"])
        go_on = prev is not None and prev["status"] != "done"
        rows[row["unit"]] = {**row, "starts": prev["starts"] + 1 if go_on else 1,
                             "wall_s_all": round(prev["wall_s_all"] + row["wall_s"] if go_on else row["wall_s"], 1)}
        write_csv_atomic(path, UNIT_COLUMNS, sorted(rows.values(), key=lambda r: r["start"]))


def _read_units(path: Path) -> dict:
    """units.csv as {unit: row}; rows written before ``starts`` / ``wall_s_all`` existed count one start."""
    if not path.is_file():
        return {}
    with path.open(newline="") as f:
        return {r["unit"]: {**r, "start": float(r["start"]), "wall_s": float(r["wall_s"]),
                            "starts": int(r.get("starts") or 1), "wall_s_all": float(r.get("wall_s_all") or r["wall_s"])}
                for r in csv.DictReader(f)}


def load_profile(path) -> Profile:
    from sumo_bev.config import from_dict, load_yaml

    return from_dict(Profile, load_yaml(path), str(path))


def run(profile: Profile, root, device: str = "auto", jobs: int | None = None, only: str | None = None) -> dict:
    """Run (or resume) every unit of `profile` under `root`, then the figures and the report."""
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    write_yaml(to_dict(profile), root / "profile.yaml")
    jobs = max(1, int(jobs or profile.jobs))
    every = plan(profile, root, device)
    prefixes = [p for p in (only or "").split(",") if p]
    units = [u for u in every if not prefixes or any(u.key == p or u.key.startswith(p.rstrip("/") + "/") for p in prefixes)]
    by_key = {u.key: u for u in units}
    done = {u.key for u in every if is_done(u)}
    failed: set[str] = set()
    timing_path = root / "units.csv"

    def record(key: str, status: str, start: float, log="") -> None:  # one start of a unit, ended now
        _record_unit(timing_path, {"unit": key, "stage": by_key[key].stage, "status": status, "start": round(start, 1),
                                   "wall_s": round(time.time() - start, 1), "log": str(log)})
    (root / "logs").mkdir(exist_ok=True)
    todo = [u for u in units if u.key not in done]
    writers: dict[str, list[Unit]] = {}  # evaluation folder -> the units that write it
    for u in every:
        if u.kind == "evaluate":
            writers.setdefault(u.args["out"], []).append(u)
    _say(f"profile {profile.name}: {len(every)} units, {len(done)} done, {len(todo)} to run now, {jobs} at once; "
         f"root {root}")
    running: dict[str, tuple] = {}
    ran: list[str] = []
    t_all = time.time()
    try:
        while todo or running:
            busy = sum(by_key[k].slots for k in running)
            for u in list(todo):
                if any(d in failed for d in u.deps):
                    todo.remove(u)
                    failed.add(u.key)
                    _say(f"skip {u.key}: a unit it needs failed")
                    continue
                if not all(d in done for d in u.deps):
                    continue
                if running and busy + min(u.slots, jobs) > jobs:
                    continue
                if u.kind == "evaluate" and any(v.key in running or unit_holder(root, v.key) is not None
                                                for v in writers.get(u.args["out"], ())):
                    continue  # one writer per evaluation folder (also across pipelines on this root)
                if is_done(u):  # finished meanwhile (by another pipeline on this root)
                    todo.remove(u)
                    done.add(u.key)
                    continue
                if unit_holder(root, u.key) is not None:
                    continue  # another pipeline runs it: wait for it
                todo.remove(u)
                ran.append(u.key)
                log = root / "logs" / (u.key.replace("/", "__") + ".log")
                start = time.time()
                if jobs == 1:
                    _say(f"run {u.key}")
                    status = "done"
                    try:
                        info = run_unit(u, root)
                        _say(f"done {u.key} ({time.time() - start:.0f} s): {json.dumps(info, default=str)[:200]}")
                    except (ValueError, FileNotFoundError, RuntimeError) as e:
                        status = "failed"
                        _say(f"FAILED {u.key}: {e}")
                    except BaseException:  # stopped (Ctrl-C, SIGTERM): the next run resumes it
                        record(u.key, "stopped", start)
                        raise
                    (done if status == "done" else failed).add(u.key)
                    record(u.key, status, start)
                    continue
                cmd = [sys.executable, "-m", "evaluation.pipeline", "--root", str(root), "--device", device, "--unit", u.key]
                fh = log.open("a")
                running[u.key] = (subprocess.Popen(cmd, stdout=fh, stderr=subprocess.STDOUT), start, fh, log)
                busy += u.slots
                _say(f"start {u.key} (log {log})")
            if not running and any(unit_holder(root, u.key) is not None for u in todo):
                time.sleep(10.0)  # units held by another pipeline on this root: wait for them
                continue
            if not running:
                if todo:  # nothing can start: every remaining unit waits on a failed one
                    for u in todo:
                        failed.add(u.key)
                        _say(f"skip {u.key}: it needs a unit that did not run")
                    todo = []
                break
            time.sleep(2.0)
            for key, (proc, start, fh, log) in list(running.items()):
                if proc.poll() is None:
                    continue
                fh.close()
                del running[key]
                ok = proc.returncode == 0 and is_done(by_key[key])
                (done if ok else failed).add(key)
                record(key, "done" if ok else "failed", start, log)
                _say(f"{'done' if ok else 'FAILED'} {key} in {time.time() - start:.0f} s"
                     + ("" if ok else f" (rc {proc.returncode}; see {log})"))
    finally:  # stopped (Ctrl-C, SIGTERM) or crashed: stop the children too; they resume from their checkpoints
        for proc, _start, _fh, _log in running.values():
            proc.terminate()
        for key, (proc, start, fh, log) in running.items():
            try:
                proc.wait(timeout=60)
            except subprocess.TimeoutExpired:
                proc.kill()
            fh.close()
            record(key, "stopped", start, log)
        stopped = sys.exc_info()[0] is not None
        try:  # stopped or not: the figures and the report from what is done
            outputs = finish(profile, root)
        except Exception as e:  # noqa: BLE001 - a stopped run reports why it stopped, not this
            if not stopped:
                raise
            _say(f"figures and report not rewritten: {e}")
    outputs.update({"units": len(every), "done": len(done), "ran": len(ran), "failed": sorted(failed),
                    "wall_s_this_run": round(time.time() - t_all, 1)})
    (root / "outputs.json").write_text(json.dumps(outputs, indent=1, default=str))
    return outputs


# --------------------------------------------------------------------------------------
# figures and report (cheap; rewritten at the end of every run from whatever is done)
# --------------------------------------------------------------------------------------


CURVE_BINS = 25  # ~2 k decisions a bin: a handful of episodes per seed, so a rate is readable


def finish(profile: Profile, root: Path) -> dict:
    """Learning curves of every figure, then the report; only from finished files."""
    from evaluation.curves import make_curves

    out: dict = {"root": str(root), "figures": {}}
    fig_dir = root / "figures"
    groups = {"head_ablation": profile.ablation_methods, "state_of_the_art": profile.table_methods,
              "dataset_size": dataset_size_methods(profile)}
    curve_sub = curve_dir(profile)
    for name, methods in groups.items():
        if not methods:
            continue
        for metric in ("reward", "success", "crash"):
            for sub in dict.fromkeys([curve_sub, "rl"] if name == "state_of_the_art" else [curve_sub]):
                try:
                    res = make_curves(root / sub, fig_dir / f"{name}_{metric}.png", metric, methods=methods,
                                      seed_lines=True, finished_only=True, bins=CURVE_BINS)
                except FileNotFoundError:
                    continue
                out["figures"].setdefault(name, []).extend(res["pngs"])
                break
    from evaluation.report import write_report

    out["report"] = write_report(profile, root)
    return out


def _exit_on_sigterm(signum, frame):
    raise SystemExit(128 + signum)


def main(argv=None) -> int:
    import signal

    signal.signal(signal.SIGTERM, _exit_on_sigterm)  # so that the scheduler's cleanup runs on `kill`
    ap = argparse.ArgumentParser(prog="python -m evaluation.pipeline", description=__doc__.split("\n\n")[0])
    ap.add_argument("--profile", choices=sorted(PROFILES), default="demo")
    ap.add_argument("--root", default=None, help="output folder (default runs/<profile>)")
    ap.add_argument("--device", default="auto", help="auto | cpu | cuda")
    ap.add_argument("--jobs", type=int, default=None, help="units at once (default: the profile's)")
    ap.add_argument("--only", default=None, metavar="KEY[,KEY...]",
                    help="run only these units and the units under them (rl/roundabout = every agent of the roundabout; "
                         "the others count as done if they are)")
    ap.add_argument("--plan", action="store_true", help="list the units, done or not, and exit")
    ap.add_argument("--unit", default=None, help=argparse.SUPPRESS)  # the scheduler's child processes
    a = ap.parse_args(argv)
    prof = PROFILES[a.profile]
    root = Path(a.root or f"runs/{prof.name}")
    try:
        if a.unit:  # a child of the scheduler: the profile the parent wrote (it may be a custom one)
            prof = load_profile(root / "profile.yaml")
        if a.unit or a.plan:
            units = plan(prof, root, a.device)
            if a.plan:
                for u in units:
                    print(f"{'done' if is_done(u) else 'todo'}  {u.key}" + (f"  (needs {', '.join(u.deps)})" if u.deps else ""))
                return 0
            unit = {u.key: u for u in units}.get(a.unit)
            if unit is None:
                print(f"error: no unit {a.unit!r} in profile {prof.name}", file=sys.stderr)
                return 2
            try:
                info = run_unit(unit, root)
            except UnitBusy as e:
                print(f"error: {e}", file=sys.stderr)
                return 3
            print(f"[unit {unit.key}] done: {json.dumps(info, default=str)[:400]}", flush=True)
            return 0
        outputs = run(prof, root, a.device, a.jobs, a.only)
    except (ValueError, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print("\nOutputs:")
    for k, v in outputs.items():
        print(f"  {k}: {v}")
    return 1 if outputs.get("failed") else 0


if __name__ == "__main__":
    sys.exit(main())
