"""Evaluation units on Ray actors (``--executor ray``), beside :mod:`evaluation.pool`'s worker processes.

Each actor is one process (``num_cpus=1``, one call at a time, never a threaded actor: libsumo runs
one simulation per process). It runs ``init(*init_args)`` once, as a local worker does (torch threads,
its :class:`~evaluation.episodes.UnitRunner`), and then takes episodes: the parent hands it episode k of
a unit, and the next when it is back, so the parent always knows which unit and episode every actor
is in. A unit's result goes to ``on_result`` as soon as its last episode is back, as the local pool
does. An actor that dies (killed, out of memory, a crash in libsumo, its node lost) ends the call with
a :class:`~sumo_bev.procs.WorkerDied` that names it (pid, node) and what it was running; an exception
raised by the episode is re-raised here. Every actor is killed on return or error.

Ray must already be initialised (:func:`sumo_bev.distributed.ray_session`); this module imports Ray
only inside :func:`run_units`.
"""
from __future__ import annotations

import os
import time

from sumo_bev.procs import STOP_JOIN_S, WorkerDied

WAIT_S = 1.0
"""Seconds of each ``ray.wait`` of the parent's loop (it never waits on one actor alone)."""


class EvaluationActor:
    """One evaluation process: ``init(*init_args)`` once, then ``run_episode(task, k)`` per call."""

    def __init__(self, init, init_args: tuple, run_episode):
        init(*init_args)
        self._run = run_episode

    def where(self) -> tuple[int, str]:
        import ray

        return os.getpid(), ray.util.get_node_ip_address()

    def episode(self, task, k: int):
        return self._run(task, k)


def _describe_actor(ray, where_ref) -> str:
    try:
        pid, ip = ray.get(where_ref, timeout=1.0)
    except Exception:  # noqa: BLE001 - died before it said where it runs
        return "pid unknown"
    return f"pid {pid} on {ip}"


def _reason(err) -> str:
    """Ray's reason for a dead actor: its first sentence about the exit, e.g. 'Worker unexpectedly exits with a
    connection error code 2' for a killed process."""
    text = " ".join(str(err).split())
    for marker in ("Worker exit detail: ", "The actor died because ", "The actor is dead because "):
        i = text.find(marker)
        if i >= 0:
            return text[i + len(marker):].split(". ", 1)[0][:200].rstrip(". ")
    return type(err).__name__


def run_units(tasks: list, workers: int, run_episode, init, init_args: tuple, describe, on_result, on_episode=None,
              *, episodes=lambda task: task["episodes"], combine=None) -> None:
    """Run every task's episodes on up to `workers` Ray actors; ``on_result(combine(outputs))`` as each task finishes.

    run_episode(task, k) -> output of episode k (an importable module-level function, run in the actor
    after ``init(*init_args)``); episodes(task): how many a task has; combine(outputs in episode order)
    -> the task's result (default: the list). ``describe(task, k)`` names episode k of a task for the
    :class:`WorkerDied` raised when its actor dies. Actors are capped at the cluster's CPUs (more would
    wait for a CPU that never comes).
    """
    import ray
    from ray.exceptions import RayActorError, RayTaskError

    combine = combine or (lambda outs: outs)
    todo = list(tasks)[::-1]
    cpus = int(ray.cluster_resources().get("CPU", 0))
    n = max(1, min(workers, len(todo), cpus or workers))
    actor_cls = ray.remote(num_cpus=1, max_restarts=0, max_task_retries=0)(EvaluationActor)
    actors, where = [], []
    busy: dict = {}                                   # ObjectRef -> (actor index, task, episode, outputs so far)

    def send(i: int, task, k: int, outs: list):
        busy[actors[i].episode.remote(task, k)] = (i, task, k, outs)

    try:
        for _ in range(min(n, len(todo))):
            actors.append(actor_cls.remote(init, tuple(init_args), run_episode))
            where.append(actors[-1].where.remote())
        try:  # every actor started (and said where) before any episode: a later death always names its process
            ray.get(where)
        except RayActorError as e:
            raise WorkerDied(f"an evaluation actor died while it started: {_reason(e)}") from None
        for i in range(len(actors)):
            send(i, todo.pop(), 0, [])
        while busy:
            ready, _ = ray.wait(list(busy), num_returns=1, timeout=WAIT_S)
            for ref in ready:
                i, task, k, outs = busy.pop(ref)
                try:
                    out = ray.get(ref)
                except RayActorError as e:      # ActorDiedError, ActorUnavailableError: the process or node is gone
                    raise WorkerDied(f"evaluation actor ({_describe_actor(ray, where[i])}) died running "
                                     f"{describe(task, k)}: {_reason(e)}") from None
                except RayTaskError as e:       # the episode raised: its own exception, as the local pool gives it
                    cause = getattr(e, "cause", None)
                    if isinstance(cause, BaseException):
                        raise cause from None
                    raise
                outs.append(out)
                if on_episode is not None:
                    on_episode()
                if k + 1 < episodes(task):
                    send(i, task, k + 1, outs)
                    continue
                on_result(combine(outs))
                if todo:
                    send(i, todo.pop(), 0, [])
    finally:
        _stop(ray, actors, where)


def _stop(ray, actors: list, where: list) -> None:
    """Kill every actor; wait (up to STOP_JOIN_S) for the processes of those on this node to be gone."""
    ready, _ = ray.wait(where, num_returns=len(where), timeout=0) if where else ([], [])
    pids = []
    here = ray.util.get_node_ip_address()
    for ref in ready:
        try:
            pid, ip = ray.get(ref, timeout=0)
        except Exception:  # noqa: BLE001 - a dead actor's answer
            continue
        if ip == here:
            pids.append(pid)
    for a in actors:
        try:
            ray.kill(a, no_restart=True)
        except Exception:  # noqa: BLE001 - already dead
            pass
    deadline = time.time() + STOP_JOIN_S
    while pids and time.time() < deadline:
        pids = [p for p in pids if _alive(p)]
        if pids:
            time.sleep(0.05)


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"   # a zombie is gone, only not yet reaped
    except (FileNotFoundError, ProcessLookupError, IndexError):
        return False
    except OSError:
        try:
            os.kill(pid, 0)
        except OSError:
            return False
        return True
