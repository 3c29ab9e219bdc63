"""Worker-process helpers: a worker that outlives its parent exits on its own; stopping workers never blocks."""
from __future__ import annotations

import os
import threading
import time

PARENT_POLL_S = 1.0
"""Seconds between a worker's checks that its parent is still alive."""
STOP_JOIN_S = 5.0
"""Seconds :func:`stop_processes` waits for each worker after terminate (and again after kill)."""


class WorkerDied(RuntimeError):
    """A worker process died (killed, out of memory, a crash in libsumo); the message names its work."""


def note_episode_seeds(seeds: list, info: dict) -> None:
    """Update ``seeds`` (each env's current episode seed, for naming a dead worker) from a vector env's merged info:
    ``info['episode_seed'][i]`` where its mask ``info['_episode_seed'][i]`` says env i reported one."""
    s, mask = info.get("episode_seed"), info.get("_episode_seed")
    if s is None:
        return
    for i in range(len(seeds)):
        if mask is None or bool(mask[i]):
            seeds[i] = int(s[i])


def exit_with_parent(parent_pid: int) -> None:
    """Start a daemon thread that ends this process (exit status 1) once `parent_pid` is no longer its parent.

    For pool initializers: a killed parent (kill -9 included) leaves no workers behind; they
    notice within PARENT_POLL_S seconds, even in the middle of a task. Does nothing when called
    in the parent itself.
    """
    if os.getpid() == parent_pid:
        return
    def watch():
        while True:
            if os.getppid() != parent_pid:
                os._exit(1)
            time.sleep(PARENT_POLL_S)

    threading.Thread(target=watch, name="exit-with-parent", daemon=True).start()


def stop_processes(procs, join_s: float = STOP_JOIN_S) -> None:
    """Terminate the live ``multiprocessing.Process`` es in `procs`, then kill those still alive after `join_s`."""
    for p in procs:
        if p.is_alive():
            p.terminate()
    for p in procs:
        p.join(timeout=join_s)
        if p.is_alive():
            p.kill()
            p.join(timeout=join_s)
