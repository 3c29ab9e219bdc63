"""Replay buffers of the closed-loop trainer: latent states (float32) or BEV pixels (uint8).

Both take the trainer's batches of transitions, ``add(obs, action, reward, next_obs,
terminated, env=..., ended=...)`` (first axis = the environments that produced a valid
transition this step, ``env`` their indices, ``ended`` = terminated or truncated), sample
``{"state", "action", "reward", "next_state", "terminated"}`` batches, say how many bytes a
capacity costs (``nbytes_for``, checked against ``replay_memory_gb`` before anything is
allocated) and save/load their contents (``state_dict`` -> ``replay.npz`` on resume).
Actions are int64 indices for the discrete control modes; with ``action_dim`` > 0 (control
'accel', the continuous methods) float32 vectors of that size.

* :class:`ReplayBuffer`: a ring of (state, action, reward, next_state, terminated) rows; the
  states are the frozen representation's vectors (84 B each for ``ours``), so storing the
  next state twice costs nothing worth saving. With ``n_step`` > 1 each row is an n-step
  transition: reward = sum_k gamma^k r_k over up to n decisions of one environment,
  next_state = the state n decisions later, and a ``discount`` column = gamma^m (m = the
  decisions folded in: fewer at an episode's end; a terminated ending still zeroes the
  bootstrap through ``terminated``). The newest n - 1 decisions of each environment wait in a
  pending queue that a resume does not restore (the interrupted episode is not resumed either).
* :class:`PixelReplay`: uint8 images, each observed frame stored once. Every environment
  writes its own ring of frames; a transition is "slot k -> slot k+1" of that ring, so the
  next observation is found by index. An episode of L decisions takes L + 1 slots (its
  first observation, then one per step, the final observation included: truncated and
  terminated endings both keep their last frame); the first frame of the next episode
  starts a new, unlinked slot. ``buffer_size`` counts frames: 100 k 11x64x64 frames are
  4.2 GiB (45 070 B per slot with the action, reward and flags), against 33.6 GiB as
  float32 with duplicated next observations.
"""
from __future__ import annotations

import numpy as np


def action_array(shape: tuple, action_dim: int) -> np.ndarray:
    """Zeroed action storage: int64 ``shape`` for discrete actions (``action_dim`` 0), else float32
    ``shape + (action_dim,)``."""
    return np.zeros(shape, np.int64) if action_dim == 0 else np.zeros((*shape, int(action_dim)), np.float32)


def action_bytes(action_dim: int) -> int:
    """Bytes of one stored action: an int64 index, or ``action_dim`` float32 values."""
    return 8 if action_dim == 0 else 4 * int(action_dim)


def check_actions(saved, store: np.ndarray, lead: int) -> None:
    """ValueError unless saved actions have the kind (index or vector) and size of this replay's (``lead``: the
    leading index axes)."""
    saved = np.asarray(saved)
    if saved.shape[lead:] != store.shape[lead:] or (saved.dtype.kind == "f") != (store.dtype.kind == "f"):
        raise ValueError(f"replay: the saved actions are {_action_kind(saved, lead)}, this replay stores "
                         f"{_action_kind(store, lead)} (a replay of another control mode?)")


def _action_kind(a: np.ndarray, lead: int) -> str:
    return f"action vectors of size {a.shape[lead]}" if a.ndim > lead else "action indices"


class ReplayBuffer:
    """Ring buffer of (state, action, reward, next_state, terminated); states are latent vectors, not images."""

    FIELDS = ("state", "action", "reward", "next_state", "terminated")

    def __init__(self, capacity: int, state_dim: int, n_step: int = 1, gamma: float = 0.99, action_dim: int = 0):
        """``action_dim`` 0: int64 action indices (discrete); > 0: float32 action vectors of that size."""
        if int(n_step) < 1:
            raise ValueError(f"n_step must be >= 1, got {n_step!r}")
        self.capacity = int(capacity)
        self.n_step, self.gamma = int(n_step), float(gamma)
        self.pending: dict[int, list[tuple]] = {}
        """Per environment: its newest decisions not yet folded into an n-step row."""
        self.data = {
            "state": np.zeros((capacity, state_dim), np.float32),
            "action": action_array((capacity,), action_dim),
            "reward": np.zeros(capacity, np.float32),
            "next_state": np.zeros((capacity, state_dim), np.float32),
            "terminated": np.zeros(capacity, np.bool_),
        }
        if self.n_step > 1:
            self.FIELDS = self.FIELDS + ("discount",)
            self.data["discount"] = np.zeros(capacity, np.float32)
        self.pos = 0
        self.size = 0

    @classmethod
    def from_config(cls, state_shape, cfg, action_dim: int = 0) -> "ReplayBuffer":
        return cls(cfg.buffer_size, int(np.prod(state_shape)), getattr(cfg, "n_step", 1), cfg.gamma, action_dim)

    @staticmethod
    def nbytes_for(capacity: int, state_shape, n_step: int = 1, action_dim: int = 0) -> int:
        """Bytes of a buffer of ``capacity`` transitions of states of ``state_shape`` (+ the discount column when n-step)."""
        return int(capacity) * (2 * 4 * int(np.prod(state_shape)) + action_bytes(action_dim) + 4 + 1
                                + (4 if n_step > 1 else 0))

    def add(self, state, action, reward, next_state, terminated, env=None, ended=None):
        """Add a batch of transitions (first axis = transitions). With n_step > 1, ``env`` (which environment
        each came from) and ``ended`` (terminated or truncated) are needed to chain an environment's decisions."""
        if self.n_step == 1:
            return self._write(state, action, reward, next_state, terminated)
        if env is None or ended is None:
            raise ValueError("an n-step ReplayBuffer needs env= and ended= with every add")
        rows = []
        for j in range(len(action)):
            q = self.pending.setdefault(int(env[j]), [])
            q.append((state[j], action[j], float(reward[j]), next_state[j], bool(terminated[j])))
            if len(q) == self.n_step:
                rows.append(self._fold(q))
                q.pop(0)
            if ended[j]:
                while q:
                    rows.append(self._fold(q))
                    q.pop(0)
        if rows:
            cols = list(zip(*rows))
            self._write(*(np.asarray(c) for c in cols))

    def _fold(self, q):
        """The n-step row that starts at q[0]: (state, action, discounted reward sum, last next_state, terminated, gamma^m)."""
        ret = sum(self.gamma ** k * t[2] for k, t in enumerate(q))
        return q[0][0], q[0][1], ret, q[-1][3], q[-1][4], self.gamma ** len(q)

    def _write(self, state, action, reward, next_state, terminated, discount=None):
        n = len(action)
        idx = (self.pos + np.arange(n)) % self.capacity
        for k, v in zip(self.FIELDS, (state, action, reward, next_state, terminated, discount)):
            self.data[k][idx] = v
        self.pos = int((self.pos + n) % self.capacity)
        self.size = int(min(self.size + n, self.capacity))

    def sample(self, batch_size: int, rng: np.random.Generator) -> dict:
        idx = rng.integers(0, self.size, batch_size)
        return {k: v[idx] for k, v in self.data.items()}

    def state_dict(self) -> dict:
        return {"pos": self.pos, "size": self.size, **{k: v[: self.size] for k, v in self.data.items()}}

    def load_state_dict(self, st: dict):
        n = int(st["size"])
        check_actions(st["action"], self.data["action"], 1)
        for k in self.FIELDS:
            self.data[k][:n] = st[k][:n]
        self.pos, self.size = int(st["pos"]), n


class PixelReplay:
    """uint8 observations stored once, next observation by index: one ring of frames per environment.

    ``capacity`` frames in all (``capacity // num_envs`` per environment). Slot arrays, shape
    (num_envs, slots): ``action`` ((num_envs, slots, action_dim) when continuous), ``reward``,
    ``terminated`` of the transition that leaves the
    slot, and ``linked`` = the slot's next frame is the following slot (a sampleable transition).
    """

    def __init__(self, capacity: int, obs_shape, num_envs: int = 1, action_dim: int = 0):
        """``action_dim`` 0: int64 action indices (discrete); > 0: float32 action vectors of that size."""
        self.num_envs = int(num_envs)
        self.slots = int(capacity) // self.num_envs
        if self.slots < 2:
            raise ValueError(f"pixel replay: capacity {capacity} gives {self.slots} frame(s) per environment; need >= 2")
        self.obs_shape = tuple(int(d) for d in obs_shape)
        shape = (self.num_envs, self.slots)
        self.frames = np.zeros(shape + self.obs_shape, np.uint8)
        self.action = action_array(shape, action_dim)
        self.reward = np.zeros(shape, np.float32)
        self.terminated = np.zeros(shape, np.bool_)
        self.linked = np.zeros(shape, np.bool_)
        self.pos = np.zeros(self.num_envs, np.int64)     # next slot to write, per environment
        self.filled = np.zeros(self.num_envs, np.int64)  # slots written so far (<= slots)
        self.open = np.zeros(self.num_envs, np.bool_)    # the last written frame is the env's current observation

    @classmethod
    def from_config(cls, obs_shape, cfg, action_dim: int = 0) -> "PixelReplay":
        return cls(cfg.buffer_size, obs_shape, cfg.num_envs, action_dim)

    @staticmethod
    def nbytes_for(capacity: int, obs_shape, action_dim: int = 0) -> int:
        """Bytes of ``capacity`` frames of ``obs_shape`` uint8 and their slot fields (action, reward, flags)."""
        return int(capacity) * (int(np.prod(obs_shape)) + action_bytes(action_dim) + 4 + 1 + 1)

    @property
    def size(self) -> int:
        """Transitions that can be sampled."""
        return int(np.count_nonzero(self.linked))

    def _write(self, i: int, frame) -> int:
        p = int(self.pos[i])
        self.frames[i, p] = frame
        self.linked[i, p] = False  # a fresh frame has no next frame yet
        self.pos[i] = (p + 1) % self.slots
        self.filled[i] = min(self.filled[i] + 1, self.slots)
        return p

    def add(self, obs, action, reward, next_obs, terminated, env, ended):
        """Transitions of environments ``env`` (one each); ``ended`` (terminated or truncated) closes an episode,
        so that environment's next transition starts from a new frame."""
        for k, i in enumerate(np.asarray(env, dtype=np.int64)):
            if self.open[i]:
                cur = int((self.pos[i] - 1) % self.slots)
                if not np.array_equal(self.frames[i, cur], obs[k]):
                    raise ValueError(f"pixel replay: env {i}'s observation is not the next observation it stored last "
                                     f"(pass ended=True at the end of an episode)")
            else:
                cur = self._write(i, obs[k])
            self._write(i, next_obs[k])
            self.action[i, cur], self.reward[i, cur], self.terminated[i, cur] = action[k], reward[k], terminated[k]
            self.linked[i, cur] = True
            self.open[i] = not bool(ended[k])

    def sample(self, batch_size: int, rng: np.random.Generator) -> dict:
        flat = np.flatnonzero(self.linked)
        idx = flat[rng.integers(0, len(flat), batch_size)]
        e, c = np.divmod(idx, self.slots)
        return {"state": self.frames[e, c], "action": self.action[e, c], "reward": self.reward[e, c],
                "next_state": self.frames[e, (c + 1) % self.slots], "terminated": self.terminated[e, c]}

    def state_dict(self) -> dict:
        m = int(self.filled.max())  # slots beyond every ring's fill were never written
        return {"frames": self.frames[:, :m], "action": self.action[:, :m], "reward": self.reward[:, :m],
                "terminated": self.terminated[:, :m], "linked": self.linked[:, :m], "pos": self.pos.copy(),
                "filled": self.filled.copy(), "obs_shape": np.asarray(self.obs_shape)}

    def load_state_dict(self, st: dict):
        """Contents of ``state_dict``; the environments start new episodes after a resume (nothing is open)."""
        frames = np.asarray(st["frames"])
        if frames.shape[0] != self.num_envs or frames.shape[1] > self.slots or tuple(frames.shape[2:]) != self.obs_shape:
            raise ValueError(f"pixel replay: saved frames {frames.shape} do not fit this buffer "
                             f"({self.num_envs} envs x {self.slots} slots x {self.obs_shape})")
        check_actions(st["action"], self.action, 2)
        m = frames.shape[1]
        self.frames[:, :m] = frames
        for k in ("action", "reward", "terminated", "linked"):
            getattr(self, k)[:, :m] = st[k]
        self.pos[:] = st["pos"]
        self.filled[:] = st["filled"]
        self.open[:] = False
