"""The results table of a sweep: one CSV row per flight, appended and flushed as flights finish.

A row holds a stable id (a hash of the flight's full resolved configuration), its status and
reason, every setting, the collected metrics, timings and the ``quadsim fly`` command that
flies it again. A killed sweep keeps every row written so far (a half-written last line is cut
off when the table is opened again); re-running skips rows with a final status and flies the
``interrupted`` ones again. At the end of a sweep the table is rewritten in the spec's order,
one row per id (the last one written), through a temporary file, so it is never half-written.
"""

from __future__ import annotations

import csv
import hashlib
import json
import os
from pathlib import Path
from typing import Any, Iterable

from quadsim.errors import QuadsimError
from quadsim.runner import RunStatus
from quadsim.cli.sweeps import metrics as M
from quadsim.cli.sweeps import settings as S

HEAD = ("id", "status", "reason")
TAIL = ("wall_s", "setup_s", "worker", "command")
# Columns that differ between two sweeps of the same flights (where and how fast they ran).
MACHINE_COLUMNS = ("wall_s", "setup_s", "worker")
# Statuses flown again when a sweep is re-run.
UNFINISHED = (RunStatus.INTERRUPTED.value,)


def columns(metric_names: Iterable[str]) -> list[str]:
    """Every column of a table collecting ``metric_names``."""
    return [*HEAD, *S.columns(), *metric_names, *TAIL]


def volatile_columns(metric_names: Iterable[str]) -> list[str]:
    """Columns that legitimately differ between runs of the same sweep (timings, worker)."""
    return [*MACHINE_COLUMNS, *(m for m in metric_names if M.METRICS[m].timing)]


def row_id(resolved: dict[str, Any]) -> str:
    """A stable id of a flight's resolved settings (the same flight, the same id, in any sweep)."""
    text = json.dumps(resolved, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:12]


def cell(value: Any) -> str:
    """A value as CSV text: floats to round-trip exactly, None empty, bools lower case."""
    if value is None:
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    return str(value)


class ResultsTable:
    """A sweep's CSV table at ``path`` with the given columns.

    Raises:
        QuadsimError: when the file exists with other columns (another spec's metrics).
    """

    def __init__(self, path: Path, cols: list[str]) -> None:
        self.path, self.columns = Path(path), list(cols)
        self._file = None
        if self.path.exists():
            with self.path.open(newline="") as f:
                header = next(csv.reader(f), None)
            if header is not None and header != self.columns:
                raise QuadsimError(
                    f"{self.path} holds a results table with other columns (another spec or other metrics); "
                    "pass --out NEW.csv or remove the file")

    def rows(self) -> dict[str, dict[str, str]]:
        """Rows already in the file by id (the last one written wins; a truncated line is skipped)."""
        if not self.path.exists():
            return {}
        with self.path.open(newline="") as f:
            reader = csv.reader(f)
            next(reader, None)
            return {r[0]: dict(zip(self.columns, r)) for r in reader if len(r) == len(self.columns)}

    def finished(self, rows: dict[str, dict[str, str]] | None = None) -> set[str]:
        """Ids with a final status: a re-run skips them (of ``rows``, if already read)."""
        return {i for i, r in (self.rows() if rows is None else rows).items() if r["status"] not in UNFINISHED}

    def append(self, row: dict[str, Any]) -> None:
        """Write one row and flush it to disk (so a killed sweep keeps it)."""
        if self._file is None:
            self._open()
        self._writer.writerow([cell(row.get(c)) for c in self.columns])
        self._file.flush()
        os.fsync(self._file.fileno())

    def _open(self) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        new = not self.path.exists() or self.path.stat().st_size == 0
        if not new:
            _cut_partial_line(self.path)
        self._file = self.path.open("a", newline="")
        self._writer = csv.writer(self._file)
        if new:
            self._writer.writerow(self.columns)

    def close(self) -> None:
        """Close the file (appending opens it again)."""
        if self._file is not None:
            self._file.close()
            self._file = None

    def compact(self, order: list[str]) -> None:
        """Rewrite the table with one row per id, the ids in ``order`` first (others after)."""
        self.close()
        if not self.path.exists():  # nothing flown (e.g. the cluster was unreachable): no file
            return
        rows = self.rows()
        wanted = set(order)
        ids = [i for i in order if i in rows] + [i for i in rows if i not in wanted]
        tmp = self.path.with_name(self.path.name + ".tmp")
        with tmp.open("w", newline="") as f:
            writer = csv.writer(f)
            writer.writerow(self.columns)
            writer.writerows([rows[i][c] for c in self.columns] for i in ids)
        os.replace(tmp, self.path)


def _cut_partial_line(path: Path) -> None:
    """Drop a last line a killed writer left without its newline."""
    data = path.read_bytes()
    if data and not data.endswith(b"\n"):
        with path.open("r+b") as f:
            f.truncate(data.rfind(b"\n") + 1)


def read(path: str | Path) -> list[dict[str, str]]:
    """The rows of a results table (for plots and comparisons)."""
    path = Path(path)
    if not path.is_file():
        raise QuadsimError(f"results table {path} not found; run quadsim sweep first")
    with path.open(newline="") as f:
        return list(csv.DictReader(f))
