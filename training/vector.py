"""Vector environments for training: one process per env, a dead worker named, close never hangs.

gymnasium's ``AsyncVectorEnv`` reports a worker that died (killed, out of memory, a crash in
libsumo) as a raw ``EOFError`` / ``ConnectionResetError`` from its pipe and can block in
``close()`` waiting for it. :class:`GuardedVectorEnv` turns that into :class:`WorkerDied`
naming the env index, the worker's pid and exit code and the env's episode seed, and closes
by terminating the workers when one is gone.
"""
from __future__ import annotations

import os

import gymnasium as gym
import numpy as np

from sumo_bev.procs import STOP_JOIN_S, WorkerDied, exit_with_parent, note_episode_seeds, stop_processes  # noqa: F401 (WorkerDied: trainer, tests)

PIPE_ERRORS = (EOFError, ConnectionError, BrokenPipeError, OSError)


def _make_env(kwargs: dict, parent_pid: int | None):
    def thunk():
        import sumo_bev

        if parent_pid is not None and os.getpid() != parent_pid:  # (gymnasium also calls it in the parent)
            exit_with_parent(parent_pid)   # a killed trainer leaves no SUMO workers behind
        return sumo_bev.make(**kwargs)

    return thunk


def make_vector_env(kwargs: dict, num_envs: int, executor: str = "local", address: str = "", encode: dict | None = None):
    """num_envs sumo_bev envs (``sumo_bev.make(**kwargs)``).

    executor 'local': in-process for 1, one process each otherwise (AsyncVectorEnv). 'ray': one Ray actor each
    (training/ray_vector.py; joins the cluster at ``address``, or starts Ray here), same interface and numbers;
    ``encode`` (ray only): the frozen encoder each actor applies (:class:`training.ray_vector.RayVectorEnv`).
    """
    from sumo_bev.distributed import check_executor

    if check_executor(executor) == "ray":
        from .ray_vector import RayVectorEnv

        return RayVectorEnv(kwargs, num_envs, address, encode)
    if num_envs == 1:
        return gym.vector.SyncVectorEnv([_make_env(kwargs, None)])
    fns = [_make_env(kwargs, os.getpid()) for _ in range(num_envs)]
    return GuardedVectorEnv(_StartGuardedAsyncVectorEnv(fns, context="spawn"))


def _dead_workers(procs, seeds) -> list[str]:
    """'env i (worker pid P, exit code C, episode seed S)' of each process of ``procs`` that is gone."""
    for p in procs:
        p.join(timeout=0.5)          # let a dying worker finish dying, so is_alive() is true to it
    return [f"env {i} (worker pid {p.pid}, exit code {p.exitcode}, episode seed {seeds[i]})"
            for i, p in enumerate(procs) if not p.is_alive()]


def _terminate(env: gym.vector.AsyncVectorEnv) -> None:
    """Terminate (then kill) an AsyncVectorEnv's workers and close its pipes; never blocks."""
    for p in env.processes:
        if p.is_alive():
            p.terminate()
    for pipe in env.parent_pipes:
        if pipe is not None:
            pipe.close()
    stop_processes(env.processes)
    env.closed = True


class _StartGuardedAsyncVectorEnv(gym.vector.AsyncVectorEnv):
    """AsyncVectorEnv whose start-up (the workers make their env and send its spaces) names a worker that dies then
    as a step-time death is named (:class:`WorkerDied`: env index, pid, exit code, seed), the others stopped."""

    def _check_spaces(self):
        try:
            return super()._check_spaces()
        except PIPE_ERRORS as e:
            dead = _dead_workers(self.processes, [None] * self.num_envs)
            _terminate(self)
            detail = "; ".join(dead) if dead else f"lost the connection to a worker ({type(e).__name__}: {e})"
            raise WorkerDied(f"vector env worker died while the envs were starting (before the first reset, so "
                             f"no episode seed yet): {detail}") from None


class GuardedVectorEnv(gym.vector.VectorWrapper):
    """An AsyncVectorEnv whose dead workers raise WorkerDied and whose close() returns promptly."""

    def __init__(self, env: gym.vector.AsyncVectorEnv):
        super().__init__(env)
        self.seeds: list[int | None] = [None] * env.num_envs
        """Each env's current episode seed (from info['episode_seed']; base + i after a seeded reset)."""

    def _note_seeds(self, info):
        note_episode_seeds(self.seeds, info)

    def _guard(self, what: str, fn):
        try:
            return fn()
        except PIPE_ERRORS as e:
            raise self._died(what, e) from None

    def _died(self, what: str, err) -> WorkerDied:
        dead = _dead_workers(self.env.processes, self.seeds)
        self.close()
        if not dead:
            return WorkerDied(f"vector env: lost the connection to a worker during {what} ({type(err).__name__}: {err})")
        return WorkerDied(f"vector env worker died during {what}: {'; '.join(dead)}")

    def reset(self, *, seed=None, options=None):
        if seed is not None:
            base = int(seed[0] if isinstance(seed, (list, tuple, np.ndarray)) else seed)
            self.seeds = [base + i for i in range(self.num_envs)]
        obs, info = self._guard("reset", lambda: self.env.reset(seed=seed, options=options))
        self._note_seeds(info)
        return obs, info

    def step(self, actions):
        self.step_async(actions)
        return self.step_wait()

    def step_async(self, actions):
        """Send every worker its action; the workers step while the caller goes on (:meth:`step_wait` collects)."""
        self._guard("step", lambda: self.env.step_async(actions))

    def step_wait(self):
        out = self._guard("step", self.env.step_wait)
        self._note_seeds(out[4])
        return out

    def call(self, name: str, *args, **kwargs):
        return self._guard(f"call({name!r})", lambda: self.env.call(name, *args, **kwargs))

    def close(self, **kwargs):
        """Close the workers: politely when all are alive and idle, else terminate (then kill) them; never blocks."""
        env = self.env
        if getattr(env, "closed", False):
            return
        healthy = all(p.is_alive() for p in env.processes) and env._state.value == "default"
        if healthy:
            try:
                env.close(timeout=STOP_JOIN_S)
                return
            except (*PIPE_ERRORS, gym.error.Error, TimeoutError):
                pass
        _terminate(env)
