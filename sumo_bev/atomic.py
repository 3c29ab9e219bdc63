"""Atomic file writes: write a temporary file beside the target, then ``os.replace`` it into place.

A reader (or a run resumed after a kill) sees either the old file or the complete new one,
never half a file. Every writer of results, checkpoints, shards and pictures goes through here.

Model files (``checkpoint.pt``, ``policy.pt``, ``vae.pt``, snapshots) are written by :func:`torch_save` with a
SHA-256 sidecar ``<file>.sha256`` and read by :func:`torch_load`, which checks it: a flipped byte or a truncated
file is a :class:`ModelFileError` naming the file and what to do; NaN / inf weights are refused at save and at load.
A file without a sidecar (written before checksums) loads with a one-line warning. A full disk or a read-only
output is an :class:`OutputError` naming the file (:func:`output_error`); :func:`check_output_dir` checks an
output folder before any work starts.
"""
from __future__ import annotations

import contextlib
import errno
import hashlib
import io
import json
import os
import sys
import zipfile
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


def write_text(path, text: str, fsync: bool = False, resume: str = ""):
    """Write ``text`` atomically; a full disk or a read-only folder is an :class:`OutputError` naming ``path``."""
    try:
        with replacing(path) as tmp, open(tmp, "w", newline="") as f:
            f.write(text)
            if fsync:
                f.flush()
                os.fsync(f.fileno())
    except OSError as e:
        raise output_error(e, path, resume=resume) from None


def write_bytes(path, data, resume: str = "", before_rename=None) -> None:
    """Write ``data`` to ``path`` atomically (temp file, fsync, rename). A full disk or a read-only folder is an
    :class:`OutputError` naming ``path``, the bytes written (removed again) and ``resume``; ``path`` is then as it
    was. ``before_rename()`` runs once the data is on disk, before the rename (a sidecar that accepts both)."""
    path = Path(path)
    written = 0
    try:
        with replacing(path) as tmp:
            with open(tmp, "wb") as f:
                try:
                    f.write(data)
                    f.flush()
                    os.fsync(f.fileno())
                finally:
                    written = os.fstat(f.fileno()).st_size
            if before_rename is not None:
                before_rename()
    except OSError as e:
        raise output_error(e, path, written, resume) from None


def write_json(path, data, indent: int = 1):
    write_text(path, json.dumps(data, indent=indent, default=str))


# ---------------------------------------------------------------------------------------------------------------------
# Model files (checkpoint.pt, policy.pt, vae.pt, snapshots): a SHA-256 sidecar, checked on every load
# ---------------------------------------------------------------------------------------------------------------------

CHECKSUM_SUFFIX = ".sha256"
"""Sidecar of a model file: ``<file>.sha256``, in ``sha256sum`` format (``sha256sum -c policy.pt.sha256`` checks it)."""


class ModelFileError(ValueError):
    """A model file (checkpoint.pt, policy.pt, vae.pt) that is damaged, truncated, unreadable or holds NaN / inf:
    the message names the file and what to do. A ValueError, so every CLI reports it as ``error: ...`` (exit 2)."""


class OutputError(OSError):
    """An output that cannot be written (disk full, file size limit, read-only filesystem, no permission, a file
    where a folder must be): the message names the file, how much of it was written and how to resume."""

    def __str__(self):
        return str(self.args[1]) if len(self.args) == 2 else super().__str__()


_WHY = {errno.ENOSPC: "no space left on the device", errno.EDQUOT: "disk quota exceeded",
        errno.EFBIG: "file size limit reached", errno.EROFS: "read-only filesystem",
        errno.EACCES: "permission denied", errno.EPERM: "operation not permitted",
        errno.EEXIST: "a file stands where a folder is needed", errno.ENOTDIR: "a file stands where a folder is needed",
        errno.EISDIR: "a folder stands where a file is needed"}
DISK_ERRNOS = frozenset(_WHY)
"""errno values :func:`output_error` names (everything else is re-raised as it is)."""
DEFAULT_RESUME = "run the same command again"
"""What an :class:`OutputError` advises when its writer gives nothing more precise."""


def output_error(err: BaseException, path, written: int | None = None, resume: str = "") -> BaseException:
    """The :class:`OutputError` for an OSError met while writing ``path`` (``err`` itself for other errors or an
    OutputError already, with ``resume`` put in place of the default advice): why (from its errno), how many bytes
    were written, what to do."""
    if isinstance(err, OutputError):
        text = str(err)
        if resume and text.endswith(DEFAULT_RESUME) and not text.endswith(resume):
            return OutputError(err.errno, text[: -len(DEFAULT_RESUME)] + resume)
        return err
    if not isinstance(err, OSError) or err.errno not in DISK_ERRNOS:
        return err
    what = f"; {written} bytes of it were written and removed" if written else ""
    todo = "free space and " if err.errno in (errno.ENOSPC, errno.EDQUOT, errno.EFBIG) else \
        "make the output writable (or choose another) and "
    return OutputError(err.errno, f"{path}: cannot write it: {_WHY[err.errno]}{what}; "
                                 f"{todo}{resume or DEFAULT_RESUME}")


def check_output_dir(out, what: str = "output") -> bool:
    """Check, before any work, that folder ``out`` exists or can be made and takes a file (a probe file is created
    and removed): :class:`OutputError` naming it otherwise. Returns True when this call created the folder (so a
    start that fails may remove it again, :func:`remove_if_empty`)."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise OutputError(errno.EEXIST, f"{out}: the {what} path exists and is not a directory; "
                                        f"remove it or choose another --out")
    created = not out.exists()
    probe = out / f".write-probe.{os.getpid()}"
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as e:
        why = _WHY.get(e.errno, f"{type(e).__name__}: {e.strerror or e}")
        raise OutputError(e.errno or errno.EIO, f"{out}: the {what} folder is not writable ({why}); "
                                                f"choose a writable --out") from None
    return created


def remove_if_empty(folder) -> None:
    """Remove ``folder`` if it holds nothing (a failed start leaves no empty run folder behind)."""
    with contextlib.suppress(OSError):
        Path(folder).rmdir()


def checksum_path(path) -> Path:
    path = Path(path)
    return path.with_name(path.name + CHECKSUM_SUFFIX)


def sha256(data) -> str:
    return hashlib.sha256(data).hexdigest()


def _listed(path: Path) -> list[str] | None:
    """The digests the sidecar of ``path`` accepts (None: no sidecar). Two lines only between the two renames of
    :func:`torch_save` (new digest, then the old one): a kill there leaves a pair that still verifies."""
    side = checksum_path(path)
    try:
        text = side.read_text()
    except FileNotFoundError:
        return None
    except (OSError, UnicodeDecodeError) as e:
        raise ModelFileError(f"{side}: unreadable checksum file of {path.name} ({e}); restore it or delete it "
                             f"(the file then loads unverified, with a warning)") from None
    return [ln.split()[0].lower() for ln in text.splitlines() if ln.strip()]


def _write_sidecar(path: Path, digests: list[str]) -> None:
    write_text(checksum_path(path), "".join(f"{d}  {path.name}\n" for d in digests), fsync=True)


def write_checksum(path) -> Path:
    """Write the sidecar of an existing file (the shipped models, a copied file); returns its path."""
    path = Path(path)
    _write_sidecar(path, [sha256(path.read_bytes())])
    return checksum_path(path)


def remove(path) -> None:
    """Delete a model file and its checksum sidecar."""
    for p in (Path(path), checksum_path(path)):
        with contextlib.suppress(FileNotFoundError):
            p.unlink()


def nonfinite(obj, where: str = "") -> str | None:
    """The first floating tensor in ``obj`` (dicts, lists, tuples, nested) with a NaN or inf, as
    ``"key.path (N of M values)"``; None when every one is finite."""
    import torch

    if isinstance(obj, torch.Tensor):
        if (obj.is_floating_point() or obj.is_complex()) and obj.numel():
            bad = int((~torch.isfinite(obj)).sum())
            if bad:
                return f"{where or 'value'} ({bad} of {obj.numel()} values)"
        return None
    items = obj.items() if isinstance(obj, dict) else enumerate(obj) if isinstance(obj, (list, tuple)) else ()
    for k, v in items:
        hit = nonfinite(v, f"{where}.{k}" if where else str(k))
        if hit:
            return hit
    return None


_warned: set[str] = set()


def _warn_unverified(path: Path) -> None:
    key = str(path.resolve())
    if key not in _warned:
        _warned.add(key)
        print(f"warning: {path}: no checksum ({checksum_path(path).name} missing, a file from before checksums): "
              f"loaded unverified", file=sys.stderr, flush=True)


def torch_save(obj, path, what: str = "model file", resume: str = ""):
    """torch.save ``obj`` to ``path`` atomically with its SHA-256 sidecar (``<path>.sha256``), flushed to disk
    before the rename (checkpoints must survive a kill).

    Refused (:class:`ModelFileError`, nothing written, the old file kept) when a floating tensor holds NaN or inf.
    A full disk or a read-only folder: :class:`OutputError` naming the file, the bytes written, and ``resume``
    (what to do; default: free space and run the same command again); the old file and sidecar stay as they were.
    """
    import torch

    path = Path(path)
    bad = nonfinite(obj)
    if bad:
        raise ModelFileError(f"{path}: refusing to write a {what} with non-finite values ({bad}: NaN or inf); "
                             f"the file on disk is left as it was (the run diverged: lower the learning rate or "
                             f"resume from the last good checkpoint)")
    buf = io.BytesIO()
    torch.save(obj, buf)
    data = buf.getbuffer()
    digest = sha256(data)
    try:
        old = _listed(path) if path.is_file() else None
    except ModelFileError:  # an unreadable old sidecar: ours replaces it
        old = None
    # the sidecar accepts the new digest and the old file's until the rename is done (a kill in between verifies)
    write_bytes(path, data, resume, before_rename=lambda: _write_sidecar(path, [digest, *(old or [])[:1]]))
    try:
        _write_sidecar(path, [digest])
    except OSError as e:
        raise output_error(e, checksum_path(path), resume=resume) from None


def verify(path, what: str = "model file", fix: str = "") -> bytes:
    """The bytes of ``path`` once they match its sidecar (:class:`ModelFileError` naming the file and ``fix``
    otherwise); a file without a sidecar is returned with a one-line warning on stderr."""
    path = Path(path)
    data = path.read_bytes()
    listed = _listed(path)
    if listed is None:
        _warn_unverified(path)
    elif sha256(data) not in listed:
        raise ModelFileError(f"{path}: damaged {what}: its SHA-256 does not match {checksum_path(path).name} (the file "
                             f"changed after it was written: flipped bytes or truncated, {len(data)} bytes now); "
                             f"{fix or 'restore it from a copy or re-create it'}")
    return data


def copy_verified(src, dst, what: str = "model file") -> None:
    """Copy a model file (verified first) to ``dst`` atomically, with its sidecar."""
    data = verify(src, what)
    with replacing(dst) as tmp:
        Path(tmp).write_bytes(data)
    _write_sidecar(Path(dst), [sha256(data)])


def torch_load(path, what: str = "checkpoint", map_location="cpu", fix: str = ""):
    """``torch.load(path, weights_only=True)`` of a file checked against its SHA-256 sidecar (:func:`verify`), with
    one named error (:class:`ModelFileError`, a ValueError) for a file that does not match, torch cannot read
    (truncated, damaged, not a torch file) or that holds NaN / inf: ``"<path>: ... <what> (...); <fix>"``, without
    torch's advice to unpickle it with ``weights_only=False`` (never do that with a file you did not write)."""
    import torch

    fix = fix or "restore it from a copy or re-create it"
    data = verify(path, what, fix)
    try:
        obj = torch.load(io.BytesIO(data), map_location=map_location, weights_only=True)
    except Exception as e:  # noqa: BLE001 - torch raises many types for bad files
        text = str(e)
        if not zipfile.is_zipfile(io.BytesIO(data)) or "zip archive" in text or "central directory" in text:
            why = "truncated or not a torch zip file"
        elif "Weights only load failed" in text or type(e).__name__ == "UnpicklingError":
            why = "holds more than tensors and plain data, or is not a torch file; it is not loaded, as that could run code"
        else:
            why = f"{type(e).__name__}: {text.strip().splitlines()[0][:160] if text.strip() else 'unreadable'}"
        raise ModelFileError(f"{path}: unreadable {what} ({why}); {fix}") from None
    bad = nonfinite(obj)
    if bad:
        raise ModelFileError(f"{path}: {what} holds non-finite values ({bad}: NaN or inf), it is damaged; {fix}")
    return obj
