"""Per-body sweeps over a population, in process or as Dask tasks (dask.distributed).

``run_per_body(func, bodies, workers=..., scheduler=...)`` calls ``func(body)`` for every
body and returns one :class:`BodyResult` per body, in input order: the value, or the
failure message when ``func`` raised (a failed body never stops the sweep).

Where the calls run:

* ``scheduler="tcp://HOST:8786"``: on an existing cluster (``dask scheduler`` and
  ``dask worker tcp://HOST:8786`` started elsewhere, each worker in a checkout of the same
  commit with its environment installed, so ``func``'s module imports there);
* ``workers=1`` (no scheduler): in this process, one body after the other; no Dask at all;
* otherwise: a LocalCluster of ``workers`` processes (default one per core), one thread each.

``func`` and the bodies are pickled (``func`` a module-level function or a
``functools.partial`` of one). A model that is expensive to build belongs in a
module-level ``functools.lru_cache`` function that ``func`` calls: each worker process
builds it once, at its first body, and keeps it for the others (in process: once); a model
that remembers its calls (the predictor's warm starts, off by default) would make a body's
answer depend on the bodies its worker ran before.

The workers' BLAS is single-threaded (distributed sets ``OMP_NUM_THREADS=1`` and the like in
them); in process it may split its sums over threads, so the two agree to the last bits
(~1e-15 relative on the coverage measurements), not always bit for bit.

Progress goes to stderr: bodies done / total, failures, elapsed time and an ETA.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class BodyResult:
    """One body's outcome: ``value`` when ``error`` is None, else ``error`` says why it failed.
    ``time_s``: wall time of the call [s] where it ran (NaN when its worker was lost)."""

    index: int
    value: Any = None
    error: str | None = None
    time_s: float = math.nan

    @property
    def ok(self) -> bool:
        return self.error is None


def default_workers() -> int:
    """One worker per core of this machine."""
    return os.cpu_count() or 1


def add_sweep_arguments(parser: argparse.ArgumentParser) -> None:
    """The ``--workers`` / ``--scheduler`` options of a command that sweeps over bodies."""
    parser.add_argument(
        "--workers",
        type=int,
        default=None,
        metavar="N",
        help="local worker processes for the per-body work (default: one per core); "
        "1: in this process, no Dask cluster",
    )
    parser.add_argument(
        "--scheduler",
        default=None,
        metavar="ADDRESS",
        help="run the per-body work on an existing Dask cluster, e.g. tcp://HOST:8786 (--workers is then ignored)",
    )


def run_per_body(
    func: Callable[[Any], Any],
    bodies: Sequence,
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    progress: bool = True,
    label: str = "sweep",
    on_result: Callable[[BodyResult], None] | None = None,
) -> list[BodyResult]:
    """``func(body)`` for every body (see the module docstring); results in input order.
    ``on_result``: called in this process with each result as it arrives (completion order)."""
    bodies = list(bodies)
    if workers is not None and workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    bar = Progress(len(bodies), label, enabled=progress)

    def done(r: BodyResult) -> BodyResult:
        bar.update(not r.ok)
        if on_result is not None:
            on_result(r)
        return r

    try:
        if scheduler is None and (workers or default_workers()) == 1:
            return [done(BodyResult(i, *_attempt(body, func))) for i, body in enumerate(bodies)]
        return _run_distributed(func, bodies, workers or default_workers(), scheduler, bar, done)
    finally:
        bar.close()


def failures(results: Sequence[BodyResult]) -> list[tuple[int, str]]:
    """(index, message) of every failed body, in input order."""
    return [(r.index, r.error) for r in results if not r.ok]


def failure_summary(failed: Sequence[tuple[int, str]], total: int, names: Sequence[str] | None = None) -> str:
    """ "N of M bodies failed: name: message; ..." ('' when none failed) from ``failed``
    ((index, message) pairs, see :func:`failures`); ``names`` per body index (default "body i")."""
    if not failed:
        return ""
    return f"{len(failed)} of {total} bodies failed: " + "; ".join(
        f"{names[i] if names is not None else f'body {i}'}: {msg}" for i, msg in failed
    )


def _attempt(body, call) -> tuple[Any, str | None, float]:
    """(value, None, seconds) of ``call(body)``, or (None, "Type: message", seconds) if it raised."""
    t0 = time.perf_counter()
    try:
        return call(body), None, time.perf_counter() - t0
    except Exception as exc:  # noqa: BLE001 - a body's failure is its result
        return None, f"{type(exc).__name__}: {exc}", time.perf_counter() - t0


def _run_distributed(func, bodies, workers: int, scheduler: str | None, bar, done) -> list[BodyResult]:
    """The bodies as tasks of a Dask cluster (see :class:`_client`); ``done`` gets each result."""
    from distributed import as_completed

    with _client(workers, scheduler) as client:
        bar.start()  # the ETA counts from the first task, not from the cluster's start-up
        futures = client.map(_attempt, bodies, call=func, pure=False)
        index = {f.key: i for i, f in enumerate(futures)}
        out: list[BodyResult | None] = [None] * len(bodies)
        for fut in as_completed(futures):
            i = index[fut.key]
            try:
                r = BodyResult(i, *fut.result())
            except Exception as exc:  # noqa: BLE001 - e.g. KilledWorker: the body failed, the sweep goes on
                r = BodyResult(i, None, f"{type(exc).__name__}: {exc}")
            out[i] = done(r)
    return out


class _client:
    """Context manager: a Client of the cluster at ``scheduler``, or of a new LocalCluster of
    ``workers`` single-threaded processes (closed on exit)."""

    def __init__(self, workers: int, scheduler: str | None):
        self.workers, self.scheduler, self.cluster, self.client = workers, scheduler, None, None

    def __enter__(self):
        from distributed import Client, LocalCluster

        if self.scheduler is not None:
            self.client = Client(self.scheduler)
        else:
            self.cluster = LocalCluster(
                n_workers=self.workers, threads_per_worker=1, processes=True, dashboard_address=None
            )
            self.client = Client(self.cluster)
        return self.client

    def __exit__(self, *exc):
        self.client.close()
        if self.cluster is not None:
            self.cluster.close()
        return False


class Progress:
    """A progress line on stderr: ``label: done/total bodies (failed), elapsed, ETA``.

    On a terminal the line is redrawn in place (``\\r``) after every body; elsewhere (a log
    file) a line is printed at every tenth of the bodies and at the end."""

    def __init__(self, total: int, label: str, enabled: bool = True, stream=None):
        self.total, self.label, self.enabled = total, label, enabled and total > 0
        self.stream = stream or sys.stderr
        self.done = self.failed = 0
        self.t0 = time.perf_counter()
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self._printed = -1

    def start(self) -> None:
        """Count the elapsed time from now."""
        self.t0 = time.perf_counter()

    def update(self, failed: bool = False) -> None:
        """One more body done (``failed``: it failed)."""
        self.done += 1
        self.failed += bool(failed)
        if not self.enabled:
            return
        if self.tty:
            self.stream.write("\r" + self.line() + "  ")
            self.stream.flush()
        elif self.done == self.total or (10 * self.done) // self.total > self._printed:
            self._printed = (10 * self.done) // self.total
            print(self.line(), file=self.stream, flush=True)

    def line(self) -> str:
        elapsed = time.perf_counter() - self.t0
        eta = elapsed / self.done * (self.total - self.done) if self.done else math.nan
        return (
            f"{self.label}: {self.done}/{self.total} bodies ({self.failed} failed), {_clock(elapsed)} elapsed, "
            f"ETA {_clock(eta)}"
        )

    def close(self) -> None:
        if self.enabled and self.tty and self.done:
            self.stream.write("\n")
            self.stream.flush()


def _clock(seconds: float) -> str:
    """``seconds`` as h:mm:ss or m:ss ('?' when unknown)."""
    if not math.isfinite(seconds):
        return "?"
    m, s = divmod(int(round(seconds)), 60)
    h, m = divmod(m, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m}:{s:02d}"
