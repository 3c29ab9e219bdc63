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
  counts), one per metric;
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
import time
from pathlib import Path

import numpy as np

from sumo_bev.config import ConfigError, EnvConfig, deep_merge, merge, parse_sets
from sumo_bev.csvio import read_csv, write_csv_atomic
from sumo_bev.env import SELF_SEED_LIMIT
from sumo_bev.procs import WorkerDied

EVAL_SEED_BASE = SELF_SEED_LIMIT
RUN_STRIDE = 100_000


REFERENCES = ("rule", "autopilot", "always_brake")
"""Reference rows added to every table by default (ceiling: rule, autopilot; floor: always_brake)."""


def eval_seed(run: int, episode: int, base: int = EVAL_SEED_BASE) -> int:
    """Seed of evaluation episode `episode` of run `run`: the same for every method and vehicle count."""
    return int(base) + int(run) * RUN_STRIDE + int(episode)


EPISODE_COLUMNS = ["method", "vehicles", "run", "episode", "seed", "reward", "steps", "length_s", "success", "crash",
                   "off_road", "red_lights", "red_light", "timeout", "ego_removed", "progress_m"]
RESULT_COLUMNS = ["scenario", "method", "vehicles", "run", "episodes", "crash_pct", "success_pct", "red_light_pct",
                  "off_road_pct", "timeout_pct", "mean_reward", "mean_length_s", "red_lights_per_episode", "first_seed"]
# metric, title, better ('min' | 'max' | None), decimals
METRICS = [
    ("crash_pct", "Crash %", "min", 1),
    ("success_pct", "Success %", "max", 1),
    ("red_light_pct", "Red-light passing %", "min", 1),
    ("off_road_pct", "Off-road %", "min", 1),
    ("timeout_pct", "Timeout %", None, 1),
    ("mean_reward", "Mean episode reward", "max", 1),
    ("mean_length_s", "Mean episode length (s)", None, 1),
]
METRIC_NAMES = [m[0] for m in METRICS]
SUMMARY_COLUMNS = ["scenario", "method", "vehicles", "runs", "episodes_per_run"] + \
    [f"{m}_{s}" for m in METRIC_NAMES for s in ("mean", "std")]
# settings that must not change when an OUT directory is resumed
PROTOCOL_KEYS = ("scenario", "episodes", "aggressive", "control", "env", "seeds", "seeds_as_runs")


# --------------------------------------------------------------------------------------
# small helpers
# --------------------------------------------------------------------------------------


def write_text_atomic(path, text: str):
    from sumo_bev.atomic import write_text

    write_text(path, text, fsync=True)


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


def _f(x) -> float:
    return float(x)


# --------------------------------------------------------------------------------------
# policies and environments
# --------------------------------------------------------------------------------------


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


def _inherited_env(described: list[dict]) -> dict:
    """bev, ego and decision_s of the policies' training env overrides (observation and action semantics)."""
    found = {}
    for d in described:
        env = ((d.get("train_config") or {}).get("env") or {})
        sub = {k: env[k] for k in ("bev", "ego", "decision_s") if k in env}
        for k, v in sub.items():
            if k in found and found[k][1] != v:
                raise ValueError(f"policies were trained with different env.{k} settings ({found[k][0]}: {found[k][1]}, "
                                 f"{d['label']}: {v}): evaluate them separately")
            found[k] = (d["label"], v)
    return {k: v for k, (_, v) in found.items()}


def preflight(entries: list[dict], control: str | None, env_overrides: dict, device: str = "cpu",
              seeds_as_runs: bool = False):
    """Load every policy once (fails early, before any SUMO run); returns (policies, descriptions, control, env).

    seeds_as_runs: policies with the same label (e.g. the seeds of one method) share one table row;
    the i-th of them drives run i (see :func:`evaluate`).
    """
    from evaluation.policies import is_scripted, load_policy
    from training.policy_file import read_policy_file

    learned = [e for e in entries if not is_scripted(e["spec"])]
    controls = set()
    for e in learned:
        controls.add(read_policy_file(e["spec"])["control"])
    if control is None:
        if len(controls) > 1:
            raise ValueError(f"the policies were trained with different control modes {sorted(controls)}: "
                             f"evaluate them separately")
        control = controls.pop() if controls else "speed"
    if control not in ("full", "speed"):
        raise ValueError(f"--control must be 'full' or 'speed', got {control!r}")
    # env overrides: the policies' bev/ego (their observation and actions), then the command's
    pols, desc = [], []
    for e in entries:
        meta = None if is_scripted(e["spec"]) else read_policy_file(e["spec"])
        desc.append({"label": e["label"] or (meta["method"] if meta else e["spec"].split(":")[-1]),
                     "train_config": meta["config"] if meta else {}})
    env = deep_merge(_inherited_env(desc), env_overrides or {})
    try:
        ecfg = merge(EnvConfig(), {**env, "control": control}, "env")
    except ConfigError as ex:
        raise ConfigError(f"env override {ex}") from None
    for e in entries:
        p = load_policy(e["spec"], control=control, label=e["label"], encoder=e["encoder"], device=device, ego=ecfg.ego,
                        act=e.get("act", "greedy"))
        rep = getattr(p, "rep", None)
        want = (11, ecfg.bev.height, ecfg.bev.width)
        if rep is not None and tuple(rep.input_shape) != want:
            raise ValueError(f"{e['spec']}: its encoder takes {tuple(rep.input_shape)} observations but the evaluation "
                             f"renders {want}: set --set bev.height=.. --set bev.width=.. (and the extents) as in training")
        pols.append(p)
    labels = [p.label for p in pols]
    if not seeds_as_runs:
        # unique labels: two seeds of one method get their run directory's name appended
        for i, p in enumerate(pols):
            if entries[i]["label"] is None and labels.count(p.label) > 1:
                p.label = f"{p.method}_{Path(entries[i]['spec']).parent.name}"
        labels = [p.label for p in pols]
        dup = sorted({x for x in labels if labels.count(x) > 1})
        if dup:
            raise ValueError(f"several policies are labelled {dup}: give each a --label")
    descs = []
    seen: dict[str, int] = {}
    for e, p in zip(entries, pols):
        e["label"] = p.label
        e["member"] = seen.get(p.label, 0)  # index among the policies of this label (seeds_as_runs: its run)
        seen[p.label] = e["member"] + 1
        e["key"] = f"{p.label}#{e['member']}"
        d = p.describe()
        d["encoder_override"] = e["encoder"]
        d["member"] = e["member"]
        descs.append(d)
    return pols, descs, control, env


class UnitRunner:
    """Runs (policy, vehicles, run) units; keeps one environment and the loaded policies (one per process)."""

    def __init__(self):
        self.env = None
        self.env_key = None
        self.policies: dict[str, object] = {}

    def get_env(self, env_kwargs: dict):
        import sumo_bev

        key = json.dumps(env_kwargs, sort_keys=True, default=str)
        if self.env is None or key != self.env_key:
            self.close()
            self.env = sumo_bev.make(**env_kwargs)
            self.env_key = key
        return self.env

    def get_policy(self, entry: dict, control: str, device: str):
        from evaluation.policies import load_policy

        key = entry.get("key", entry["label"])
        p = self.policies.get(key)
        if p is None:
            p = load_policy(entry["spec"], control=control, label=entry["label"], encoder=entry["encoder"],
                            device=device, ego=self.env.cfg.ego if self.env is not None else None,
                            act=entry.get("act", "greedy"))
            self.policies[key] = p
        return p

    def run(self, task: dict, on_reset=None, on_episode=None) -> dict:
        env = self.get_env(task["env_kwargs"])
        pol = self.get_policy(task["entry"], task["control"], task["device"])
        rows, gifs = [], []
        for k in range(task["episodes"]):
            recorder = None
            if k < task["record"]:
                from evaluation.record import EpisodeRecorder

                recorder = EpisodeRecorder(pol, env.max_decisions, env.decision_s, task["record_every"], task["record_scale"],
                                           title=f"{pol.label}  {task['scenario']}  {task['vehicles']} veh  run {task['run']} ep {k}")
            row = run_episode(env, pol, eval_seed(task["run"], k, task["seed_base"]), task["vehicles"], task["aggressive"],
                              on_reset, recorder)
            row.update(method=pol.label, vehicles=task["vehicles"], run=task["run"], episode=k)
            rows.append(row)
            if recorder is not None:
                gifs.append(recorder.save(Path(task["out"]) / "gifs" / gif_name(pol.label, task["vehicles"], task["run"], k)))
            if on_episode is not None:
                on_episode(row)
        return {"key": (pol.label, task["vehicles"], task["run"]), "rows": rows, "gifs": gifs}

    def close(self):
        if self.env is not None:
            self.env.close()
        self.env = None
        self.env_key = None


def _safe(s: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in str(s))


def gif_name(label: str, vehicles, run, episode) -> str:
    """File name (under ``OUT/gifs/``) of a recorded episode."""
    return f"{_safe(label)}_{vehicles}veh_run{run}_ep{episode}.gif"


def table_order(labels: list[str]) -> list[str]:
    """Table rows: the known methods in their registry order (the paper's agent, its ablations, the baselines), then
    the reference rows, then any other label in the order given; the same order however the rows were added."""
    from training.methods import METHODS

    known = list(METHODS) + list(REFERENCES)
    first = {m: i for i, m in enumerate(dict.fromkeys(labels))}
    return sorted(first, key=lambda m: (known.index(m) if m in known else len(known), first[m]))


def run_episode(env, policy, seed: int, vehicles: int, aggressive: float, on_reset=None, recorder=None) -> dict:
    """One episode of ``policy`` (greedy, or as its act mode says); returns its per-episode row (counts from the env's info).

    A privileged reference policy (one with ``attach``) is given the env after the reset.
    """
    obs, info = env.reset(seed=int(seed), options={"vehicles": int(vehicles), "aggressive": float(aggressive)})
    policy.reset(int(seed))
    if on_reset is not None:
        on_reset(env)
    if hasattr(policy, "attach"):
        policy.attach(getattr(env, "unwrapped", env))
    total, steps = 0.0, 0
    while True:
        a = int(policy.act(obs[None])[0])
        prev_obs = obs
        obs, r, term, trunc, info = env.step(a)
        total += float(r)
        steps += 1
        if recorder is not None:
            recorder.add(prev_obs, steps - 1, float(info["speed"]), a, float(r), info["events"])
        if term or trunc:
            break
    if recorder is not None:
        recorder.add(obs, steps, float(info["speed"]), None, None, info["events"], final=True)
    ev, stats = info["events"], info["episode_stats"]
    return {"seed": int(seed), "reward": round(total, 4), "steps": steps, "length_s": round(float(info["time_s"]), 4),
            "success": int(bool(ev.get("goal_reached"))), "crash": int(bool(ev.get("collision"))),
            "off_road": int(bool(ev.get("off_road"))), "red_lights": int(stats.get("red_lights", 0)),
            "red_light": int(stats.get("red_lights", 0) > 0), "timeout": int(bool(trunc and not term)),
            "ego_removed": int(bool(info.get("ego_removed_by_sumo", False))),
            "progress_m": round(float(ev.get("progress", 0.0)), 3)}


# worker-process side (evaluation.pool, spawn)
_WORKER: UnitRunner | None = None


def _worker_init(threads: int):
    import torch

    global _WORKER
    if threads:
        torch.set_num_threads(threads)
    _WORKER = UnitRunner()


def _worker_run(task: dict, on_episode) -> dict:
    return _WORKER.run(task, on_episode=on_episode)


def describe_unit(task: dict, episode: int) -> str:
    """Episode `episode` of an evaluation unit, for messages: method, scenario, vehicles, run, episode, seed."""
    return (f"{task['entry']['label']} on {task['scenario']}, {task['vehicles']} vehicles, run {task['run']}, "
            f"episode {episode} (seed {eval_seed(task['run'], episode, task['seed_base'])})")


# --------------------------------------------------------------------------------------
# aggregation and tables
# --------------------------------------------------------------------------------------


def run_metrics(rows: list[dict]) -> dict:
    """Metrics of one run from its episode rows."""
    n = len(rows)
    m = lambda k: float(np.mean([_f(r[k]) for r in rows])) if n else float("nan")  # noqa: E731
    return {"episodes": n, "crash_pct": 100 * m("crash"), "success_pct": 100 * m("success"),
            "red_light_pct": 100 * m("red_light"), "off_road_pct": 100 * m("off_road"), "timeout_pct": 100 * m("timeout"),
            "mean_reward": m("reward"), "mean_length_s": m("length_s"), "red_lights_per_episode": m("red_lights")}


def _round(row: dict, nd=4) -> dict:
    return {k: (round(v, nd) if isinstance(v, float) else v) for k, v in row.items()}


def summarise(results: list[dict], scenario: str) -> list[dict]:
    """Mean and population std (ddof=0) over the runs, per method x vehicles."""
    groups: dict = {}
    for r in results:
        groups.setdefault((r["method"], int(r["vehicles"])), []).append(r)
    out = []
    for (method, veh), rs in groups.items():
        row = {"scenario": scenario, "method": method, "vehicles": veh, "runs": len(rs),
               "episodes_per_run": int(rs[0]["episodes"])}
        for m in METRIC_NAMES:
            vals = np.array([_f(r[m]) for r in rs])
            row[f"{m}_mean"] = float(vals.mean())
            row[f"{m}_std"] = float(vals.std(ddof=0))
        out.append(_round(row))
    return out


def _fmt(mean, std, nd):
    return f"{mean:.{nd}f} ± {std:.{nd}f}"


def _cells(summary, methods, vehicles, metric, better, nd, bold=True):
    idx = {(s["method"], int(s["vehicles"])): s for s in summary}
    best = {}
    if better and bold and len(methods) > 1:
        for v in vehicles:
            vals = [_f(idx[(m, v)][f"{metric}_mean"]) for m in methods if (m, v) in idx]
            if vals and len({round(x, nd) for x in vals}) > 1:  # no bold when every method ties
                best[v] = min(vals) if better == "min" else max(vals)
    cells = {}
    for m in methods:
        for v in vehicles:
            s = idx.get((m, v))
            if s is None:
                cells[(m, v)] = "–"
                continue
            mean, std = _f(s[f"{metric}_mean"]), _f(s[f"{metric}_std"])
            t = _fmt(mean, std, nd)
            if v in best and round(mean, nd) == round(best[v], nd):
                t = f"**{t}**"
            cells[(m, v)] = t
    return cells


def _protocol_text(cfg: dict, runs: int) -> str:
    seeds = (" (run i = the agent of training seed i for methods with several seeds; a reference row drives "
             "every run)") if cfg.get("seeds_as_runs") else ""
    return (f"{runs} run{'s' if runs != 1 else ''} of {cfg['episodes']} episode{'s' if cfg['episodes'] != 1 else ''} each{seeds}, mean ± std over the runs "
            f"(population std, ddof=0); scenario {cfg['scenario']}, {cfg['aggressive'] * 100:g} % aggressive drivers, "
            f"control '{cfg['control']}', decision interval {_decision_s(cfg)} s, {_acting(cfg)}, fixed evaluation seeds "
            f"{(cfg.get('seeds') or {}).get('formula', '2**30 + run * 100000 + episode')} (the same for every method)")


def _acting(cfg: dict) -> str:
    """How the rows' trained policies act, for the captions."""
    learned = [p for p in cfg.get("policies", []) if p.get("kind") == "learned"]
    behaviour = sorted({p["label"] for p in learned if p.get("act", "greedy") != "greedy"})
    if not behaviour:
        return "greedy policies"
    greedy = " and the other trained rows greedily" if any(p["label"] not in behaviour for p in learned) else ""
    return (f"{', '.join(behaviour)} acting as at the end of training (DQN: epsilon-greedy with the run's eps_end; "
            f"SAC: sampling the actor){greedy}")


def _decision_s(cfg: dict):
    return (cfg.get("env") or {}).get("decision_s", EnvConfig().decision_s)


def metric_caption(metric: str) -> str:
    return {
        "crash_pct": "share of episodes that end in a collision",
        "success_pct": "share of episodes in which the ego reaches its goal (an episode that passed a red light "
                       "and then reached the goal counts as a success, as in the paper)",
        "red_light_pct": "share of episodes with at least one red-light crossing by the ego (the episode goes on "
                         "after a crossing; the paper's Table III reports it for 100 cars only)",
        "off_road_pct": "share of episodes that end with the ego off the drivable area",
        "timeout_pct": "share of episodes that reach the time limit without a collision, goal or off-road ending "
                       "(crash, success, off-road and timeout add up to 100 %)",
        "mean_reward": "mean return (sum of rewards) per episode",
        "mean_length_s": "mean episode length in simulated seconds",
    }[metric]


def render_tables(summary: list[dict], cfg: dict, methods: list[str], style: str = "separate", title: str = "") -> str:
    """Markdown tables: rows = methods, columns = vehicle counts; 'separate' = one table per metric (Tables I-III),
    'generalise' = one table with a block of rows per metric (Table IV), then the separate ones."""
    vehicles = sorted({int(s["vehicles"]) for s in summary})
    runs = max([int(s["runs"]) for s in summary] or [0])
    methods = [m for m in methods if any(s["method"] == m for s in summary)] + \
        sorted({s["method"] for s in summary} - set(methods))
    out = [f"# {title or 'Evaluation'}", "", _protocol_text(cfg, runs) + ".", ""]
    if not summary:
        return "\n".join(out + ["(no results yet)", ""])
    head = "| Method | " + " | ".join(f"{v} cars" for v in vehicles) + " |"
    rule = "|---|" + "---|" * len(vehicles)
    if style == "generalise":
        trained = ", ".join(sorted({str(p.get("trained_on")) for p in cfg.get("policies", []) if p.get("trained_on")}))
        out += [f"## Table IV: generalisation (trained on {trained or '?'}, evaluated on {cfg['scenario']} "
                f"without further training)", "",
                "Crash %, success % and red-light passing % (share of episodes with at least one red-light crossing); "
                + _protocol_text(cfg, runs) + ".", "",
                "| Metric | Method | " + " | ".join(f"{v} cars" for v in vehicles) + " |",
                "|---|---|" + "---|" * len(vehicles)]
        for metric, name, better, nd in METRICS[:3]:
            cells = _cells(summary, methods, vehicles, metric, better, nd)
            for i, m in enumerate(methods):
                out.append(f"| {name if i == 0 else ''} | {m} | " + " | ".join(cells[(m, v)] for v in vehicles) + " |")
        out.append("")
    numbers = {"crash_pct": "I", "success_pct": "II", "red_light_pct": "III"} if style == "separate" else {}
    for metric, name, better, nd in METRICS:
        label = f"Table {numbers[metric]}: {name}" if metric in numbers else name
        out += [f"## {label} ({cfg['scenario']})", "",
                f"{name}: {metric_caption(metric)}; {_protocol_text(cfg, runs)}"
                + ("; best per column in bold." if better and len(methods) > 1 else "."), "", head, rule]
        cells = _cells(summary, methods, vehicles, metric, better, nd)
        for m in methods:
            out.append(f"| {m} | " + " | ".join(cells[(m, v)] for v in vehicles) + " |")
        out.append("")
    return "\n".join(out)


# --------------------------------------------------------------------------------------
# the evaluation
# --------------------------------------------------------------------------------------


def evaluate(policies, out, scenario: str = "intersection5", vehicles=(10, 50, 100), runs: int = 3,
             episodes: int = 100, aggressive: float = 0.2, control: str | None = None, env: dict | None = None,
             labels=None, encoders=None, device: str = "cpu", record: int = 0, record_every: int = 2,
             record_scale: int = 2, workers: int = 1, threads: int | None = None, progress: bool = True,
             on_reset=None, style: str = "separate", title: str = "", extra_config: dict | None = None,
             seed_base: int = EVAL_SEED_BASE, seeds_as_runs: bool = False, acts=None) -> dict:
    """Run the protocol (see module docstring); returns {'units_run', 'episodes_run', 'results', 'summary', 'out', 'gifs'}.

    seed_base: first evaluation seed (episode seeds are seed_base + run * 100000 + episode).
    seeds_as_runs: policies that share a label (the training seeds of one method, same --label or
    same method) form one row; the i-th drives run i, so the row's mean ± std is over training seeds
    (each on its own run's episodes). Every such group must have the same size k, and runs = k;
    a label with one policy (a reference row) drives all k runs.

    policies: paths of policy.pt files or scripted names. env: EnvConfig overrides (nested dict).
    acts: per policy, how a trained one acts (evaluation.policies.ACT_MODES; None = greedy, the protocol).
    on_reset(env): called after every reset, before the first action (in-process only; tests use it to
    place obstacles). threads: torch threads (None = leave as is; the CLI sets 1 beside SUMO).
    """
    vehicles = parse_vehicles(vehicles)
    if runs < 1 or not 1 <= episodes <= RUN_STRIDE:
        raise ValueError(f"--runs must be >= 1 and --episodes in [1, {RUN_STRIDE}], got {runs} and {episodes}")
    if not 0.0 <= float(aggressive) <= 1.0:
        raise ValueError(f"--aggressive must be in [0, 1], got {aggressive}")
    if workers < 1 or record < 0 or record_every < 1 or record_scale < 1:
        raise ValueError("--workers, --record-every and --record-scale must be >= 1, --record >= 0")
    if workers > 1 and on_reset is not None:
        raise ValueError("on_reset hooks run in-process only: use workers=1")
    if isinstance(seed_base, bool) or not isinstance(seed_base, (int, np.integer)) or not 0 <= int(seed_base) < 2**31 - RUN_STRIDE * max(runs, 1):
        raise ValueError(f"--seed-base must be an integer in [0, 2**31 - {RUN_STRIDE} * runs), got {seed_base!r}")
    seed_base = int(seed_base)
    import torch

    from training.device import resolve_device

    if threads:
        torch.set_num_threads(int(threads))
    device = str(resolve_device(device, "--device"))
    from sumo_bev.scenario import load as load_scenario

    load_scenario(scenario)  # fails early on an unknown scenario
    out = Path(out)
    entries = policy_entries(policies, labels, encoders, acts)
    pols, descs, control, env_over = preflight(entries, control, env or {}, device, seeds_as_runs)
    methods = list(dict.fromkeys(p.label for p in pols))
    groups: dict[str, list[dict]] = {}
    for e in entries:
        groups.setdefault(e["label"], []).append(e)
    if seeds_as_runs:
        sizes = sorted({len(g) for g in groups.values() if len(g) > 1})
        if len(sizes) > 1:
            raise ValueError(f"--seeds-as-runs: every method needs the same number of seeds, got "
                             f"{ {lb: len(g) for lb, g in groups.items()} }")
        if sizes:
            runs = sizes[0]
    cfg = {"scenario": str(scenario), "episodes": int(episodes), "aggressive": float(aggressive), "control": control,
           "env": env_over, "seeds": {"base": seed_base, "run_stride": RUN_STRIDE,
                                      "formula": f"{seed_base} + run * {RUN_STRIDE} + episode"},
           "vehicles": vehicles, "runs": int(runs), "device": device, "record": int(record),
           "record_every": int(record_every), "policies": descs, "seeds_as_runs": bool(seeds_as_runs),
           **(extra_config or {})}

    # resume: same protocol, same policy per label
    cfg_path = out / "config.json"
    old = json.loads(cfg_path.read_text()) if cfg_path.is_file() else None
    if old is not None:
        diff = [k for k in PROTOCOL_KEYS if json.dumps(old.get(k), sort_keys=True) != json.dumps(cfg[k], sort_keys=True)]
        if diff:
            raise ValueError(f"{out} holds an evaluation with other settings ({', '.join(diff)}): "
                             f"use another --out or the same settings")
        oldp = {(p["label"], p.get("member", 0)): p for p in old.get("policies", [])}
        for d in descs:
            o = oldp.get((d["label"], d.get("member", 0)))
            if o is not None and (o.get("path"), o.get("name")) != (d.get("path"), d.get("name")):
                raise ValueError(f"{out}: label {d['label']!r} was evaluated with {o.get('path') or o.get('name')}, "
                                 f"now {d.get('path') or d.get('name')}: use another --label or --out")
            if o is not None and o.get("act", "greedy") != d.get("act", "greedy"):
                raise ValueError(f"{out}: label {d['label']!r} was evaluated with --act {o.get('act', 'greedy')}, "
                                 f"now {d.get('act')}: use another --label or --out")
        cfg["policies"] = descs + [p for key, p in oldp.items() if key[0] not in methods]
        cfg["vehicles"] = sorted(set(vehicles) | set(old.get("vehicles", [])))
        cfg["runs"] = max(int(runs), int(old.get("runs", 0)))
    out.mkdir(parents=True, exist_ok=True)
    write_text_atomic(cfg_path, json.dumps(cfg, indent=1, default=str) + "\n")

    results = read_csv(out / "results.csv")
    done = {(r["method"], int(r["vehicles"]), int(r["run"])) for r in results}
    ep_rows = [r for r in read_csv(out / "episodes.csv") if (r["method"], int(r["vehicles"]), int(r["run"])) in done]
    order = table_order(list(methods) + sorted({r["method"] for r in results} - set(methods)))

    env_kwargs = dict(scenario=str(scenario), vehicles=vehicles[0], aggressive=float(aggressive), control=control,
                      **env_over)
    tasks = []
    for v in vehicles:
        for run in range(runs):
            for label, group in groups.items():
                e = group[run] if seeds_as_runs and len(group) > 1 else group[0]
                if (e["label"], v, run) in done:
                    continue
                tasks.append({"entry": e, "vehicles": v, "run": run, "episodes": int(episodes), "control": control,
                              "device": device, "aggressive": float(aggressive), "scenario": str(scenario),
                              "env_kwargs": env_kwargs, "record": int(record) if run == 0 else 0,
                              "record_every": int(record_every), "record_scale": int(record_scale), "out": str(out),
                              "seed_base": seed_base})

    gifs: list[str] = []

    def write_all():
        key = lambda r: (order.index(r["method"]) if r["method"] in order else len(order), int(r["vehicles"]),  # noqa: E731
                         int(r["run"]), int(r.get("episode", 0)))
        results.sort(key=key)
        ep_rows.sort(key=key)
        write_csv_atomic(out / "episodes.csv", EPISODE_COLUMNS, ep_rows)
        write_csv_atomic(out / "results.csv", RESULT_COLUMNS, results)
        summ = summarise(results, str(scenario))
        summ.sort(key=lambda s: (order.index(s["method"]) if s["method"] in order else len(order), int(s["vehicles"])))
        write_csv_atomic(out / "summary.csv", SUMMARY_COLUMNS, summ)
        write_text_atomic(out / "tables.md", render_tables(summ, cfg, order, style, title))
        return summ

    def add(res: dict):
        label, v, run = res["key"]
        rows = res["rows"]
        ep_rows.extend(rows)
        results.append(_round({"scenario": str(scenario), "method": label, "vehicles": v, "run": run,
                               **run_metrics(rows), "first_seed": eval_seed(run, 0, seed_base)}))
        gifs.extend(res["gifs"])
        write_all()

    bar = None
    if progress and tasks:
        from tqdm import tqdm

        bar = tqdm(total=len(tasks) * int(episodes), unit="ep", desc=f"evaluate {scenario}", dynamic_ncols=True,
                   file=sys.stderr, mininterval=0.5)
    t0 = time.time()
    try:
        if workers == 1 or len(tasks) <= 1:
            runner = UnitRunner()
            for p, e in zip(pols, entries):
                runner.policies[e["key"]] = p
            try:
                for t in tasks:
                    if bar is not None:
                        bar.set_postfix_str(f"{t['entry']['label']} {t['vehicles']} veh run {t['run']}")
                    add(runner.run(t, on_reset=on_reset, on_episode=(lambda _r: bar.update(1)) if bar is not None else None))
            finally:
                runner.close()
        elif tasks:
            from evaluation.pool import run_units

            run_units(tasks, workers, _worker_run, _worker_init, (int(threads or 1),), describe_unit, add,
                      on_episode=(lambda: bar.update(1)) if bar is not None else None)
    finally:
        if bar is not None:
            bar.close()
    summ = write_all()
    return {"units_run": len(tasks), "episodes_run": len(tasks) * int(episodes), "results": results, "summary": summ,
            "out": str(out), "gifs": gifs, "seconds": round(time.time() - t0, 2), "control": control}


# --------------------------------------------------------------------------------------
# command line
# --------------------------------------------------------------------------------------


def build_parser(prog: str, description: str, default_scenario: str) -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog=prog, description=description, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--policy", action="append", default=[],
                    help="policy.pt of training.dqn (or its checkpoint.pt), a scripted baseline (always_brake, "
                         "always_accelerate, always_coast, random) or a reference driver (rule, autopilot); repeat for more")
    ap.add_argument("--references", default=",".join(REFERENCES),
                    help=f"reference rows added to the tables (default {','.join(REFERENCES)}; 'none' for none)")
    ap.add_argument("--seeds-as-runs", action="store_true",
                    help="policies with the same label (the seeds of one method) form one row; the i-th seed drives "
                         "run i, so mean ± std is over training seeds (runs = the number of seeds)")
    ap.add_argument("--seed-base", type=int, default=EVAL_SEED_BASE,
                    help=f"first evaluation seed; seeds are BASE + run * {RUN_STRIDE} + episode (default 2**30 = {EVAL_SEED_BASE}, "
                         f"disjoint from training)")
    ap.add_argument("--label", action="append", help="name of the method in the tables, once per --policy (default: its method)")
    ap.add_argument("--encoder", action="append", help="VAE checkpoint to use instead of the one stored in the policy, once per --policy")
    ap.add_argument("--act", action="append", choices=["greedy", "behaviour"],
                    help="how a trained policy acts, once per --policy: greedy (default, the tables' protocol) or "
                         "behaviour (as at the end of training: DQN epsilon-greedy with its eps_end, SAC sampling "
                         "its actor; a diagnostic; default label METHOD_behaviour)")
    ap.add_argument("--scenario", default=default_scenario, help=f"scenario name or YAML (default {default_scenario})")
    ap.add_argument("--aggressive", type=float, default=0.2,
                    help="share of aggressive drivers (default 0.2; the paper's 5-way intersection tables use 0.5)")
    ap.add_argument("--control", choices=["full", "speed"], help="control mode (default: the policies'; the paper's tables: speed)")
    ap.add_argument("--out", required=True, help="output directory (resumed if it holds results.csv)")
    ap.add_argument("--record", type=int, default=0, metavar="N", help="GIFs of the first N episodes of run 0 per method and vehicle count")
    ap.add_argument("--record-every", type=int, default=2, help="steps between recorded frames (default 2)")
    ap.add_argument("--record-scale", type=int, default=2, help="pixel scale of the recorded BEV panels (default 2)")
    add_protocol_args(ap, runs=3, episodes=100)
    return ap


def add_protocol_args(ap: argparse.ArgumentParser, runs: int, episodes: int) -> None:
    """The options every evaluating command shares: vehicle counts, runs, episodes, device, processes, env overrides."""
    ap.add_argument("--vehicles", default="10,50,100", help="comma-separated background vehicle counts (default 10,50,100)")
    ap.add_argument("--runs", type=int, default=runs, help=f"runs per vehicle count (default {runs})")
    ap.add_argument("--episodes", type=int, default=episodes, help=f"episodes per run (default {episodes})")
    ap.add_argument("--device", default="cpu", help="device of the encoders and Q-networks: cpu (default), cuda, auto")
    ap.add_argument("--workers", type=int, default=1, help="parallel evaluation processes, one SUMO each (default 1)")
    ap.add_argument("--threads", type=int, default=1, help="torch threads per process (default 1: beside SUMO more threads spin)")
    ap.add_argument("--set", action="append", metavar="KEY=VALUE",
                    help="environment override, e.g. sim.episode_length_s=30 or reward.collision=-100 (YAML value)")
    ap.add_argument("--no-progress", action="store_true", help="no tqdm bar")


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
                       style=style, title=title, extra_config=extra_config, acts=per["act"])
    except (ConfigError, FileNotFoundError, ValueError, WorkerDied) as e:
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
