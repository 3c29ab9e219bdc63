"""The pipeline's runner: runs the plan's units, each when the units it needs are done, then the figures and the report.

Two executors run the units (``--executor``):

* ``local`` (the default; Ray is not imported): up to ``jobs`` units at once on this machine, each in a child
  process (``python -m evaluation.pipeline --unit KEY``) under its lock (``<root>/locks/<unit>.pid``, the
  child's pid), also across pipelines sharing a root.
* ``ray``: every ready unit (the units it needs are done) is a Ray task with the unit's resources
  (:func:`unit_resources`: its envs or workers as CPUs, a GPU for the VAEs and agents when they train on one),
  which runs the same child command in a process of its own on whichever node has them (a killed node kills
  it). The driver, the process that submits, holds the unit's lock (its own pid) while the task runs: the lock
  protects the root from a second pipeline, and a pid is only meaningful on the machine that wrote it. A task
  that fails or whose node dies is recorded ``failed`` with its message (unit, node) and the other units go on;
  the next start runs it again from its checkpoint. With an address the driver joins that cluster, else Ray
  starts here with ``jobs`` CPUs (:func:`sumo_bev.distributed.ray_session`).

Each child logs to ``<root>/logs/<unit>.log``. Every start of a unit is recorded in ``<root>/units.csv`` (its
wall time, whether it finished, stopped or failed, and why it failed). At the end of every run, stopped or not,
:func:`finish` draws the learning curves and writes the report (:func:`evaluation.report.write_report`) from
whatever is done.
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


VAE_FILES = ("vae.pt.sha256", "config.yaml", "vae.pt", "summary.json")
"""What a ``vae_copy`` unit copies of a finished VAE's folder, in this order (``summary.json``, the done marker, last);
the first two only when the folder has them."""


def _run_vae_copy(a: dict):
    import shutil

    src, out = Path(a["src"]), Path(a["out"])
    missing = [f for f in VAE_FILES[2:] if not (src / f).is_file()]
    if missing:
        raise FileNotFoundError(f"profile field vae_from: {src} has no {' or '.join(missing)} (a finished VAE's folder "
                                f"holds vae.pt and summary.json)")
    out.mkdir(parents=True, exist_ok=True)
    for f in VAE_FILES:
        if (src / f).is_file():
            tmp = out / f".{f}.tmp"
            shutil.copyfile(src / f, tmp)
            os.replace(tmp, out / f)
    return {"from": str(src)}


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


def _run_select(a: dict):
    from evaluation.select import select

    out = select(a["run"], a["scenario"], a["aggressive"], a["vehicles"], runs=1, episodes=a["episodes"],
                 control=a["control"], device=a["device"], workers=a["workers"], threads=1, progress=False,
                 env=a.get("env") or None)
    return {"selected": out["selected"], "candidates": len(out["candidates"])}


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


def take_lock(root, key: str) -> Path:
    """Take the unit's lock (``<root>/locks/<unit>.pid``) for this process: a unit another live process holds
    raises UnitBusy; a lock left by a dead process is taken over. Returns the lock's path (unlink it to let go)."""
    path = _lock_path(root, key)
    path.parent.mkdir(parents=True, exist_ok=True)
    for _ in range(2):
        try:
            fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
            break
        except FileExistsError:
            holder = unit_holder(root, key)
            if holder is not None and holder != os.getpid():
                raise UnitBusy(f"unit {key} is being run by process {holder}") from None
            path.unlink(missing_ok=True)
    else:
        raise UnitBusy(f"unit {key}: could not take {path}")
    os.write(fd, str(os.getpid()).encode())
    os.close(fd)
    return path


def run_unit(unit: Unit, root, lock: bool = True) -> dict:
    """Run one unit in this process under its lock (:func:`take_lock`). lock=False: the process that started this
    one holds it (the Ray executor's driver)."""
    path = take_lock(root, unit.key) if lock else None
    try:
        return globals()[f"_run_{unit.kind}"](unit.args)
    finally:
        if path is not None:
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


class _LocalChild:
    """A unit in a child process of this one (executor ``local``); the child takes the unit's lock itself."""

    def __init__(self, cmd: list[str], log: Path):
        self.fh = log.open("a")
        self.proc = subprocess.Popen(cmd, stdout=self.fh, stderr=subprocess.STDOUT)

    def result(self):
        """None while it runs, else (exit status, why it failed or '', start or None)."""
        rc = self.proc.poll()
        if rc is None:
            return None
        self.fh.close()
        return rc, "" if rc == 0 else f"exit status {rc}", None

    def stop(self):
        self.proc.terminate()

    def wait_stopped(self):
        try:
            self.proc.wait(timeout=60)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        self.fh.close()


REPO = Path(__file__).resolve().parents[2]
"""The checkout the driver runs from: first on the children's PYTHONPATH, so every node runs this code (the
same path on every node: a shared filesystem or the same copy)."""

RESOURCES_ENV = "SUMO_BEV_PIPELINE_RAY_RESOURCES"
"""Test-only: JSON ``{unit key or prefix: {custom resource: amount}}`` added to the Ray tasks of the matching units
(the multi-node test pins an agent to the node started with that resource, to kill that node under it)."""


def unit_resources(unit: Unit, device: str = "auto", max_cpus: float | None = None, gpus: float = 0.0) -> dict:
    """The Ray resources of a unit's task. ``num_cpus``: the processes it keeps busy (an agent's envs, the
    dataset's or an evaluation's workers, a VAE's torch threads), 1 at least and at most ``max_cpus`` (the largest
    node's CPUs, so that every unit fits on some node); ``num_gpus`` 1 for a VAE or an agent that trains on a GPU
    (device ``cuda``, or ``auto`` on a cluster with ``gpus``), else 0."""
    a = unit.args
    cpus = {"dataset": a.get("workers"), "evaluate": a.get("workers"), "select": a.get("workers"),
            "rl": (a.get("config") or {}).get("num_envs"),
            "vae": (a.get("over") or {}).get("threads")}.get(unit.kind)
    cpus = max(1, int(cpus or 1))
    if max_cpus:
        cpus = min(cpus, max(1, int(max_cpus)))
    res: dict = {"num_cpus": cpus,
                 "num_gpus": 1 if unit.kind in ("vae", "rl") and (device == "cuda" or (device == "auto" and gpus >= 1))
                 else 0}
    custom: dict = {}
    for prefix, r in json.loads(os.environ.get(RESOURCES_ENV) or "{}").items():
        if unit.key == prefix or unit.key.startswith(prefix.rstrip("/") + "/"):
            custom.update(r)
    if custom:
        res["resources"] = custom
    return res


def _unit_task_fn():
    """The Ray task of one unit, made here so that it travels by value (a node imports nothing of this package for
    it): it runs the unit's child command in a process of its own, which ends with the Ray worker (a killed node,
    a cancelled task); the first line it writes to the unit's log names the node."""

    def pipeline_unit(key: str, cmd: list, cwd: str, env: dict, log: str):
        import ctypes
        import os
        import signal
        import socket
        import subprocess
        import time

        import ray

        node = (f"{ray.util.get_node_ip_address()} ({socket.gethostname()}, "
                f"node id {ray.get_runtime_context().get_node_id()[:12]})")

        def end_with_this_worker():
            try:  # PR_SET_PDEATHSIG: SIGTERM to the child when the worker dies
                ctypes.CDLL(None).prctl(1, signal.SIGTERM)
            except (OSError, AttributeError):
                pass

        os.makedirs(os.path.dirname(log), exist_ok=True)
        started = time.time()
        with open(log, "a") as fh:
            fh.write(f"[ray {time.strftime('%H:%M:%S')}] unit {key} started {started:.1f} on node {node}, "
                     f"worker pid {os.getpid()}\n")
            fh.flush()
            proc = subprocess.Popen(cmd, cwd=cwd, env={**os.environ, **env}, stdout=fh, stderr=subprocess.STDOUT,
                                    preexec_fn=end_with_this_worker)
            try:
                return proc.wait(), node, started
            finally:
                if proc.poll() is None:  # cancelled (the driver stopped): stop the child too
                    proc.terminate()
                    try:
                        proc.wait(60)
                    except subprocess.TimeoutExpired:
                        proc.kill()

    return pipeline_unit


class _RayTask:
    """A unit as a Ray task (executor ``ray``); this process, the driver, holds the unit's lock while it runs."""

    def __init__(self, ray, remote, unit: Unit, cmd: list[str], log: Path, root: Path, res: dict):
        self.ray, self.key, self.log = ray, unit.key, log
        self.lock = take_lock(root, unit.key)
        env = {"PYTHONPATH": os.pathsep.join(p for p in (str(REPO), os.environ.get("PYTHONPATH", "")) if p)}
        self.ref = remote.options(**res, max_retries=0, retry_exceptions=False,
                                  name=f"pipeline {unit.key}").remote(unit.key, cmd, os.getcwd(), env, str(log.resolve()))

    def _started(self) -> tuple[str, float | None]:
        """(node, start) from the task's line in the log (readable here on a shared root), else ('', None)."""
        import re

        try:
            text = self.log.read_text(errors="replace")
        except OSError:
            return "", None
        hits = re.findall(rf"^\[ray [^\]]*\] unit {re.escape(self.key)} started ([\d.]+) on node (.*), worker pid",
                          text, re.MULTILINE)
        return (hits[-1][1], float(hits[-1][0])) if hits else ("", None)

    def result(self):
        """None while it runs, else (exit status or -1, why it failed or '', start on its node or None)."""
        ready, _ = self.ray.wait([self.ref], timeout=0)
        if not ready:
            return None
        self.lock.unlink(missing_ok=True)
        try:
            rc, node, started = self.ray.get(self.ref)
        except self.ray.exceptions.RayError as e:  # RayTaskError, WorkerCrashedError, NodeDiedError, ...
            node, started = self._started()
            first = (str(e).strip().splitlines() or [""])[0][:300]
            return -1, (f"unit {self.key}: its Ray task failed on node {node or '(not known: it had not started)'}: "
                        f"{type(e).__name__}: {first}"), started
        return rc, "" if rc == 0 else f"unit {self.key}: exit status {rc} on node {node}", started

    def stop(self):
        self.ray.cancel(self.ref, force=True)

    def wait_stopped(self):
        try:
            self.ray.get(self.ref, timeout=60)
        except Exception:  # noqa: BLE001 - cancelled: that is what was asked
            pass
        self.lock.unlink(missing_ok=True)


def run(profile: Profile, root, device: str = "auto", jobs: int | None = None, only: str | None = None,
        executor: str = "local", ray_address: str | None = None) -> dict:
    """Run (or resume) every unit of `profile` under `root`, then the figures and the report.

    executor 'local': up to ``jobs`` units at once in child processes here; 'ray': every ready unit a Ray task, on
    the cluster at ``ray_address`` or on a Ray started here with ``jobs`` CPUs (see the module docstring)."""
    from contextlib import ExitStack

    from sumo_bev.distributed import check_executor, ray_session

    check_executor(executor, "--executor")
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

    def record(key: str, status: str, start: float, log="", error="") -> None:  # one start of a unit, ended now
        _record_unit(timing_path, {"unit": key, "stage": by_key[key].stage, "status": status, "start": round(start, 1),
                                   "wall_s": round(time.time() - start, 1), "log": str(log), "error": error})
    (root / "logs").mkdir(exist_ok=True)
    todo = [u for u in units if u.key not in done]
    writers: dict[str, list[Unit]] = {}  # evaluation folder -> the units that write it
    for u in every:
        if u.kind == "evaluate":
            writers.setdefault(u.args["out"], []).append(u)
    stack = ExitStack()
    ray = remote = None
    max_cpus, gpus = None, 0.0
    if executor == "ray" and todo:
        import signal
        import threading

        on_term = signal.getsignal(signal.SIGTERM)
        ray = stack.enter_context(ray_session(ray_address, num_cpus=jobs))
        if callable(on_term) and threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGTERM, on_term)  # Ray's own SIGTERM handler aborts the process: keep ours
        remote = ray.remote(_unit_task_fn())
        nodes = [n for n in ray.nodes() if n.get("Alive")]
        max_cpus = max((n["Resources"].get("CPU", 0) for n in nodes), default=1)
        total = ray.cluster_resources()
        gpus = total.get("GPU", 0.0)
        _say(f"Ray {'at ' + ray_address if ray_address else 'started here'}: {len(nodes)} node(s), "
             f"{total.get('CPU', 0):g} CPUs, {gpus:g} GPUs")
    _say(f"profile {profile.name}: {len(every)} units, {len(done)} done, {len(todo)} to run now, "
         + ("as Ray tasks" if executor == "ray" else f"{jobs} at once") + f"; root {root}")
    running: dict[str, tuple] = {}
    ran: list[str] = []
    t_all = time.time()
    try:
        while todo or running:
            busy = sum(by_key[k].slots for k in running)
            ran_here = False  # a unit ran in this process during this pass: units after it in the plan may be ready now
            for u in list(todo):
                if any(d in failed for d in u.deps):
                    todo.remove(u)
                    failed.add(u.key)
                    _say(f"skip {u.key}: a unit it needs failed")
                    continue
                if not all(d in done for d in u.deps):
                    continue
                if ray is None and running and busy + min(u.slots, jobs) > jobs:
                    continue  # (under Ray the cluster's resources decide)
                if u.kind == "evaluate" and any(v.key in running or unit_holder(root, v.key) is not None
                                                for v in writers.get(u.args["out"], ())):
                    continue  # one writer per evaluation folder (also across pipelines on this root)
                if is_done(u):  # finished meanwhile (by another pipeline on this root)
                    todo.remove(u)
                    done.add(u.key)
                    continue
                if unit_holder(root, u.key) is not None:
                    continue  # another pipeline runs it: wait for it
                log = root / "logs" / (u.key.replace("/", "__") + ".log")
                start = time.time()
                if jobs == 1 and ray is None:
                    todo.remove(u)
                    ran.append(u.key)
                    _say(f"run {u.key}")
                    status, error = "done", ""
                    try:
                        info = run_unit(u, root)
                        _say(f"done {u.key} ({time.time() - start:.0f} s): {json.dumps(info, default=str)[:200]}")
                    except (ValueError, FileNotFoundError, RuntimeError) as e:
                        status, error = "failed", f"unit {u.key}: {type(e).__name__}: {e}"[:400]
                        _say(f"FAILED {u.key}: {e}")
                    except BaseException:  # stopped (Ctrl-C, SIGTERM): the next run resumes it
                        record(u.key, "stopped", start)
                        raise
                    (done if status == "done" else failed).add(u.key)
                    record(u.key, status, start, error=error)
                    ran_here = True
                    continue
                cmd = [sys.executable, "-m", "evaluation.pipeline", "--root", str(root), "--device", device, "--unit", u.key]
                if ray is not None:
                    res = unit_resources(u, device, max_cpus, gpus)
                    try:
                        handle = _RayTask(ray, remote, u, cmd + ["--no-lock"], log, root, res)
                    except UnitBusy:  # taken by another pipeline since the check above: wait for it
                        continue
                    _say(f"submit {u.key} as a Ray task ({', '.join(f'{k} {v}' for k, v in res.items())}; log {log})")
                else:
                    handle = _LocalChild(cmd, log)
                    _say(f"start {u.key} (log {log})")
                todo.remove(u)
                ran.append(u.key)
                running[u.key] = (handle, start, log)
                busy += u.slots
            if not running and any(unit_holder(root, u.key) is not None for u in todo):
                time.sleep(10.0)  # units held by another pipeline on this root: wait for them
                continue
            if not running and ran_here:
                continue  # a unit planned before the one that just ran (an evaluation before a pixel agent) may start now
            if not running:
                if todo:  # nothing can start: every remaining unit waits on a failed one
                    for u in todo:
                        failed.add(u.key)
                        _say(f"skip {u.key}: it needs a unit that did not run")
                    todo = []
                break
            if ray is not None:  # back as soon as a task ends
                ray.wait([h.ref for h, _s, _l in running.values()], num_returns=1, timeout=2.0)
            else:
                time.sleep(2.0)
            for key, (handle, start, log) in list(running.items()):
                res = handle.result()
                if res is None:
                    continue
                rc, why, started = res
                del running[key]
                start = started or start  # under Ray: the task's start on its node (not its time in the queue)
                ok = rc == 0 and is_done(by_key[key])
                if rc == 0 and not ok:
                    why = f"unit {key}: exit status 0 but its final files are missing"
                (done if ok else failed).add(key)
                record(key, "done" if ok else "failed", start, log, "" if ok else why)
                _say(f"done {key} in {time.time() - start:.0f} s" if ok else
                     f"FAILED {key} after {time.time() - start:.0f} s: {why} (see {log}; the next start runs it again"
                     f" from its checkpoint)")
    finally:  # stopped (Ctrl-C, SIGTERM) or crashed: stop the children too; they resume from their checkpoints
        for key, (handle, start, log) in running.items():  # recorded first: a driver that dies while it stops them
            record(key, "stopped", start, log)             # (Ray's own handling of the signal) keeps the record
        for handle, _start, _log in running.values():
            handle.stop()
        for handle, _start, _log in running.values():
            handle.wait_stopped()
        stack.close()  # Ray shut down (or left) before the figures
        stopped = sys.exc_info()[0] is not None
        try:  # stopped or not: the figures and the report from what is done
            outputs = finish(profile, root)
        except Exception as e:  # noqa: BLE001 - a stopped run reports why it stopped, not this
            if not stopped:
                raise
            _say(f"figures and report not rewritten: {e}")
    outputs.update({"units": len(every), "done": len(done), "ran": len(ran), "failed": sorted(failed),
                    "executor": executor, "wall_s_this_run": round(time.time() - t_all, 1)})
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

