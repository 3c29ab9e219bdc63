"""Atomic file writes: write a temporary file beside the target, then ``os.replace`` it into place.

A reader (or a run resumed after a kill) sees either the old file or the complete new one,
never half a file. Every writer of results, checkpoints, shards and pictures goes through here.
"""
from __future__ import annotations

import contextlib
import json
import os
from pathlib import Path


@contextlib.contextmanager
def replacing(path):
    """Yield a temporary path beside `path`; move it into place only if the block succeeds."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.tmp{path.suffix}")
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def write_text(path, text: str, fsync: bool = False):
    with replacing(path) as tmp:
        with open(tmp, "w", newline="") as f:
            f.write(text)
            if fsync:
                f.flush()
                os.fsync(f.fileno())


def write_json(path, data, indent: int = 1):
    write_text(path, json.dumps(data, indent=indent, default=str))


def torch_save(obj, path):
    """torch.save, flushed to disk before the rename (checkpoints must survive a kill)."""
    import torch

    with replacing(path) as tmp:
        with open(tmp, "wb") as f:
            torch.save(obj, f)
            f.flush()
            os.fsync(f.fileno())


def torch_load(path, what: str = "checkpoint", map_location="cpu"):
    """``torch.load(path, weights_only=True)`` with one named error for a file torch cannot read (truncated,
    damaged, not a torch file): ``ValueError("<path>: unreadable <what> (...)")`` that says what to do, without
    torch's advice to unpickle it with ``weights_only=False`` (never do that with a file you did not write)."""
    import torch

    try:
        return torch.load(path, map_location=map_location, weights_only=True)
    except FileNotFoundError:
        raise
    except Exception as e:  # noqa: BLE001 - torch raises many types for bad files
        text = str(e)
        if "zip archive" in text or "central directory" in text or getattr(e, "errno", None) == 22:
            why = "truncated or not a torch zip file"
        elif "Weights only load failed" in text or type(e).__name__ == "UnpicklingError":
            why = "holds more than tensors and plain data, or is not a torch file; it is not loaded, as that could run code"
        else:
            why = f"{type(e).__name__}: {text.strip().splitlines()[0][:160] if text.strip() else 'unreadable'}"
        raise ValueError(f"{path}: unreadable {what} ({why}); restore or re-create the file") from None
