"""Running a sweep's flights on a Dask cluster: a local one (all cores) or an existing one.

One code path: ``client.submit`` per flight and ``as_completed``, whether the client talks to a
:class:`distributed.LocalCluster` started here (processes, one thread each) or to a scheduler
given by address. Rows are written as flights finish; Ctrl-C (or SIGTERM) cancels what is left,
writes those flights as ``interrupted`` rows (flown again on the next run) and keeps every
finished row. A flight whose worker was lost (killed, its connection closed) is ``interrupted``
too; ``error`` is kept for an exception raised by the flight itself.

The LocalCluster's workers ignore SIGINT (started with it blocked, then a preload,
:func:`flight.dask_setup`): the terminal sends Ctrl-C to the whole process group, and it is the
sweep's to handle. While the cluster
starts and while it closes, Ctrl-C and SIGTERM are deferred: the cluster comes up (or down)
whole, then the interrupt is raised, so no worker is left behind and Dask has no half-started
cluster to complain about at exit.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import logging
import os
import signal
import sys
import threading
import time
from collections import Counter
from multiprocessing import resource_tracker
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
    """A Dask client: on the cluster at ``scheduler``, else on a new LocalCluster of ``workers`` processes.

    Raises:
        KeyboardInterrupt: Ctrl-C or SIGTERM came while the local cluster started (it is closed).
    """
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
    cluster = c = None
    with _interrupts_deferred() as starting:
        try:
            # Workers log errors only: a flight cancelled by Ctrl-C is not worth a warning.
            cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=":0",
                                   preload=[WORKER_PRELOAD], silence_logs=logging.ERROR)
            c = Client(cluster)
        except Exception:
            _close(c, cluster)
            if starting.signal is None:
                raise
            raise KeyboardInterrupt from None  # a worker stopped by that Ctrl-C before it ignored it
    try:
        if starting.signal is not None:
            raise KeyboardInterrupt
        yield c
    except BaseException:
        with _interrupts_deferred():  # a second Ctrl-C must not leave workers behind
            _close(c, cluster)
        raise
    with _interrupts_deferred() as closing:
        _close(c, cluster)
    if closing.signal is not None:  # a Ctrl-C or SIGTERM while closing still stops the sweep
        raise KeyboardInterrupt


def _close(*things) -> None:
    for thing in things:
        if thing is not None:
            thing.close()


# Run in each LocalCluster worker as it starts: it ignores SIGINT (flight.dask_setup).
WORKER_PRELOAD = "quadsim.cli.sweeps.flight"


class _Deferred:
    """The first SIGINT or SIGTERM received while deferred (None: none)."""

    signal: str | None = None

    def handle(self, signum: int, _frame) -> None:
        self.signal = self.signal or signal.Signals(signum).name


@contextlib.contextmanager
def _interrupts_deferred() -> Iterator[_Deferred]:
    """Record Ctrl-C and SIGTERM instead of raising them mid-way (off the main thread: no change).

    SIGINT is also blocked meanwhile: the threads Dask starts here and the worker processes they
    spawn inherit the mask, so a Ctrl-C at the terminal cannot stop a worker while it imports,
    before its preload ignores SIGINT; here it stays pending and reaches the handler on unblocking.
    """
    deferred = _Deferred()
    if threading.current_thread() is not threading.main_thread():
        yield deferred
        return
    # multiprocessing starts its resource tracker on the first spawn and then unblocks SIGINT in the
    # spawning thread, whatever its mask was: started here first, it leaves the mask alone.
    resource_tracker.ensure_running()
    previous = {s: signal.signal(s, deferred.handle) for s in (signal.SIGINT, signal.SIGTERM)}
    mask = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield deferred
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, mask)  # a pending Ctrl-C is handled here
        for s, handler in previous.items():
            signal.signal(s, handler)


def table(spec: SweepSpec, planned: dict[str, dict], *,
          fresh: bool = False) -> tuple[R.ResultsTable, set[str]]:
    """The spec's results table and the ids already finished in it (none with ``fresh``: it is emptied).

    Raises:
        QuadsimError: the table holds rows this spec does not fly (another spec's, or this one
            before its settings changed): mixing them would put them into its plots.
    """
    if fresh and spec.out.exists():
        # Set aside, not deleted: restored if the sweep fails before writing a row (see run).
        os.replace(spec.out, _set_aside(spec))
    results = R.ResultsTable(spec.out, R.columns(spec.metrics))
    existing = results.rows()
    foreign = set(existing) - set(planned)
    if foreign:
        raise QuadsimError(f"{spec.out} holds {len(foreign)} rows that this spec does not fly (another "
                           "spec's, or its settings changed); pass --out NEW.csv to keep both, or --fresh "
                           "to fly this spec into it from scratch")
    return results, results.finished(existing) & set(planned)


def _set_aside(spec: SweepSpec):
    return spec.out.with_name(f".{spec.out.name}.before-fresh")


def run(spec: SweepSpec, *, workers: int | None = None, scheduler: str | None = None,
        fresh: bool = False) -> SweepResult:
    """Fly every flight of ``spec`` not already finished in its table; rows appended as they finish.

    With ``fresh`` the old table is set aside, and put back if the sweep fails (an unreachable
    scheduler) before its first row is written.
    """
    old = _set_aside(spec)
    try:
        result = _run(spec, workers=workers, scheduler=scheduler, fresh=fresh)
    except BaseException:
        if old.exists() and not spec.out.exists():
            os.replace(old, spec.out)
        raise
    finally:
        old.unlink(missing_ok=True)
    return result


def _run(spec: SweepSpec, *, workers: int | None, scheduler: str | None, fresh: bool) -> SweepResult:
    from distributed import as_completed
    from tqdm import tqdm

    start = time.perf_counter()
    planned = plan(spec)
    rows, done = table(spec, planned, fresh=fresh)
    pending = [rid for rid in planned if rid not in done]
    statuses: Counter = Counter()
    flown, interrupted = 0, False
    try:
        if pending:
            with client(workers=workers, scheduler=scheduler) as c:
                futures = {c.submit(fly_one, planned[rid]["flight"], spec.metrics, _log_path(spec, rid),
                                    pure=False): rid for rid in pending}
                bar = tqdm(total=len(futures), desc="sweep", unit="flight", disable=None, file=sys.stderr)
                try:
                    for future in as_completed(futures):
                        rid = futures.pop(future)
                        row = {**planned[rid]["row"], **_outcome(future)}
                        # Off the pending list first: a Ctrl-C during the write leaves the row whole
                        # (kept) or cut off (flown again), never overwritten by an interrupted row.
                        pending.remove(rid)
                        rows.append(row)
                        statuses[row["status"]] += 1
                        flown += 1
                        bar.update()
                finally:  # what is left is cancelled when the client closes (its futures are released)
                    bar.close()
    except KeyboardInterrupt:
        interrupted = True
        reason = "the sweep was stopped before this flight finished; re-run to fly it"
        for rid in pending:
            rows.append({**planned[rid]["row"], "status": RunStatus.INTERRUPTED.value, "reason": reason})
        statuses[RunStatus.INTERRUPTED.value] += len(pending)
    finally:
        rows.compact(list(planned))
    return SweepResult(total=len(planned), skipped=len(done), flown=flown, statuses=statuses,
                       wall_s=time.perf_counter() - start, interrupted=interrupted)


def _log_path(spec: SweepSpec, rid: str) -> str | None:
    return None if spec.log_dir is None else str(spec.log_dir / f"{rid}.mcap")


def _outcome(future) -> dict:
    """A finished future's row part. ``fly_one`` returns a row for whatever the flight raises, so an
    exception here comes from the infrastructure: a lost worker or connection is an ``interrupted``
    row (flown again on the next run); anything else (say, a worker without quadsim) is ``error``."""
    from distributed import KilledWorker

    lost = {"status": RunStatus.INTERRUPTED.value, "reason": "its task was cancelled (the connection to the "
            "scheduler was lost?); re-run to fly it"}
    if future.status == "cancelled":
        return lost
    try:
        exc = future.exception()
        if exc is None:
            return future.result()
    except asyncio.CancelledError:  # a BaseException: it would escape every handler
        return lost
    reason = f"{type(exc).__name__}: {exc}"
    if isinstance(exc, (KilledWorker, OSError, TimeoutError, asyncio.CancelledError)):  # CommClosedError too
        return {"status": RunStatus.INTERRUPTED.value,
                "reason": f"its worker was lost ({reason}); re-run to fly it"}
    return {"status": "error", "reason": reason}
