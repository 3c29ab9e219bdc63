"""Reading "sumo-bev-dataset/1" directories for VAE training.

* :class:`BEVDataset` opens a dataset directory and checks it with
  ``sumo_bev.dataset_format.check_dataset`` (the check ``dataset inspect`` runs too): manifest,
  channel spec and every listed shard (readable HDF5, ``complete`` attribute, datasets,
  shapes, dtypes, frame and episode counts). Any problem raises :class:`DatasetError`
  naming the directory or file. Only shards listed in the manifest are read.
* :func:`split_episodes` splits **by episode**: an episode is in validation when a hash of
  (split seed, episode id) falls below ``val_fraction`` (stable when the dataset grows), so
  no frame of a validation episode is ever trained on. ``fraction`` (1.0 / 0.5 / 0.25: full /
  half / quarter, paper §V-E) keeps that share of the *training* episodes, chosen by a second
  hash, so the quarter set is inside the half set, which is inside the full set. The
  validation set is the same for every fraction.
* Two loaders with one interface (``epoch(e, start_batch)`` yields dicts of uint8 numpy
  arrays; conversion to float happens per batch in :func:`to_tensors`):
  :class:`MemoryLoader` reads the selected frames into RAM once (uint8) and shuffles fully
  each epoch; :class:`StreamLoader` (datasets too large for RAM) reads whole chunk-aligned
  blocks of frames in a background thread and shuffles within a buffer of blocks.
  Both orders depend only on (seed, epoch), so a resumed run sees the same batches.
"""
from __future__ import annotations

import hashlib
import math
import queue
import threading
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from sumo_bev import channels as ch
from sumo_bev.dataset_format import DatasetError, check_dataset, open_shard, read_rows

HEAD_KEYS = {"rec": "rgb", "plan": "plan", "pred": "pred"}


def keys_for_heads(heads) -> tuple[str, ...]:
    """HDF5 datasets a training batch needs: the BEV plus one target per head."""
    return ("bev",) + tuple(HEAD_KEYS[h] for h in ("rec", "plan", "pred") if h in heads)


@dataclass
class Shard:
    path: Path
    frames: int
    offset: int            # global index of its first frame
    chunk_rows: int        # HDF5 chunk length along the frame axis
    episode: np.ndarray    # (frames,) episode id per frame


class BEVDataset:
    """A checked, read-only view of a dataset directory."""

    def __init__(self, root, keys=("bev", "rgb", "route", "plan", "pred")):
        self.root = Path(root)
        self.keys = tuple(keys)
        self.manifest, checked = check_dataset(self.root, self.keys)
        self.channel_spec = self.manifest["channel_spec"]
        self.shards: list[Shard] = []
        offset = 0
        for c in checked:
            self.shards.append(Shard(c.path, c.frames, offset, c.chunk_rows, c.episode))
            offset += c.frames
        self.height, self.width = next((c.height, c.width) for c in checked if c.frames)
        self.frames = offset
        self.episode = np.concatenate([s.episode for s in self.shards])
        self.episodes = np.unique(self.episode)

    def frame_indices(self, episodes) -> np.ndarray:
        """Sorted global frame indices of the given episodes."""
        return np.flatnonzero(np.isin(self.episode, np.asarray(list(episodes), dtype=np.int64)))

    def locate(self, index: int) -> tuple[Shard, int]:
        for s in self.shards:
            if s.offset <= index < s.offset + s.frames:
                return s, index - s.offset
        raise IndexError(index)

    def read(self, indices, keys) -> dict:
        """uint8 arrays of ``keys`` for sorted global ``indices`` (contiguous runs read at once)."""
        indices = np.asarray(indices, dtype=np.int64)
        out = {}
        with _Handles() as hs:
            shapes = {}
            f0 = hs.get(self.shards[0].path)
            for k in keys:
                shapes[k] = f0[k].shape[1:]
                out[k] = np.empty((len(indices),) + shapes[k], np.uint8)
            pos = 0
            for s in self.shards:
                sel = indices[(indices >= s.offset) & (indices < s.offset + s.frames)] - s.offset
                if len(sel) == 0:
                    continue
                f = hs.get(s.path)
                for a, b in _contiguous(sel):
                    for k in keys:
                        _read_into(f, s.path, k, a, b, out[k], pos)
                    pos += b - a
        return out


class _Handles:
    """Open shard files lazily, close them all on exit."""

    def __init__(self):
        self.files = {}

    def get(self, path):
        f = self.files.get(path)
        if f is None:
            f = self.files[path] = open_shard(path)
        return f

    def close(self):
        for f in self.files.values():
            try:
                f.close()
            except Exception:  # noqa: BLE001 - best effort
                pass
        self.files.clear()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _read_into(f, path, key, a, b, out, pos):
    try:
        f[key].read_direct(out, source_sel=np.s_[a:b], dest_sel=np.s_[pos:pos + (b - a)])
    except (OSError, KeyError, ValueError, RuntimeError, TypeError) as e:
        raise DatasetError(f"{path}: corrupt or unreadable shard: cannot read {key}[{a}:{b}]: {e}") from None


def _read_rows(f, path, key, a, b, rows):
    """``f[key][a:b]`` (whole chunks), then the given rows (relative to a)."""
    block = read_rows(f, path, key, slice(a, b))
    return block if len(rows) == b - a else block[rows]


def _contiguous(sorted_idx) -> list[tuple[int, int]]:
    """[a, b) ranges covering a sorted index array."""
    s = np.asarray(sorted_idx)
    if len(s) == 0:
        return []
    cut = np.flatnonzero(np.diff(s) != 1) + 1
    starts = np.concatenate([[0], cut])
    ends = np.concatenate([cut, [len(s)]])
    return [(int(s[a]), int(s[b - 1]) + 1) for a, b in zip(starts, ends)]


# --------------------------------------------------------------------------------------
# Split by episode
# --------------------------------------------------------------------------------------


def _unit_hash(*parts) -> float:
    h = hashlib.sha256(":".join(str(p) for p in parts).encode()).digest()
    return int.from_bytes(h[:8], "big") / 2.0 ** 64


def split_episodes(episodes, val_fraction: float = 0.1, seed: int = 0, fraction: float = 1.0):
    """(train episodes, validation episodes), sorted int64 arrays, disjoint.

    Validation: episodes whose hash u(seed, id) < val_fraction; if that picks none while
    val_fraction > 0 and there are >= 2 episodes, the one with the smallest hash. Training:
    the rest, reduced to ``ceil(fraction * n)`` (at least 1) by a second hash ordering, which
    makes smaller fractions subsets of larger ones.
    """
    if not 0.0 <= val_fraction < 1.0:
        raise ValueError(f"val_fraction must be in [0, 1), got {val_fraction}")
    if not 0.0 < fraction <= 1.0:
        raise ValueError(f"fraction must be in (0, 1], got {fraction}")
    eps = np.unique(np.asarray(list(episodes), dtype=np.int64))
    u = np.array([_unit_hash("val", seed, int(e)) for e in eps])
    val_mask = u < val_fraction
    if val_fraction > 0 and not val_mask.any() and len(eps) >= 2:
        val_mask[np.argmin(u)] = True
    val, train = eps[val_mask], eps[~val_mask]
    if fraction < 1.0 and len(train):
        keep = max(1, math.ceil(fraction * len(train) - 1e-9))
        order = np.argsort([_unit_hash("fraction", seed, int(e)) for e in train], kind="stable")
        train = np.sort(train[order[:keep]])
    return train, val


# --------------------------------------------------------------------------------------
# Loaders
# --------------------------------------------------------------------------------------


def _epoch_rng(seed: int, epoch: int, stream: int = 0) -> np.random.Generator:
    return np.random.default_rng([int(seed) & 0xFFFFFFFF, int(epoch), int(stream)])


class MemoryLoader:
    """All selected frames in RAM as uint8; full shuffle per epoch; last partial batch dropped."""

    kind = "memory"

    def __init__(self, ds: BEVDataset, indices, keys, batch_size: int, seed: int = 0):
        self.keys, self.batch_size, self.seed = tuple(keys), int(batch_size), seed
        self.frames = len(indices)
        if self.frames < self.batch_size:
            raise DatasetError(f"{ds.root}: {self.frames} training frames, fewer than one batch of {self.batch_size}")
        self.data = ds.read(indices, self.keys)

    @property
    def steps_per_epoch(self) -> int:
        return self.frames // self.batch_size

    def epoch(self, epoch: int, start_batch: int = 0):
        perm = _epoch_rng(self.seed, epoch).permutation(self.frames)
        bs = self.batch_size
        for b in range(start_batch, self.steps_per_epoch):
            idx = np.sort(perm[b * bs:(b + 1) * bs])   # sorted gather is kinder to the cache
            yield {k: v[idx] for k, v in self.data.items()}

    def close(self):
        pass


class StreamLoader:
    """Chunk-aligned blocks read by a background thread, shuffled within a buffer of blocks.

    Blocks are ``block_frames`` (a multiple of the HDF5 chunk length) consecutive frames of
    one shard, keeping only the selected frames. Each epoch the blocks are permuted, taken
    ``buffer_blocks`` at a time, and the frames of those blocks permuted together.
    """

    kind = "stream"

    def __init__(self, ds: BEVDataset, indices, keys, batch_size: int, seed: int = 0,
                 block_frames: int = 0, buffer_blocks: int = 16, prefetch: int = 4):
        self.ds, self.keys, self.batch_size, self.seed = ds, tuple(keys), int(batch_size), seed
        self.buffer_blocks, self.prefetch = max(1, int(buffer_blocks)), max(1, int(prefetch))
        indices = np.asarray(indices, dtype=np.int64)
        self.frames = len(indices)
        if self.frames < self.batch_size:
            raise DatasetError(f"{ds.root}: {self.frames} training frames, fewer than one batch of {self.batch_size}")
        self.blocks = []  # (shard, a, b, rows relative to a)
        for s in ds.shards:
            sel = indices[(indices >= s.offset) & (indices < s.offset + s.frames)] - s.offset
            if len(sel) == 0:
                continue
            bf = block_frames if block_frames > 0 else s.chunk_rows * max(1, math.ceil(128 / s.chunk_rows))
            bf = max(s.chunk_rows, (bf // s.chunk_rows) * s.chunk_rows)
            starts = (sel // bf) * bf
            for a in np.unique(starts):
                rows = sel[starts == a] - a
                self.blocks.append((s, int(a), int(min(a + bf, s.frames)), rows))
        self._thread = None
        self._stop = threading.Event()

    @property
    def steps_per_epoch(self) -> int:
        return self.frames // self.batch_size

    def _plan(self, epoch):
        rng = _epoch_rng(self.seed, epoch)
        order = rng.permutation(len(self.blocks))
        groups = []
        for g in range(0, len(order), self.buffer_blocks):
            blk = order[g:g + self.buffer_blocks]
            n = sum(len(self.blocks[i][3]) for i in blk)
            groups.append((blk, rng.permutation(n)))
        return groups

    def _produce(self, epoch, start_batch, q):
        bs, total = self.batch_size, self.steps_per_epoch
        start = start_batch * bs           # flat epoch position of the first frame wanted
        pos, emitted, pending = 0, start_batch, None
        k0 = self.keys[0]

        def emit(batch):
            nonlocal emitted
            if emitted >= total or self._stop.is_set():
                return False
            self._put(q, batch)
            emitted += 1
            return True

        try:
            with _Handles() as hs:
                for blk, perm in self._plan(epoch):
                    n = len(perm)
                    if pos + n <= start:     # entirely skipped (resume): nothing read
                        pos += n
                        continue
                    parts = {k: [] for k in self.keys}
                    for i in blk:
                        s, a, b, rows = self.blocks[i]
                        f = hs.get(s.path)
                        for k in self.keys:
                            parts[k].append(_read_rows(f, s.path, k, a, b, rows))
                    buf = {k: np.concatenate(v) for k, v in parts.items()}
                    del parts
                    order = perm[max(0, start - pos):]
                    pos += n
                    j = 0
                    if pending is not None:  # complete the batch begun in the previous buffer
                        need = bs - len(pending[k0])
                        take = order[:need]
                        pending = {k: np.concatenate([pending[k], buf[k][take]]) for k in self.keys}
                        j = len(take)
                        if len(pending[k0]) < bs:
                            continue
                        if not emit(pending):
                            return
                        pending = None
                    while j + bs <= len(order):
                        if not emit({k: buf[k][order[j:j + bs]] for k in self.keys}):
                            return
                        j += bs
                    if j < len(order):
                        pending = {k: buf[k][order[j:]] for k in self.keys}
                    if emitted >= total:
                        return
        except BaseException as e:  # noqa: BLE001 - forwarded to the consumer
            self._put(q, e)
        finally:
            self._put(q, None)

    def _put(self, q, item):
        while not self._stop.is_set():
            try:
                q.put(item, timeout=0.1)
                return
            except queue.Full:
                continue

    def epoch(self, epoch: int, start_batch: int = 0):
        self.close()
        self._stop = threading.Event()
        q: queue.Queue = queue.Queue(maxsize=self.prefetch)
        self._thread = threading.Thread(target=self._produce, args=(epoch, start_batch, q), daemon=True)
        self._thread.start()
        try:
            while True:
                item = q.get()
                if item is None:
                    return
                if isinstance(item, BaseException):
                    raise item
                yield item
        finally:
            self.close()

    def close(self):
        if self._thread is not None:
            self._stop.set()
            self._thread.join(timeout=10)
            self._thread = None


def make_loader(ds: BEVDataset, indices, keys, batch_size: int, seed: int, kind: str = "auto",
                memory_limit_gb: float = 16.0, block_frames: int = 0, buffer_blocks: int = 16):
    """MemoryLoader or StreamLoader; 'auto' loads into RAM when it fits ``memory_limit_gb``."""
    if kind == "auto":
        per = sum(_frame_bytes(ds, k) for k in keys)
        kind = "memory" if per * len(indices) <= memory_limit_gb * 2 ** 30 else "stream"
    if kind == "memory":
        return MemoryLoader(ds, indices, keys, batch_size, seed)
    if kind == "stream":
        return StreamLoader(ds, indices, keys, batch_size, seed, block_frames, buffer_blocks)
    raise ValueError(f"loader must be 'auto', 'memory' or 'stream', got {kind!r}")


def _frame_bytes(ds: BEVDataset, key) -> int:
    c = {"bev": len(ch.CHANNELS), "rgb": 3}.get(key, 1)
    return c * ds.height * ds.width


def evenly_spaced(indices, k: int) -> np.ndarray:
    """At most k of the (sorted) indices, evenly spaced, deterministic."""
    indices = np.asarray(indices)
    if k <= 0 or len(indices) <= k:
        return indices
    return indices[np.linspace(0, len(indices) - 1, k).round().astype(np.int64)]


def to_tensors(batch: dict, device, channels_last: bool = False):
    """(x, targets): float32 tensors in [0, 1] on ``device`` from a uint8 batch.

    The uint8 arrays travel to the device first (4x less traffic) and are converted there.
    targets: 'rec' (N, 3, H, W), 'plan' and 'pred' (N, 1, H, W), for the keys present.
    """
    def t(a):
        return torch.from_numpy(np.ascontiguousarray(a)).to(device, non_blocking=True)

    u = t(batch["bev"])
    if channels_last:                 # permute while still uint8 (4x fewer bytes); float keeps the layout
        u = u.contiguous(memory_format=torch.channels_last)
    x = u.to(torch.float32).mul_(1.0 / 255.0)
    targets = {}
    if "rgb" in batch:
        targets["rec"] = t(batch["rgb"]).float().mul_(1.0 / 255.0)
    for k in ("plan", "pred"):
        if k in batch:
            targets[k] = t(batch[k]).unsqueeze(1).float().mul_(1.0 / 255.0)
    return x, targets
