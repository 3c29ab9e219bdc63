"""The on-disk BEV dataset format ``sumo-bev-dataset/1``: its schema, manifest and shard I/O.

One home for both writers (``sumo_bev.dataset``, ``training.synthetic``) and every reader
(``training.data``, ``python -m sumo_bev.dataset inspect``), so what is written is what is checked.

A dataset is a directory with ``manifest.json`` and HDF5 shards ``shard-XXXXX.h5``. A shard
holds whole episodes, frame by frame. Datasets (first axis = frame):

* images, uint8, chunked along frames, compressed, fletcher32 checksums: bev (N,11,H,W),
  rgb (N,3,H,W), route / plan / pred (N,H,W) (0..255);
* metadata: episode (N,) i64 (global id), step (N,) i32, seed (N,) i64, scenario (N,) i16
  (index into attr "scenarios"), vehicles (N,) i16, speed (N,) f32 (m/s), pose (N,3) f32
  (world x, y m, yaw rad).

Attributes: complete, frames, shard (its index), channel_spec, scenarios and episodes (JSON).
The manifest lists the complete shards: ``{"file", "index", "frames", "scenario",
"episodes": [{"episode", "seed", "scenario", "frames"}, ...]}``. An episode may have
0 frames (its ego never got into the network): it is listed, has no rows, and is valid.
The rule both sides apply (:func:`check_episodes`): the episodes with frames, in order,
are exactly the runs of the per-frame ``episode`` ids.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import channels
from .atomic import write_bytes, write_json

FORMAT = "sumo-bev-dataset/1"
MANIFEST = "manifest.json"
IMAGE_KEYS = ("bev", "rgb", "route", "plan", "pred")
META_DTYPES = {"episode": np.int64, "step": np.int32, "seed": np.int64, "scenario": np.int16, "vehicles": np.int16,
               "speed": np.float32, "pose": np.float32}
CHUNK_FRAMES = 64
"""Frames per HDF5 chunk of the image datasets (the unit a damaged byte invalidates)."""
COMPRESSIONS = ("lzf", "gzip", "none")


class DatasetError(ValueError):
    """A dataset directory, manifest or shard is missing or invalid; the message names it."""


def shard_name(i: int) -> str:
    return f"shard-{i:05d}.h5"


def image_shapes(height: int, width: int) -> dict[str, tuple[int, ...]]:
    """Per-frame shape of each image dataset."""
    return {"bev": (len(channels.CHANNELS), height, width), "rgb": (3, height, width), "route": (height, width),
            "plan": (height, width), "pred": (height, width)}


def _meta_shape(k: str) -> tuple[int, ...]:
    return (3,) if k == "pose" else ()


def _runs(values) -> list[tuple[int, int]]:
    """(value, length) of each run of equal consecutive values."""
    v = np.asarray(values)
    if len(v) == 0:
        return []
    cut = np.flatnonzero(v[1:] != v[:-1]) + 1
    starts = np.concatenate([[0], cut])
    ends = np.concatenate([cut, [len(v)]])
    return [(int(v[s]), int(e - s)) for s, e in zip(starts, ends)]


def check_episodes(where, episode_ids, episodes: list[dict], listed_in: str = MANIFEST) -> None:
    """The episodes with frames, in order, must be the runs of the per-frame ids (0-frame episodes have none)."""
    try:
        listed = [(int(e["episode"]), int(e["frames"])) for e in episodes]
    except (KeyError, TypeError, ValueError) as e:
        raise DatasetError(f"{where}: malformed episode entry in {listed_in}: {e}") from None
    if any(n < 0 for _, n in listed):
        raise DatasetError(f"{where}: {listed_in} lists an episode with a negative frame count")
    if [x for x in listed if x[1] > 0] != _runs(episode_ids):
        raise DatasetError(f"{where}: per-frame episode ids do not match the episodes listed in {listed_in}")


# --------------------------------------------------------------------------------------
# Writing
# --------------------------------------------------------------------------------------


def write_shard(path, arrays: dict, *, height: int, width: int, index: int, scenario: str, episodes: list[dict],
                compression: str = "lzf", channel_spec: dict | None = None, chunk: int = CHUNK_FRAMES) -> dict:
    """Write one complete shard atomically; returns its manifest entry.

    arrays: every image key (N, *shape) uint8 and every metadata key of META_DTYPES but
    'scenario' (one scenario per shard). episodes: [{"episode", "seed", "frames"}] in order.
    channel_spec overrides the spec written (tests of mismatch errors only).
    """
    import h5py

    path = Path(path)
    n = len(arrays["episode"])
    if compression not in COMPRESSIONS:
        raise DatasetError(f"{path}: compression must be one of {', '.join(COMPRESSIONS)}, got {compression!r}")
    episodes = [{"episode": int(e["episode"]), "seed": int(e["seed"]), "scenario": scenario, "frames": int(e["frames"])}
                for e in episodes]
    check_episodes(path, arrays["episode"], episodes, "its episode list")
    comp = None if compression == "none" else compression
    # built in memory (HDF5's core driver), then written by plain file writes: a full disk is a named OutputError,
    # never an HDF5 failure inside its own close (which crashed the process: exit 139)
    with h5py.File(f"{path.name}.in-memory", "w", driver="core", backing_store=False) as f:
        for k, shape in image_shapes(height, width).items():
            a = np.asarray(arrays[k], dtype=np.uint8) if n else np.zeros((0, *shape), np.uint8)
            if a.shape != (n, *shape):
                raise DatasetError(f"{path}: '{k}' has shape {a.shape}, expected {(n, *shape)}")
            if n:  # per-chunk checksums: a damaged shard fails to read, never decodes silently
                f.create_dataset(k, data=a, chunks=(max(1, min(chunk, n)), *shape), compression=comp, fletcher32=True)
            else:
                f.create_dataset(k, data=a)
        for k, dt in META_DTYPES.items():
            a = np.zeros(n, dt) if k == "scenario" else np.asarray(arrays[k], dtype=dt).reshape((n, *_meta_shape(k)))
            f.create_dataset(k, data=a)
        f.attrs["scenarios"] = json.dumps([scenario])
        f.attrs["episodes"] = json.dumps(episodes)
        f.attrs["channel_spec"] = json.dumps(channels.spec() if channel_spec is None else channel_spec)
        f.attrs["frames"] = n
        f.attrs["shard"] = int(index)
        f.attrs["complete"] = True
        f.flush()
        image = f.id.get_file_image()
    write_bytes(path, image, resume="run the same command again: it resumes after the complete shards of "
                                    "manifest.json")
    return {"file": path.name, "index": int(index), "frames": n, "scenario": scenario, "episodes": episodes}


def new_manifest(config: dict, channel_spec: dict | None = None) -> dict:
    return {"format": FORMAT, "channel_spec": channels.spec() if channel_spec is None else channel_spec,
            "config": config, "shards": [], "frames": 0}


def write_manifest(root, man: dict) -> None:
    """Sort the shard entries, recount the frames and write manifest.json atomically."""
    man["shards"].sort(key=lambda s: s["index"])
    man["frames"] = int(sum(s["frames"] for s in man["shards"]))
    write_json(Path(root) / MANIFEST, man)


# --------------------------------------------------------------------------------------
# Reading and checking
# --------------------------------------------------------------------------------------


def read_shard_entry(path: Path) -> dict | None:
    """Manifest entry of a complete shard file (None if absent, unreadable or incomplete)."""
    import h5py

    try:
        with h5py.File(path, "r") as f:
            if not bool(f.attrs.get("complete", False)):
                return None
            scen = json.loads(f.attrs["scenarios"])[0]
            eps = json.loads(f.attrs["episodes"])
            check_episodes(path, f["episode"][:], eps, "its episode list")
            return {"file": Path(path).name, "index": int(f.attrs["shard"]), "frames": int(f.attrs["frames"]),
                    "scenario": scen, "episodes": eps}
    except Exception:  # noqa: BLE001 - any damage: not adoptable, the shard is rebuilt
        return None


def load_manifest(path) -> dict:
    """The checked manifest of a dataset directory (format, channel spec, shard list)."""
    p = Path(path)
    mp = p / MANIFEST if p.is_dir() or not p.suffix else p
    if not mp.is_file():
        raise DatasetError(f"no dataset at {p}: {mp.name} not found (build one with `python -m sumo_bev.dataset build`)")
    try:
        man = json.loads(mp.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise DatasetError(f"{mp}: corrupt manifest ({e})") from None
    if not isinstance(man, dict) or man.get("format") != FORMAT:
        got = man.get("format") if isinstance(man, dict) else type(man).__name__
        raise DatasetError(f"{mp}: format {got!r} is not {FORMAT!r}")
    try:
        channels.check_spec(man.get("channel_spec"), str(mp))
    except ValueError as e:
        raise DatasetError(str(e)) from None
    if not isinstance(man.get("shards"), list):
        raise DatasetError(f"{mp}: 'shards' is not a list")
    return man


@dataclass
class ShardInfo:
    """A checked shard: its file, frame count, BEV size, chunk length and per-frame episode ids."""

    path: Path
    frames: int
    height: int | None
    width: int | None
    chunk_rows: int
    episode: np.ndarray


def check_shard(root: Path, entry, keys=IMAGE_KEYS, size: tuple[int, int] | None = None) -> ShardInfo:
    """Check one listed shard: readable HDF5, complete, channel spec, datasets, shapes, dtypes, counts, episodes.

    size: the (H, W) of the shards checked before (all must agree).
    """
    import h5py

    mname = MANIFEST
    try:
        path = Path(root) / entry["file"]
        n_manifest = int(entry["frames"])
        eps = entry.get("episodes", [])
    except (KeyError, TypeError, ValueError, AttributeError) as e:
        raise DatasetError(f"{Path(root) / mname}: malformed shard entry {entry!r}: {e}") from None
    if not path.is_file():
        raise DatasetError(f"{path}: shard listed in {mname} is missing")
    try:
        with h5py.File(path, "r") as f:
            if not bool(f.attrs.get("complete", False)):
                raise DatasetError(f"{path}: shard is not marked complete")
            spec_attr = f.attrs.get("channel_spec")
            if spec_attr is not None:
                try:
                    spec = json.loads(spec_attr)
                except (TypeError, json.JSONDecodeError) as e:
                    raise DatasetError(f"{path}: unreadable channel_spec attribute: {e}") from None
                try:
                    channels.check_spec(spec, str(path))
                except ValueError as e:
                    raise DatasetError(str(e)) from None
            for k in set(keys) | {"episode", "bev"}:
                if k not in f:
                    raise DatasetError(f"{path}: shard has no dataset '{k}'")
            n = f["episode"].shape[0]
            if n != n_manifest:
                raise DatasetError(f"{path}: holds {n} frames but {mname} lists {n_manifest}")
            bev = f["bev"]
            if bev.ndim != 4 or bev.shape[1] != len(channels.CHANNELS):
                raise DatasetError(f"{path}: 'bev' has shape {bev.shape}, expected (N, {len(channels.CHANNELS)}, H, W)")
            h, w = bev.shape[2:]
            if n and size is not None and size[0] is not None and (h, w) != tuple(size):
                raise DatasetError(f"{path}: BEV size {h}x{w} differs from the other shards' {size[0]}x{size[1]}")
            expect = image_shapes(h, w)
            for k in keys:
                if k in expect and (f[k].shape != (n, *expect[k]) or f[k].dtype != np.uint8):
                    raise DatasetError(f"{path}: '{k}' is {f[k].dtype}{f[k].shape}, expected uint8{(n, *expect[k])}")
            episode = np.asarray(f["episode"][:], dtype=np.int64)
            chunk_rows = (bev.chunks or (max(n, 1),))[0]
    except DatasetError:
        raise
    except (OSError, KeyError, ValueError, RuntimeError, TypeError) as e:
        raise DatasetError(f"{path}: corrupt or unreadable shard: {e}") from None
    if eps:
        check_episodes(path, episode, eps, mname)
    return ShardInfo(path, n, (h if n else None), (w if n else None), max(1, int(chunk_rows)), episode)


def check_dataset(root, keys=IMAGE_KEYS) -> tuple[dict, list[ShardInfo]]:
    """(manifest, checked shards) of a dataset directory: everything a reader relies on, or DatasetError."""
    root = Path(root)
    if not root.is_dir():
        raise DatasetError(f"dataset directory not found: {root}")
    man = load_manifest(root)
    if not man["shards"]:
        raise DatasetError(f"{root / MANIFEST}: lists no shards")
    shards, size = [], None
    for entry in man["shards"]:
        s = check_shard(root, entry, keys, size)
        if s.height is not None:
            size = (s.height, s.width)
        shards.append(s)
    if sum(s.frames for s in shards) == 0:
        raise DatasetError(f"{root}: no frames in any shard (every episode's ego failed to enter the network?)")
    return man, shards


def open_shard(path):
    """An open, complete shard (h5py.File, read-only); DatasetError names the file otherwise."""
    import h5py

    try:
        f = h5py.File(path, "r")
    except Exception as e:  # noqa: BLE001 - h5py raises OSError for most damage
        raise DatasetError(f"{path}: corrupt or unreadable shard: {e}") from None
    if not bool(f.attrs.get("complete", False)):
        f.close()
        raise DatasetError(f"{path}: shard is not marked complete")
    return f


def read_rows(f, path, key, sel=slice(None)):
    """``f[key][sel]``; a damaged chunk (checksum, decompression) raises DatasetError naming the file."""
    try:
        return f[key][sel]
    except (OSError, KeyError, ValueError, RuntimeError, TypeError) as e:
        raise DatasetError(f"{path}: corrupt or unreadable shard: cannot read {key}: {e}") from None


def verify_shard(f, path, rows: int = 1024) -> None:
    """Read every frame of every image dataset of an open shard, so each chunk's checksum is tested."""
    n = f["episode"].shape[0]
    for k in IMAGE_KEYS:
        for a in range(0, n, rows):
            read_rows(f, path, k, slice(a, a + rows))
