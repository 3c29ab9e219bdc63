"""Build or resume a dataset: shards handed to worker processes (local) or Ray tasks, the manifest kept valid.

Each shard is written by one worker, holds whole episodes, and is published by an atomic rename; the manifest
(rewritten atomically) lists only complete shards. A build killed at any point leaves a valid dataset; the same
command resumes without duplicating frames (shard i always holds the same episodes).
"""
from __future__ import annotations

import os
import time
from pathlib import Path

from ..config import from_dict, to_dict, write_yaml
from ..dataset_format import (
    MANIFEST,
    DatasetError,
    load_manifest,
    new_manifest,
    read_shard_entry,
    write_manifest,
)
from .config import DatasetConfig
from .episodes import close_runners


def _comparable(cfg_dict: dict) -> dict:
    """The config fields a resume must match: all but the frame target and the scenarios' spelling."""
    return {k: v for k, v in cfg_dict.items() if k not in ("frames", "scenarios")}


def _scenarios(cfg: DatasetConfig) -> tuple[list[str], list[dict]]:
    """(spellings the workers load: shipped names or absolute YAML paths, identities), checked before anything is written."""
    from ..netmap import NetMap
    from ..scenario import available, identity, load, resolve
    from ..traffic import check_capacity

    names = available()
    spelled = [s if s in names else str(resolve(s)) for s in cfg.scenarios]
    for s in spelled:
        check_capacity(NetMap.load(load(s).net_file), cfg.vehicles, "vehicles")
    return spelled, [identity(s) for s in spelled]


def build(out_dir, cfg: DatasetConfig, workers: int | None = None, executor: str = "local", address: str | None = None,
          progress: bool = True, max_shards: int | None = None) -> dict:
    """Build (or resume) the dataset in `out_dir` until it holds at least `cfg.frames` frames.

    workers: processes (None = CPU cores). max_shards: build exactly that many new shards instead,
    whatever the frame target (tests, partial runs). Every input is checked before anything is written.
    """
    out = Path(out_dir)
    if workers is not None and int(workers) < 1:
        raise DatasetError(f"workers must be >= 1 (or left out for one per CPU core), got {workers}")
    if executor not in ("local", "ray"):
        raise DatasetError(f"executor must be 'local' or 'ray', got {executor!r}")
    if out.exists() and not out.is_dir():
        raise DatasetError(f"{out}: the output path exists and is not a directory")
    from ..atomic import check_output_dir, output_error, remove_if_empty
    spelled, ids = _scenarios(cfg)
    cfg = from_dict(DatasetConfig, {**to_dict(cfg), "scenarios": spelled})
    cfg_dict = to_dict(cfg)
    mp = out / MANIFEST
    if mp.is_file():
        man = load_manifest(out)
        old = man.get("config") if isinstance(man.get("config"), dict) else {}
        diff = [k for k in _comparable(cfg_dict) if _comparable(old).get(k) != cfg_dict[k]]
        old_ids = man.get("scenario_ids")
        if old_ids is None:  # written before scenario identities: compare the spelling
            old_ids = ids if old.get("scenarios") == spelled else None
        if old_ids != ids:
            diff.insert(0, "scenarios")
        if diff:
            raise DatasetError(f"{mp}: the dataset was built with a different config (fields: {', '.join(diff)}); "
                               f"use another output directory or the same settings")
    else:
        man = new_manifest(cfg_dict)
    man["config"], man["scenario_ids"] = cfg_dict, ids
    done = {s["index"] for s in man["shards"]}
    created = check_output_dir(out, "dataset")  # a folder that takes a file, or a named error before any work
    resume = "run the same command again: it resumes after the complete shards of manifest.json"
    try:
        return _build(out, cfg, cfg_dict, man, done, workers, executor, address, progress, max_shards)
    except OSError as e:  # a full disk, a read-only folder: named, with how to resume
        raise output_error(e, getattr(e, "filename", None) or out, resume=resume) from None
    finally:
        if created:
            remove_if_empty(out)


def _build(out, cfg, cfg_dict, man, done, workers, executor, address, progress, max_shards) -> dict:
    # adopt complete shard files written after the last manifest update (e.g. killed parent)
    for p in sorted(out.glob("shard-*.h5")):
        try:
            idx = int(p.stem.split("-")[1])
        except (IndexError, ValueError):
            continue
        if idx not in done:
            entry = read_shard_entry(p)
            if entry is not None:
                man["shards"].append(entry)
                done.add(idx)
    for p in out.glob(".shard-*.tmp.h5"):  # partial writes of killed workers
        p.unlink(missing_ok=True)
    write_manifest(out, man)
    write_yaml(cfg, out / "config.yaml")
    if man["frames"] >= cfg.frames and max_shards is None:
        return man

    workers = max(1, int(workers or os.cpu_count() or 1))
    # estimate frames per shard from what is built, else from the episode length
    per_shard = (man["frames"] / len(man["shards"])) if man["shards"] else \
        cfg.episodes_per_shard * max(1.0, (cfg.episode_s * 0.7 - cfg.future_s - cfg.bev.history_s) / (0.1 * cfg.frame_every))

    def pending():
        i = 0
        while True:
            if i not in done:
                yield i
            i += 1

    todo = pending()
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=cfg.frames, initial=min(man["frames"], cfg.frames), unit="frame", desc=f"dataset {out.name}",
                   dynamic_ncols=True)
    t0, built0, new = time.time(), man["frames"], 0

    def on_done(entry):
        nonlocal new, per_shard
        man["shards"].append(entry)
        done.add(entry["index"])
        write_manifest(out, man)
        new += 1
        per_shard = man["frames"] / len(man["shards"])
        if bar is not None:
            bar.update(min(entry["frames"], max(0, cfg.frames - bar.n)))
            bar.set_postfix(fps=f"{(man['frames'] - built0) / max(time.time() - t0, 1e-9):.0f}")

    def enough(in_flight: int) -> bool:
        if max_shards is not None:
            return new + in_flight >= max_shards
        return man["frames"] + in_flight * per_shard >= cfg.frames

    try:
        if executor == "local":
            _run_local(cfg_dict, out, workers, todo, enough, on_done)
        else:
            _run_ray(cfg_dict, out, workers, todo, enough, on_done, address)
    finally:
        if bar is not None:
            bar.close()
    return man



def _shard_fn():
    """build_shard imported by module name, so workers unpickle it by reference even under `python -m`."""
    from sumo_bev.dataset.episodes import build_shard as fn

    return fn



def _run_local(cfg_dict, out, workers, todo, enough, on_done):
    build_shard = _shard_fn()
    if workers == 1:  # in this process: free libsumo afterwards for whoever runs next
        try:
            while not enough(0):
                on_done(build_shard(cfg_dict, next(todo), str(out)))
        finally:
            close_runners()
        return
    import multiprocessing as mp
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
    from concurrent.futures.process import BrokenProcessPool

    from ..procs import exit_with_parent, stop_processes

    with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn"), initializer=exit_with_parent,
                             initargs=(os.getpid(),)) as ex:
        running = set()
        try:
            while True:
                while len(running) < workers and not enough(len(running)):
                    running.add(ex.submit(build_shard, cfg_dict, next(todo), str(out)))
                if not running:
                    break
                finished, running = wait(running, return_when=FIRST_COMPLETED)
                for fut in finished:
                    try:
                        on_done(fut.result())
                    except BrokenProcessPool:
                        raise DatasetError(f"{out}: a worker process died while building a shard (killed, or out of "
                                           f"memory?); run the same command again to resume") from None
        except BaseException:  # a shard failed (a full disk, ...): stop the other workers before reporting it
            procs = list((getattr(ex, "_processes", None) or {}).values())
            ex.shutdown(wait=False, cancel_futures=True)
            for p in procs:
                if p.is_alive():
                    p.terminate()
            stop_processes(procs)
            raise


def _run_ray(cfg_dict, out, workers, todo, enough, on_done, address):
    from ..distributed import ExecutorError, ray_session

    try:
        with ray_session(address, num_cpus=workers) as ray:
            remote = ray.remote(num_cpus=1)(_shard_fn())
            running = []
            while True:
                while len(running) < workers and not enough(len(running)):
                    running.append(remote.remote(cfg_dict, next(todo), str(out.resolve())))
                if not running:
                    break
                ready, running = ray.wait(running, num_returns=1)
                for r in ready:
                    try:
                        entry = ray.get(r)
                    except Exception as e:  # a task's named error (a full disk): as it is, not Ray's wrapping
                        from ..atomic import OutputError

                        cause = getattr(e, "cause", None)
                        if isinstance(cause, OutputError):
                            raise OutputError(*cause.args) from None
                        raise
                    on_done(entry)
    except ExecutorError as e:
        raise DatasetError(str(e)) from None
