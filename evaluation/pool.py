"""Evaluation units in worker processes (spawn context), results as they finish; a dead worker
is named with the unit and episode seed it was running, and nothing waits on it.

``concurrent.futures``' pool reports a worker that died (killed, out of memory, a crash in
libsumo) as a ``BrokenProcessPool`` that names no unit. Here each worker has its own pipe:
it reports every finished episode and then the unit's result, so the parent knows which
unit and which episode a worker was in when its process ended.
"""
from __future__ import annotations

import multiprocessing as mp
import os
from multiprocessing.connection import wait

from sumo_bev.procs import STOP_JOIN_S, WorkerDied, exit_with_parent, stop_processes


def _serve(conn, parent_pid: int, init, init_args, run):
    """Worker loop: ``run(task, on_episode)`` for each task received until None."""
    exit_with_parent(parent_pid)      # a killed evaluation leaves no SUMO workers behind
    init(*init_args)
    while True:
        task = conn.recv()
        if task is None:
            return
        try:
            res = run(task, lambda row: conn.send(("episode", None)))
        except Exception as e:  # noqa: BLE001 - re-raised in the parent
            try:
                conn.send(("error", e))
            except Exception:  # noqa: BLE001 - an exception that does not pickle
                conn.send(("error", RuntimeError(f"{type(e).__name__}: {e}")))
        else:
            conn.send(("done", res))


def _send(conn, obj) -> bool:
    """Send `obj`; False when the worker's end of the pipe is gone (the process died)."""
    try:
        conn.send(obj)
    except OSError:                  # BrokenPipeError, ConnectionResetError, a closed handle
        return False
    return True


def run_units(tasks: list, workers: int, run, init, init_args: tuple, describe, on_result, on_episode=None) -> None:
    """Run every task in up to `workers` processes; ``on_result(result)`` in the parent as each finishes.

    run(task, on_episode) -> result runs in the worker after ``init(*init_args)`` (both
    importable module-level functions). ``describe(task, k)`` names episode k of a task for
    the error when its worker dies (:class:`WorkerDied`, with pid and exit code); an exception
    raised by `run` is re-raised here. All workers are stopped on return or error.
    """
    ctx = mp.get_context("spawn")
    todo = list(tasks)[::-1]
    procs, conns, busy = [], [], {}           # busy: worker index -> [task, episodes finished]
    try:
        for _ in range(min(workers, len(todo))):
            parent, child = ctx.Pipe()
            p = ctx.Process(target=_serve, args=(child, os.getpid(), init, init_args, run), name="evaluation-worker")
            p.start()
            child.close()
            procs.append(p)
            conns.append(parent)
        broken = set()                        # workers whose pipe closed when sent a task
        for i in range(len(procs)):
            busy[i] = [todo.pop(), 0]
            if not _send(conns[i], busy[i][0]):
                broken.add(i)
        while busy:
            wait([conns[i] for i in busy] + [procs[i].sentinel for i in busy])
            for i in list(busy):
                while i in busy and conns[i].poll():   # messages first: a worker may report, then die
                    try:
                        kind, value = conns[i].recv()
                    except (EOFError, OSError):
                        break
                    if kind == "episode":
                        busy[i][1] += 1
                        if on_episode is not None:
                            on_episode()
                    elif kind == "error":
                        raise value
                    else:
                        del busy[i]
                        on_result(value)
                        if todo:
                            busy[i] = [todo.pop(), 0]
                            if not _send(conns[i], busy[i][0]):
                                broken.add(i)    # it died after its last result: named below
                if i in busy and (i in broken or not procs[i].is_alive()):
                    p = procs[i]
                    p.join(STOP_JOIN_S)
                    task, k = busy[i]
                    raise WorkerDied(f"evaluation worker (pid {p.pid}, exit code {p.exitcode}) died running "
                                     f"{describe(task, k)}")
    finally:
        idle = [i for i in range(len(procs)) if i not in busy]
        for i in idle:                          # let idle workers finish on their own, then stop the rest
            _send(conns[i], None)
        for i in idle:
            procs[i].join(STOP_JOIN_S)
        stop_processes(procs)
        for c in conns:
            c.close()
