"""The trainer's vector env on Ray actors (``TrainConfig.executor = 'ray'``): one env per actor process.

:class:`RayVectorEnv` has the interface and the semantics the loop uses of :func:`training.vector.make_vector_env`
(gymnasium's ``AsyncVectorEnv`` in a :class:`training.vector.GuardedVectorEnv`), so a run gives the same numbers
under both executors:

* ``reset(seed=s)`` seeds env i with ``s + i`` (a list: one seed each); later resets draw from each env's own RNG.
* ``step(actions)`` submits every actor's step, then waits for all (the envs step in parallel); ``step_async`` and
  ``step_wait`` split it, so that the trainer can update while the actors simulate (``TrainConfig.overlap``).
  Autoreset is gymnasium's NEXT_STEP, as the AsyncVectorEnv worker does it: the step after an env's episode ended only resets
  that env (its action ignored; reward 0, not terminated, not truncated, the reset's info).
* ``info`` is merged as gymnasium's vector envs merge it (``VectorEnv._add_info``: each key an array over the envs,
  ``_key`` its mask; nested dicts nested).
* ``call(name, ...)`` calls ``env.get_wrapper_attr(name)`` in every actor (the curriculum's ``set_traffic``).
* a dead actor (killed, out of memory, its node gone) raises :class:`sumo_bev.procs.WorkerDied` naming the env
  index, its current episode seed, the actor's pid and node; the trainer checkpoints on it (training/loop.py).
* with ``encode`` each actor applies the run's frozen encoder to its own BEV (one CPU thread, batch 1), so only
  the state travels (``TrainConfig.ray_encode``); the states equal the trainer's batched encoding to float
  rounding, not bit for bit, so such a run is not value-for-value the local one.
* ``close()`` asks the actors to close their env (``STOP_JOIN_S`` at most), then kills them; it never blocks.

Each actor is a ``ray.remote(num_cpus=1, max_concurrency=1)`` class actor in a process of its own (libsumo runs one
simulation per process: never threaded actors, never reused tasks). The vector env holds a
:func:`sumo_bev.distributed.ray_session` from construction to ``close()``: it joins ``address`` (``ray start``'s
cluster, or ``auto``) or starts Ray on this machine with ``num_envs + 1`` CPUs. Ray is imported only here.
"""
from __future__ import annotations

import os
from contextlib import ExitStack

import gymnasium as gym
import numpy as np

from sumo_bev.distributed import ray_session
from sumo_bev.procs import STOP_JOIN_S, WorkerDied, note_episode_seeds


class EnvWorker:
    """One sumo_bev env in a Ray actor process; steps with NEXT_STEP autoreset like gymnasium's async worker."""

    def __init__(self, kwargs: dict, encode: dict | None = None):
        import sumo_bev

        self.env = sumo_bev.make(**kwargs)
        self.autoreset = False
        self.rep = None
        if encode:  # the frozen encoder here: observations leave the actor as states
            import torch

            from . import methods

            torch.set_num_threads(1)
            m = encode["method"]
            self.rep = methods.get(m).representation.load(encode["path"], "cpu", m, encode["hazard_scale"],
                                                          encode["env"], encode["affordances"])

    def _obs(self, obs):
        return obs if self.rep is None else self.rep(obs[None])[0]

    def describe(self) -> dict:
        import ray

        ctx = ray.get_runtime_context()
        space = self.env.observation_space if self.rep is None else gym.spaces.Box(-np.inf, np.inf, self.rep.state_shape,
                                                                                  np.float32)
        return {"observation_space": space, "action_space": self.env.action_space,
                "pid": os.getpid(), "node": ctx.get_node_id(), "ip": ray.util.get_node_ip_address()}

    def reset(self, seed, options):
        obs, info = self.env.reset(seed=seed, options=options)
        self.autoreset = False
        return self._obs(obs), info

    def step(self, action):
        if self.autoreset:
            obs, info = self.env.reset()
            reward, term, trunc = 0, False, False
        else:
            obs, reward, term, trunc, info = self.env.step(action)
        self.autoreset = bool(term or trunc)
        return self._obs(obs), reward, term, trunc, info

    def call(self, name: str, args, kwargs):
        if name in ("reset", "step", "close"):
            raise ValueError(f"Trying to call function `{name}` with `call`, use `{name}` directly instead.")
        attr = self.env.get_wrapper_attr(name)
        return attr(*args, **kwargs) if callable(attr) else attr

    def close(self):
        self.env.close()
        return True


_ACTOR_CLASS = {}


def _actor_class(ray):
    """EnvWorker as a Ray actor class: one CPU, one call at a time (made once per process)."""
    if "cls" not in _ACTOR_CLASS:
        _ACTOR_CLASS["cls"] = ray.remote(num_cpus=1, max_concurrency=1)(EnvWorker)
    return _ACTOR_CLASS["cls"]


class RayVectorEnv(gym.vector.VectorEnv):
    """``num_envs`` sumo_bev envs (``sumo_bev.make(**kwargs)``), one per Ray actor (see the module docstring)."""

    def __init__(self, kwargs: dict, num_envs: int, address: str = "", encode: dict | None = None):
        """encode: None, or the frozen encoder each actor applies to its own BEV (keys method, path -- absolute,
        on every node --, hazard_scale, env, affordances: :meth:`training.representations.FrozenVAE.load`'s
        arguments); then the observations are the states and :attr:`encodes` is true."""
        self.num_envs = int(num_envs)
        self.encodes = bool(encode)
        self.closed = False
        self._pending = None  # the refs of a step submitted by step_async, until step_wait
        self._stack = ExitStack()
        self.actors: list = []
        self.seeds: list[int | None] = [None] * self.num_envs
        """Each env's current episode seed (from info['episode_seed']; base + i after a seeded reset)."""
        try:
            self.ray = ray = self._stack.enter_context(ray_session(address or None, num_cpus=self.num_envs + 1))
            self._errors = (ray.exceptions.RayActorError, ray.exceptions.ActorUnavailableError)
            cls = _actor_class(ray)
            self.actors = [cls.remote(dict(kwargs), encode) for _ in range(self.num_envs)]
            self.where = self._get([a.describe.remote() for a in self.actors], "start")
        except BaseException:
            self.close()
            raise
        self.single_observation_space = self.where[0]["observation_space"]
        self.single_action_space = self.where[0]["action_space"]
        self.observation_space = gym.vector.utils.batch_space(self.single_observation_space, self.num_envs)
        self.action_space = gym.vector.utils.batch_space(self.single_action_space, self.num_envs)
        self.metadata = {"autoreset_mode": gym.vector.AutoresetMode.NEXT_STEP}
        self.pids = [w["pid"] for w in self.where]
        """Each actor's process id (the process that runs its SUMO)."""

    # ---- the remote calls -----------------------------------------------------------
    def _get(self, refs: list, what: str) -> list:
        """ray.get of one ref per env; a dead actor -> WorkerDied naming every dead env (then close)."""
        out, dead = [None] * len(refs), []
        for i, ref in enumerate(refs):
            try:
                out[i] = self.ray.get(ref)
            except self._errors as e:
                dead.append((i, e))
        if dead:
            self.close()
            raise self._died(what, dead)
        return out

    def _died(self, what: str, dead) -> WorkerDied:
        parts = []
        for i, err in dead:
            w = self.where[i] if getattr(self, "where", None) else {}
            actor = getattr(err, "actor_id", None) or self.actors[i]._actor_id.hex()
            where = f"ray actor {actor}" + (f", pid {w['pid']}, node {w['ip']} ({w['node'][:12]})" if w else "")
            parts.append(f"env {i} ({where}, episode seed {self.seeds[i]})")
        first = dead[0][1]
        return WorkerDied(f"vector env actor died during {what}: {'; '.join(parts)} "
                          f"({type(first).__name__}: {str(first).splitlines()[0] if str(first) else ''})")

    def _note_seeds(self, info):
        note_episode_seeds(self.seeds, info)

    def _assert_open(self):
        if self.closed:
            raise gym.error.ClosedEnvironmentError("the Ray vector env is closed")

    # ---- the vector interface ---------------------------------------------------------
    def reset(self, *, seed=None, options=None):
        self._assert_open()
        if seed is None:
            seeds = [None] * self.num_envs
        elif isinstance(seed, (int, np.integer)):
            seeds = [int(seed) + i for i in range(self.num_envs)]
        else:
            seeds = list(seed)
        if len(seeds) != self.num_envs:
            raise ValueError(f"If seeds are passed as a list the length must match num_envs={self.num_envs} "
                             f"but got length={len(seeds)}.")
        if seed is not None:
            self.seeds = [None if s is None else int(s) for s in seeds]
        results = self._get([a.reset.remote(s, options) for a, s in zip(self.actors, seeds)], "reset")
        infos = {}
        for i, (_, info) in enumerate(results):
            infos = self._add_info(infos, info, i)
        obs = np.stack([o for o, _ in results])
        self._note_seeds(infos)
        return obs, infos

    def step(self, actions):
        self.step_async(actions)
        return self.step_wait()

    def step_async(self, actions):
        """Submit every actor's step; the actors simulate while the caller goes on (:meth:`step_wait` collects)."""
        self._assert_open()
        if self._pending is not None:
            raise RuntimeError("step_async() called twice without step_wait()")
        acts = list(gym.vector.utils.iterate(self.action_space, actions))
        self._pending = [a.step.remote(act) for a, act in zip(self.actors, acts)]

    def step_wait(self):
        self._assert_open()
        if self._pending is None:
            raise RuntimeError("step_wait() called without step_async()")
        refs, self._pending = self._pending, None
        results = self._get(refs, "step")
        infos = {}
        for i, r in enumerate(results):
            infos = self._add_info(infos, r[4], i)
        self._note_seeds(infos)
        return (np.stack([r[0] for r in results]), np.array([r[1] for r in results], dtype=np.float64),
                np.array([r[2] for r in results], dtype=np.bool_), np.array([r[3] for r in results], dtype=np.bool_),
                infos)

    def call(self, name: str, *args, **kwargs) -> tuple:
        self._assert_open()
        return tuple(self._get([a.call.remote(name, args, kwargs) for a in self.actors], f"call({name!r})"))

    def close(self, **kwargs):
        """Close every env (politely, STOP_JOIN_S at most), kill the actors, leave the Ray session; never blocks."""
        if self.closed:
            return
        self.closed = True
        ray = getattr(self, "ray", None)
        try:
            if ray is not None and self.actors:
                refs = [a.close.remote() for a in self.actors]
                ray.wait(refs, num_returns=len(refs), timeout=STOP_JOIN_S)
                for a in self.actors:
                    try:
                        ray.kill(a, no_restart=True)
                    except Exception:  # already gone
                        pass
        finally:
            self._stack.close()
