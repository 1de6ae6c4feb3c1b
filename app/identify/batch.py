"""Identification of many records in parallel processes, with a progress bar."""

from __future__ import annotations

import multiprocessing
import os
import sys
import time
from collections.abc import Callable, Sequence
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

from app.identify.record import IdentifyOptions, RecordIdentification, identify_record

__all__ = ["BatchResult", "default_jobs", "identify_many", "single_thread_blas"]

_BLAS_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def single_thread_blas() -> None:
    """Ask BLAS for one thread in processes started from now on (unless the user set it).

    Why: the fit does thousands of tiny matrix operations; a multi-threaded BLAS spins its
    threads on each and, on a loaded machine, makes them 100 times slower (measured: a 4x4
    ``expm`` 24 us with one thread, 2.9 ms with the default). Parallelism comes from the
    worker processes instead. Environment variables only reach processes started afterwards,
    so the workers are spawned, not forked.
    """
    for var in _BLAS_VARS:
        os.environ.setdefault(var, "1")


def default_jobs() -> int:
    """Worker processes by default: the CPUs this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


@dataclass(frozen=True)
class BatchResult:
    """Results in the order of the input records, the wall time, and per record the wall
    and CPU time inside the worker."""

    results: list[RecordIdentification]
    seconds: float
    per_record_s: list[float]
    per_record_cpu_s: list[float]


def _timed(path: str, options: IdentifyOptions) -> tuple[list[RecordIdentification], float, float]:
    t0 = time.perf_counter()
    c0 = time.process_time()
    out = identify_record(path, options)
    return out, time.perf_counter() - t0, time.process_time() - c0


def identify_many(
    records: Sequence[str | os.PathLike[str]],
    options: IdentifyOptions,
    *,
    jobs: int = 0,
    progress: bool = True,
    on_result: Callable[[RecordIdentification], None] | None = None,
) -> BatchResult:
    """Identify every record in ``jobs`` worker processes.

    Parameters
    ----------
    records : sequence of path-like
    options : IdentifyOptions
    jobs : int
        Worker processes (0: `default_jobs`). ``1`` still uses one worker process, so that
        serial and parallel runs do the same work in the same kind of process.
    progress : bool
        Show a progress bar on stderr (rich).
    on_result : callable, optional
        Called in the main process for every result as it arrives (e.g. to print errors).

    Returns
    -------
    BatchResult
    """
    single_thread_blas()
    n_jobs = jobs or default_jobs()
    paths = [str(Path(p)) for p in records]
    start = time.perf_counter()
    slots: list[list[RecordIdentification] | None] = [None] * len(paths)
    times = [0.0] * len(paths)
    cpu = [0.0] * len(paths)
    ctx = multiprocessing.get_context("spawn")
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeElapsedColumn

    bar = Progress(
        "[progress.description]{task.description}",
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        console=Console(file=sys.stderr),
        disable=not progress,
        transient=False,
    )
    with (
        bar,
        ProcessPoolExecutor(max_workers=min(n_jobs, max(1, len(paths))), mp_context=ctx) as pool,
    ):
        task = bar.add_task(f"identifying ({n_jobs} processes)", total=len(paths))
        futures: dict[Future[tuple[list[RecordIdentification], float, float]], int] = {
            pool.submit(_timed, p, options): i for i, p in enumerate(paths)
        }
        from concurrent.futures import as_completed

        for fut in as_completed(futures):
            i = futures[fut]
            res, dt, dc = fut.result()
            slots[i] = res
            times[i] = dt
            cpu[i] = dc
            if on_result is not None:
                for r in res:
                    on_result(r)
            bar.advance(task)
    flat = [r for group in slots if group is not None for r in group]
    return BatchResult(
        results=flat,
        seconds=time.perf_counter() - start,
        per_record_s=times,
        per_record_cpu_s=cpu,
    )
