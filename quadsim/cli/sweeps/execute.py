"""Running a sweep's flights on a Dask cluster: a local one (all cores) or an existing one.

One code path: ``client.submit`` per flight and ``as_completed``, whether the client talks to a
:class:`distributed.LocalCluster` started here (processes, one thread each) or to a scheduler
given by address. Rows are written as flights finish; Ctrl-C cancels what is left, writes those
flights as ``interrupted`` rows (flown again on the next run) and keeps every finished row.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import signal
import sys
import threading
import time
from collections import Counter
from typing import Iterator

from quadsim.errors import QuadsimError
from quadsim.runner import RunStatus
from quadsim.cli.sweeps import results as R
from quadsim.cli.sweeps import settings as S
from quadsim.cli.sweeps.flight import fly_one
from quadsim.cli.sweeps.spec import SweepSpec, flights

CONNECT_TIMEOUT_S = 10


@dataclasses.dataclass
class SweepResult:
    """What a sweep did: flights in the spec, skipped (already in the table), flown, by status."""

    total: int
    skipped: int
    flown: int
    statuses: Counter
    wall_s: float
    interrupted: bool = False

    @property
    def flights_per_s(self) -> float:
        """Flights flown per second of wall time (set-up of the cluster included)."""
        return self.flown / self.wall_s if self.wall_s > 0 else 0.0


def plan(spec: SweepSpec) -> dict[str, dict]:
    """The sweep's flights by row id, in spec order; each value is the row's configuration part.

    A flight listed twice (a choice drawn twice) is one row: the same settings fly the same flight.
    """
    rows: dict[str, dict] = {}
    for flight in flights(spec):
        resolved = S.resolved(S.parse(flight))
        rid = R.row_id(resolved)
        rows.setdefault(rid, {"flight": flight, "row": {"id": rid, **resolved, "command": S.command(flight)}})
    return rows


@contextlib.contextmanager
def client(*, workers: int | None = None, scheduler: str | None = None) -> Iterator:
    """A Dask client: on the cluster at ``scheduler``, else on a new LocalCluster of ``workers`` processes."""
    from distributed import Client, LocalCluster

    if scheduler is not None:
        try:
            c = Client(scheduler, timeout=CONNECT_TIMEOUT_S)
        except (OSError, TimeoutError) as exc:
            raise QuadsimError(f"cannot reach the Dask scheduler at {scheduler} ({exc}); start one "
                               "(dask scheduler) or leave --scheduler out to use the local cores") from None
        with c:
            yield c
        return
    n = workers or os.cpu_count() or 1
    with _workers_ignore_ctrl_c():
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=":0")
    with cluster, Client(cluster) as c:
        yield c


@contextlib.contextmanager
def _workers_ignore_ctrl_c() -> Iterator[None]:
    """Start worker processes with SIGINT ignored (inherited): Ctrl-C at the terminal reaches the
    whole process group, and it is the sweep's to handle (rows kept, cluster closed), not theirs."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def run(spec: SweepSpec, *, workers: int | None = None, scheduler: str | None = None) -> SweepResult:
    """Fly every flight of ``spec`` not already finished in its table; rows appended as they finish."""
    from distributed import as_completed
    from tqdm import tqdm

    start = time.perf_counter()
    planned = plan(spec)
    table = R.ResultsTable(spec.out, R.columns(spec.metrics))
    done = table.finished() & set(planned)
    todo = [rid for rid in planned if rid not in done]
    statuses: Counter = Counter()
    flown, interrupted = 0, False
    try:
        if todo:
            with client(workers=workers, scheduler=scheduler) as c:
                futures = {c.submit(fly_one, planned[rid]["flight"], spec.metrics, _log_path(spec, rid),
                                    pure=False): rid for rid in todo}
                bar = tqdm(total=len(futures), desc="sweep", unit="flight", disable=None, file=sys.stderr)
                try:
                    for future in as_completed(futures):
                        rid = futures.pop(future)
                        row = {**planned[rid]["row"], **_outcome(future)}
                        table.append(row)
                        statuses[row["status"]] += 1
                        flown += 1
                        bar.update()
                except KeyboardInterrupt:
                    interrupted = True
                    c.cancel(list(futures))
                    reason = "the sweep was stopped before this flight finished; re-run to fly it"
                    for rid in futures.values():
                        table.append({**planned[rid]["row"], "status": RunStatus.INTERRUPTED.value, "reason": reason})
                    statuses[RunStatus.INTERRUPTED.value] += len(futures)
                finally:
                    bar.close()
    finally:
        table.compact(list(planned))
    return SweepResult(total=len(planned), skipped=len(done), flown=flown, statuses=statuses,
                       wall_s=time.perf_counter() - start, interrupted=interrupted)


def _log_path(spec: SweepSpec, rid: str) -> str | None:
    return None if spec.log_dir is None else str(spec.log_dir / f"{rid}.mcap")


def _outcome(future) -> dict:
    """A finished future's row part; a lost worker or a failed task is an ``error`` row, not a lost sweep."""
    exc = future.exception()
    if exc is not None:
        return {"status": "error", "reason": f"{type(exc).__name__}: {exc}"}
    return future.result()
