"""CSV files: a step log that survives a resume, and whole tables written atomically.

* :class:`CSVLog`: append-only log with a ``step`` column (training curves); on resume the rows
  past the checkpoint's step are dropped, so the log equals an uninterrupted run's.
* :func:`write_csv_atomic` / :func:`read_csv`: a whole table at once (results, summaries),
  replaced atomically (:mod:`sumo_bev.atomic`); a missing file reads as no rows.
"""
from __future__ import annotations

import csv
import io
from pathlib import Path

from .atomic import output_error, write_text


class CSVLog:
    """Append-only CSV of ``columns``; each :meth:`write` is on disk when it returns.

    ``keep_until_step``: None starts a new file (header only); an int keeps the existing rows
    whose ``step`` is <= it. A file written with fewer of these columns (a run begun before a
    column was added) keeps its rows, the new columns empty; rows with other columns are dropped.
    ``float_format`` (e.g. ``".6g"``) formats float values; None writes them as ``str()`` does.
    """

    def __init__(self, path, columns: list[str], keep_until_step: int | None, float_format: str | None = None):
        self.path, self.columns, self.float_format = Path(path), list(columns), float_format
        rows = []
        if keep_until_step is not None and self.path.is_file():
            with self.path.open(newline="") as f:
                rd = csv.DictReader(f)
                if rd.fieldnames and "step" in rd.fieldnames and set(rd.fieldnames) <= set(self.columns):
                    rows = [r for r in rd if int(float(r["step"])) <= keep_until_step]
        try:
            with self.path.open("w", newline="") as f:
                w = csv.DictWriter(f, self.columns)
                w.writeheader()
                w.writerows(rows)
        except OSError as e:  # a full disk, a read-only folder: named
            raise output_error(e, self.path) from None

    def _fmt(self, v):
        return format(v, self.float_format) if self.float_format and isinstance(v, float) else v

    def write(self, row: dict):
        """Append one row (missing columns empty, extra keys ignored)."""
        try:
            with self.path.open("a", newline="") as f:
                csv.DictWriter(f, self.columns).writerow({k: self._fmt(row.get(k, "")) for k in self.columns})
        except OSError as e:  # a full disk: named (the caller adds how to resume)
            raise output_error(e, self.path) from None


def write_csv_atomic(path, columns, rows):
    """The whole table (header + rows; keys not in ``columns`` ignored), fsynced, replacing ``path`` atomically."""
    buf = io.StringIO()
    w = csv.DictWriter(buf, columns, extrasaction="ignore")
    w.writeheader()
    w.writerows(rows)
    write_text(path, buf.getvalue(), fsync=True)


def read_csv(path) -> list[dict]:
    """Rows of a CSV as dicts of strings; [] if the file does not exist."""
    p = Path(path)
    if not p.is_file():
        return []
    with p.open(newline="") as f:
        return list(csv.DictReader(f))
