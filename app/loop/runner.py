"""Runs the ticks of one run: the same code in the loop process and in ``--fast``."""

from __future__ import annotations

import gc
from collections.abc import Callable, Iterator
from contextlib import contextmanager

from app.loop.ring import H_STOP
from app.loop.scheduler import Scheduler
from app.loop.task import TrackingTask

__all__ = ["TickRunner", "gc_paused", "run_ticks"]


@contextmanager
def gc_paused(collect: bool = True, disable: bool = True) -> Iterator[None]:
    """No garbage collection during a run.

    Why: a full collection takes 30-60 ms once numpy, scipy, h5py and pygame
    are loaded. Everything alive at start-up is frozen out of the collector's
    view, and collection is off until the run ends (the tick allocates only
    short-lived objects that reference counting frees). ``collect=False`` skips
    the collection before the run (``--fast``, where a pause costs no timing).
    ``disable=False`` only freezes: collections stay on but see just what the run
    allocated, so they are short (the main process, which must not grow over a
    long run and whose pauses cost frames, not ticks).
    """
    was_enabled = gc.isenabled()
    if collect:
        gc.collect()
    gc.freeze()
    if disable:
        gc.disable()
    try:
        yield
    finally:
        gc.unfreeze()
        if was_enabled:
            gc.enable()


class TickRunner:
    """The one tick loop, resumable: the loop process runs it to the end at once, ``--fast``
    a few ticks at a time between frames and recorder drains.

    Parameters
    ----------
    task : TrackingTask
    scheduler : Scheduler
    start_ns : int
        Deadline of tick 0 on the scheduler's clock.
    work_clock : callable
        Measures each tick's work (the scheduler's clock in real time,
        ``time.perf_counter_ns`` in ``--fast``).
    idle : callable, optional
        Called with the tick index every ``idle_every`` ticks after the tick's
        work is measured (the loop process watches its parent there).
    """

    def __init__(
        self,
        task: TrackingTask,
        scheduler: Scheduler,
        start_ns: int,
        work_clock: Callable[[], int],
        idle: Callable[[int], None] | None = None,
        idle_every: int = 0,
    ) -> None:
        task.start_ns = start_ns
        self.task = task
        self.scheduler = scheduler
        self._ticks = scheduler.ticks(task.spec.n_ticks, start_ns, task.prepare, task.rehearse)
        self._work_clock = work_clock
        self._idle = idle if idle_every else None
        self._idle_every = idle_every
        #: ticks run so far (the index of the next one)
        self.done = 0
        #: no tick left: all ran, or H_STOP ended the run
        self.finished = False

    def run(self, max_ticks: int | None = None) -> int:
        """Run up to ``max_ticks`` more ticks (all that are left if None); returns ``done``."""
        task = self.task
        header = task.ring.header
        work_clock = self._work_clock
        idle, every = self._idle, self._idle_every
        n = task.spec.n_ticks
        budget = -1 if max_ticks is None else max_ticks
        while budget != 0 and not self.finished:
            tick = next(self._ticks, None)
            if tick is None:
                self.finished = True
                break
            if header[H_STOP]:
                self.scheduler.stop()
                self.finished = True
                break
            w0 = work_clock()
            task.tick(tick)
            task.finish_tick(tick.index, work_clock() - w0)
            task.hand_over()  # after the row: a simulated participant sees what it showed
            self.done = done = tick.index + 1
            if idle is not None and done % every == 0:
                idle(tick.index)
            if done == n:
                self.finished = True
            budget -= 1
        return self.done


def run_ticks(
    task: TrackingTask,
    scheduler: Scheduler,
    start_ns: int,
    work_clock: Callable[[], int],
    idle: Callable[[int], None] | None = None,
    idle_every: int = 0,
) -> int:
    """Run all of the task's ticks (see :class:`TickRunner`); returns how many ran."""
    return TickRunner(task, scheduler, start_ns, work_clock, idle, idle_every).run()
