"""Running the evaluation protocol: episodes, units of episodes in worker processes, and :func:`evaluate`.

:func:`run_episode` drives one episode and returns its row; a :class:`UnitRunner` runs the episodes
of one (policy, vehicles, run) unit, in this process or in a worker (:mod:`evaluation.pool`);
:func:`evaluate` loads and checks the policies (:func:`preflight`), resumes an output folder, runs
what is missing and writes ``episodes.csv``, ``results.csv``, ``summary.csv``, ``tables.md`` and
``config.json`` (the protocol and the files: :mod:`evaluation.evaluate`).
"""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

from sumo_bev.atomic import check_output_dir, output_error, remove_if_empty, write_text
from sumo_bev.config import CONTROLS, ConfigError, EnvConfig, deep_merge, merge
from sumo_bev.csvio import read_csv, write_csv_atomic

from .protocol import (EPISODE_COLUMNS, EVAL_SEED_BASE, PROTOCOL_KEYS, RESULT_COLUMNS, RUN_STRIDE, eval_seed, gif_name,
                       parse_vehicles, policy_entries)
from .tables import result_row, sort_rows, table_order, write_summary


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

    trained = {i: read_policy_file(e["spec"])["control"] for i, e in enumerate(entries) if not is_scripted(e["spec"])}
    discrete = {c for c in trained.values() if c != "accel"}
    if control is None:
        if len(discrete) > 1:
            raise ValueError(f"the policies were trained with different control modes {sorted(discrete)}: "
                             f"evaluate them separately")
        control = discrete.pop() if discrete else ("accel" if trained else "speed")
    if control not in CONTROLS:
        raise ValueError(f"--control must be one of {', '.join(CONTROLS)}, got {control!r}")
    for i, e in enumerate(entries):  # a continuous-action policy drives the same episodes under its own control
        e["control"] = "accel" if trained.get(i) == "accel" else control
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
        p = load_policy(e["spec"], control=e["control"], label=e["label"], encoder=e["encoder"], device=device, ego=ecfg.ego,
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

    def episode(self, task: dict, k: int, on_reset=None) -> dict:
        """Episode `k` of a unit: {'key': (label, vehicles, run), 'row': its episodes.csv row, 'gif': path or None}."""
        env = self.get_env(task["env_kwargs"])
        pol = self.get_policy(task["entry"], task["control"], task["device"])
        recorder = None
        if k < task["record"]:
            from evaluation.record import EpisodeRecorder

            recorder = EpisodeRecorder(pol, env.max_decisions, env.decision_s, task["record_every"], task["record_scale"],
                                       title=f"{pol.label}  {task['scenario']}  {task['vehicles']} veh  run {task['run']} ep {k}")
        row = run_episode(env, pol, eval_seed(task["run"], k, task["seed_base"]), task["vehicles"], task["aggressive"],
                          on_reset, recorder)
        row.update(method=pol.label, vehicles=task["vehicles"], run=task["run"], episode=k)
        gif = None
        if recorder is not None:
            gif = recorder.save(Path(task["out"]) / "gifs" / gif_name(pol.label, task["vehicles"], task["run"], k))
        return {"key": (pol.label, task["vehicles"], task["run"]), "row": row, "gif": gif}

    def run(self, task: dict, on_reset=None, on_episode=None) -> dict:
        """Every episode of a unit, in order; returns :func:`unit_result`."""
        eps = []
        for k in range(task["episodes"]):
            eps.append(self.episode(task, k, on_reset))
            if on_episode is not None:
                on_episode(eps[-1]["row"])
        return unit_result(eps)

    def close(self):
        if self.env is not None:
            self.env.close()
        self.env = None
        self.env_key = None


def unit_result(episodes: list[dict]) -> dict:
    """The result of a unit from its episodes (:meth:`UnitRunner.episode`, in order): {'key', 'rows', 'gifs'}."""
    return {"key": episodes[0]["key"], "rows": [e["row"] for e in episodes], "gifs": [e["gif"] for e in episodes if e["gif"]]}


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
        a = policy.act(obs[None])[0]  # an action index, or (control 'accel') a float32 command (1,)
        a = int(a) if np.ndim(a) == 0 else a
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
            "progress_m": round(float(ev.get("progress", 0.0)), 3),
            "yellow_lights": int(stats.get("yellow_lights", 0)), "cause": str(info.get("outcome_cause", ""))}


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


def _worker_episode(task: dict, k: int) -> dict:
    return _WORKER.episode(task, k)


def describe_unit(task: dict, episode: int) -> str:
    """Episode `episode` of an evaluation unit, for messages: method, scenario, vehicles, run, episode, seed."""
    return (f"{task['entry']['label']} on {task['scenario']}, {task['vehicles']} vehicles, run {task['run']}, "
            f"episode {episode} (seed {eval_seed(task['run'], episode, task['seed_base'])})")


def _absolute(path):
    """`path` made absolute when it names a file here (an actor may run in another directory or on another node)."""
    if path is None or not Path(str(path)).exists():
        return path
    return str(Path(str(path)).resolve())


def ray_tasks(tasks: list[dict]) -> list[dict]:
    """Copies of `tasks` for Ray actors: the policy, encoder, scenario and output paths absolute (on a cluster they
    must lie on a filesystem every node shares); nothing that reaches a result changes."""
    out = []
    for t in tasks:
        e = dict(t["entry"], spec=_absolute(t["entry"]["spec"]), encoder=_absolute(t["entry"]["encoder"]))
        env_kwargs = dict(t["env_kwargs"], scenario=_absolute(t["env_kwargs"]["scenario"]))
        out.append(dict(t, entry=e, env_kwargs=env_kwargs, out=str(Path(t["out"]).resolve())))
    return out


def evaluate(policies, out, scenario: str = "intersection5", vehicles=(10, 50, 100), runs: int = 3,
             episodes: int = 100, aggressive: float = 0.2, control: str | None = None, env: dict | None = None,
             labels=None, encoders=None, device: str = "cpu", record: int = 0, record_every: int = 2,
             record_scale: int = 2, workers: int = 1, threads: int | None = None, progress: bool = True,
             on_reset=None, style: str = "separate", title: str = "", extra_config: dict | None = None,
             seed_base: int = EVAL_SEED_BASE, seeds_as_runs: bool = False, acts=None, executor: str = "local",
             ray_address: str | None = None, pairs=None) -> dict:
    """Run the protocol (:mod:`evaluation.evaluate` describes it); returns {'units_run', 'episodes_run', 'results',
    'summary', 'out', 'gifs', 'seconds', 'control'}.

    seed_base: first evaluation seed (episode seeds are seed_base + run * 100000 + episode).
    seeds_as_runs: policies that share a label (the training seeds of one method, same --label or
    same method) form one row; the i-th drives run i, so the row's mean ± std is over training seeds
    (each on its own run's episodes). Every such group must have the same size k, and runs = k;
    a label with one policy (a reference row) drives all k runs.

    policies: paths of policy.pt files or scripted names. env: EnvConfig overrides (nested dict).
    acts: per policy, how a trained one acts (evaluation.policies.ACT_MODES; None = greedy, the protocol).
    on_reset(env): called after every reset, before the first action (in-process only; tests use it to
    place obstacles). threads: torch threads (None = leave as is; the CLI sets 1 beside SUMO).
    executor: 'local' (this process, or `workers` worker processes; Ray is not imported) or 'ray' (up to
    `workers` Ray actors, :mod:`evaluation.ray_pool`, on the cluster at ray_address or on a local Ray with
    `workers` CPUs). The executor changes neither the numbers nor the protocol: a folder started with one
    resumes with the other.
    pairs: extra row pairs "A,B" for the paired-difference table (evaluation.tables.default_pairs; kept in
    config.json's ``pairs``, not a protocol setting).
    """
    vehicles = parse_vehicles(vehicles)
    if runs < 1 or not 1 <= episodes <= RUN_STRIDE:
        raise ValueError(f"--runs must be >= 1 and --episodes in [1, {RUN_STRIDE}], got {runs} and {episodes}")
    if not 0.0 <= float(aggressive) <= 1.0:
        raise ValueError(f"--aggressive must be in [0, 1], got {aggressive}")
    if workers < 1 or record < 0 or record_every < 1 or record_scale < 1:
        raise ValueError("--workers, --record-every and --record-scale must be >= 1, --record >= 0")
    from sumo_bev.distributed import check_executor

    try:
        check_executor(executor, "--executor")
    except RuntimeError as e:
        raise ValueError(str(e)) from None
    if ray_address and executor != "ray":
        raise ValueError(f"--ray-address {ray_address} is for --executor ray (the executor is {executor!r})")
    if (workers > 1 or executor != "local") and on_reset is not None:
        raise ValueError("on_reset hooks run in-process only: use workers=1 and executor 'local'")
    if isinstance(seed_base, bool) or not isinstance(seed_base, (int, np.integer)) or not 0 <= int(seed_base) < 2**31 - RUN_STRIDE * max(runs, 1):
        raise ValueError(f"--seed-base must be an integer in [0, 2**31 - {RUN_STRIDE} * runs), got {seed_base!r}")
    seed_base = int(seed_base)
    import torch

    from training.device import resolve_device

    if threads:
        torch.set_num_threads(int(threads))
    device = str(resolve_device(device, "--device"))
    if executor == "ray" and device != "cpu":
        raise ValueError(f"--executor ray evaluates on CPU actors (one CPU each, no GPU): use --device cpu, not {device}")
    from sumo_bev.scenario import load as load_scenario

    load_scenario(scenario)  # fails early on an unknown scenario
    out = Path(out)
    created = check_output_dir(out, "evaluation")  # before any work; a start that fails removes the folder it made
    try:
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
        from .tables import parse_pair

        new_pairs = [",".join(parse_pair(p)) for p in (pairs or [])]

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
            new_pairs = list(old.get("pairs", [])) + new_pairs
        if new_pairs:
            cfg["pairs"] = list(dict.fromkeys(new_pairs))
        out.mkdir(parents=True, exist_ok=True)
        write_text(cfg_path, json.dumps(cfg, indent=1, default=str) + "\n", fsync=True)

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
                    tasks.append({"entry": e, "vehicles": v, "run": run, "episodes": int(episodes), "control": e["control"],
                                  "device": device, "aggressive": float(aggressive), "scenario": str(scenario),
                                  "env_kwargs": {**env_kwargs, "control": e["control"]}, "record": int(record) if run == 0 else 0,
                                  "record_every": int(record_every), "record_scale": int(record_scale), "out": str(out),
                                  "seed_base": seed_base})

        gifs: list[str] = []

        def write_all():
            sort_rows(results, order)
            sort_rows(ep_rows, order)
            write_csv_atomic(out / "episodes.csv", EPISODE_COLUMNS, ep_rows)
            write_csv_atomic(out / "results.csv", RESULT_COLUMNS, results)
            return write_summary(out, results, cfg, order, style, title, episodes=ep_rows)

        def add(res: dict):
            label, v, run = res["key"]
            rows = res["rows"]
            ep_rows.extend(rows)
            results.append(result_row(str(scenario), label, v, run, rows, seed_base))
            gifs.extend(res["gifs"])
            write_all()

        bar = None
        if progress and tasks:
            from tqdm import tqdm

            bar = tqdm(total=len(tasks) * int(episodes), unit="ep", desc=f"evaluate {scenario}", dynamic_ncols=True,
                       file=sys.stderr, mininterval=0.5)
        t0 = time.time()
        try:
            if not tasks:
                pass
            elif executor == "ray":
                from sumo_bev.distributed import ray_session

                from evaluation.ray_pool import run_units as run_on_ray

                with ray_session(ray_address, num_cpus=workers):
                    run_on_ray(ray_tasks(tasks), workers, _worker_episode, _worker_init, (int(threads or 1),), describe_unit,
                               add, on_episode=(lambda: bar.update(1)) if bar is not None else None, combine=unit_result)
            elif workers == 1 or len(tasks) == 1:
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
            else:
                from evaluation.pool import run_units

                run_units(tasks, workers, _worker_run, _worker_init, (int(threads or 1),), describe_unit, add,
                          on_episode=(lambda: bar.update(1)) if bar is not None else None)
        finally:
            if bar is not None:
                bar.close()
        summ = write_all()
        return {"units_run": len(tasks), "episodes_run": len(tasks) * int(episodes), "results": results, "summary": summ,
                "out": str(out), "gifs": gifs, "seconds": round(time.time() - t0, 2), "control": control}
    except OSError as e:  # a full disk, a read-only folder: named; finished units (results.csv) are kept
        raise output_error(e, getattr(e, "filename", None) or out,
                           resume="run the same command again: it keeps the units results.csv holds") from None
    finally:
        if created:
            remove_if_empty(out)

