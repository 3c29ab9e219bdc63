"""The pipeline's runner: runs the plan's units, each when the units it needs are done, then the figures and the report.

Up to ``jobs`` units run at once, each in a child process (``python -m evaluation.pipeline --unit KEY``)
that logs to ``<root>/logs/<unit>.log``; one process runs a unit at a time, under its lock
(``<root>/locks/<unit>.pid``), also across pipelines sharing a root. Every start of a unit is recorded
in ``<root>/units.csv`` (its wall time, whether it finished, stopped or failed). At the end of every
run, stopped or not, :func:`finish` draws the learning curves and writes the report
(:func:`evaluation.report.write_report`) from whatever is done.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

from sumo_bev.config import to_dict, write_yaml

from evaluation.report import write_report

from .plan import UNIT_COLUMNS, Unit, curve_dir, dataset_size_methods, is_done, plan, read_units
from .profiles import Profile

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
    from evaluation.episodes import evaluate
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


def _record_unit(path: Path, row: dict):
    """Set ``row`` (one unit's timing: unit, stage, status, start, wall_s, log) in ``path`` (units.csv), keeping
    the other units' rows: read, change and replace under an exclusive lock, so that pipelines sharing a root do
    not drop each other's rows. A unit whose earlier row is not ``done`` (stopped, failed) adds this start to it."""
    import fcntl

    from sumo_bev.csvio import write_csv_atomic

    with open(path.with_name(path.name + ".lock"), "a") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        rows = read_units(path)
        prev = rows.get(row["unit"])
        go_on = prev is not None and prev["status"] != "done"
        rows[row["unit"]] = {**row, "starts": prev["starts"] + 1 if go_on else 1,
                             "wall_s_all": round(prev["wall_s_all"] + row["wall_s"] if go_on else row["wall_s"], 1)}
        write_csv_atomic(path, UNIT_COLUMNS, sorted(rows.values(), key=lambda r: r["start"]))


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
    out["report"] = write_report(profile, root)
    return out


def _exit_on_sigterm(signum, frame):
    raise SystemExit(128 + signum)

