"""Per-record work in forked processes, results in the order of the records.

Why forked: a forked worker starts with everything the parent has imported and loaded
(records in memory, definitions, models), so only a span of indices goes to it and only
its results come back; a spawned one would import numpy, scipy and h5py again (about as
long as analysing a few hundred records) and need the records pickled to it. Where fork
is not available, or the caller is itself a daemonic worker, the work runs in this process.

The results are the same as the serial path's, element for element: each item is computed
by the same function on the same input, and an item whose worker failed (an exception, a
result that cannot be sent, a worker that died) is computed again here, in order, so that
its exception is raised exactly where the serial loop would raise it.
"""

from __future__ import annotations

import multiprocessing
import os
import sys
from collections.abc import Callable, Iterator, Sequence
from multiprocessing.connection import Connection, wait
from typing import Any, TypeVar

__all__ = ["MIN_ITEMS_PER_JOB", "default_jobs", "ordered_map"]

T = TypeVar("T")
R = TypeVar("R")

#: fewer items than this per worker are not worth a fork (forking and sending results back
#: cost a few milliseconds; a record costs 5-20 ms)
MIN_ITEMS_PER_JOB = 32
#: items per message from a worker (a worker asks for the next span when done: balanced
#: on a machine whose other jobs take one core more than the other)
_SPAN = 16


def _can_fork() -> bool:
    return (
        sys.platform.startswith("linux")
        and "fork" in multiprocessing.get_all_start_methods()
        and not multiprocessing.current_process().daemon
    )


def default_jobs(n_items: int) -> int:
    """Worker processes for `n_items` items: one per usable CPU, at most one per
    `MIN_ITEMS_PER_JOB` items; 1 (this process) where fork is not available."""
    if not _can_fork():
        return 1
    try:
        cpus = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        cpus = os.cpu_count() or 1
    return max(1, min(cpus, n_items // MIN_ITEMS_PER_JOB))


def ordered_map(
    fn: Callable[[T], R], items: Sequence[T], jobs: int | None = None, span: int = _SPAN
) -> Iterator[R]:
    """``fn(item)`` for every item, in order, computed by `jobs` forked processes.

    Parameters
    ----------
    fn : callable
        A deterministic function of one item (it is not pickled: the workers inherit it).
    items : sequence
        Inherited by the workers, not pickled; the results are pickled back.
    jobs : int, optional
        Worker processes; None: `default_jobs`; 1: all in this process, lazily (exactly
        the plain loop ``for item in items: fn(item)``).
    span : int
        Items a worker takes at a time: many small items go in spans, so that a message
        carries several; a few long ones (figures) one by one, or one worker would take
        them all.

    Returns
    -------
    iterator
        The results in the order of `items`. An item whose worker raised is computed
        again when the iterator reaches it, so its exception propagates from there.
    """
    n = len(items)
    if jobs is None:
        jobs = default_jobs(n)
    if jobs <= 1 or n < 2 or not _can_fork():
        return (fn(item) for item in items)
    span = max(1, span)
    return _forked(fn, items, min(jobs, -(-n // span)), span)


def _worker(
    fn: Callable[[Any], Any],
    items: Sequence[Any],
    spans: Sequence[tuple[int, int]],
    next_span: Any,
    conn: Connection,
) -> None:
    """Take spans until none is left; send ``(span, [(ok, result) ...])`` for each."""
    try:
        while True:
            with next_span.get_lock():
                k = next_span.value
                next_span.value = k + 1
            if k >= len(spans):
                break
            lo, hi = spans[k]
            out: list[tuple[bool, Any]] = []
            for i in range(lo, hi):
                try:
                    out.append((True, fn(items[i])))
                except Exception:  # the parent computes it again and raises it in order
                    out.append((False, None))
            conn.send((k, out))
    except KeyboardInterrupt:
        pass
    finally:
        conn.close()


def _forked(fn: Callable[[T], R], items: Sequence[T], jobs: int, span: int) -> Iterator[R]:
    ctx = multiprocessing.get_context("fork")
    n = len(items)
    spans = [(lo, min(n, lo + span)) for lo in range(0, n, span)]
    next_span = ctx.Value("i", 0)
    results: list[list[tuple[bool, Any]] | None] = [None] * len(spans)
    procs = []
    conns = []
    try:
        for _ in range(jobs):
            parent, child = ctx.Pipe(duplex=False)
            p = ctx.Process(target=_worker, args=(fn, items, spans, next_span, child), daemon=True)
            p.start()
            child.close()
            procs.append(p)
            conns.append(parent)
        open_conns: list[Connection] = list(conns)
        while open_conns:
            for ready in wait(open_conns):
                c = next(x for x in open_conns if x is ready)
                try:
                    k, out = c.recv()
                except (EOFError, OSError):
                    open_conns.remove(c)  # done, or died: what it did not send is done here
                    continue
                results[k] = out
    finally:
        for c in conns:
            c.close()
        for p in procs:
            p.join(timeout=5)
            if p.is_alive():
                p.terminate()
                p.join()
    return _in_order(fn, items, spans, results)


def _in_order(
    fn: Callable[[T], R],
    items: Sequence[T],
    spans: Sequence[tuple[int, int]],
    results: Sequence[list[tuple[bool, Any]] | None],
) -> Iterator[R]:
    for (lo, hi), out in zip(spans, results, strict=True):
        for i in range(lo, hi):
            if out is not None and out[i - lo][0]:
                yield out[i - lo][1]
            else:  # failed or lost in a worker: here, where the serial loop would be
                yield fn(items[i])
