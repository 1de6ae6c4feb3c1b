"""Clocks the loop runs on: the real monotonic clock, and a virtual one for ``--fast`` and tests."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Protocol

__all__ = ["Clock", "MonotonicClock", "VirtualClock"]


class Clock(Protocol):
    """Integer nanoseconds; ``sleep_until`` returns the wake-up time."""

    def now_ns(self) -> int: ...

    def sleep_until(self, deadline_ns: int, prepare: Callable[[], object] | None = None) -> int: ...


class MonotonicClock:
    """``time.monotonic_ns`` with sleep-then-spin wake-up.

    ``time.sleep`` overshoots by 0.1-1 ms on a loaded Linux box; sleeping until
    ``spin_margin_ns`` before the deadline and then spinning wakes within a few
    microseconds of it, for the cost of spinning at most the margin.

    Parameters
    ----------
    spin_margin_ns : int
        How long before the deadline to stop sleeping and start spinning.
    """

    def __init__(self, spin_margin_ns: int = 1_500_000, prepare_lead_ns: int = 0) -> None:
        self.spin_margin_ns = int(spin_margin_ns)
        self.prepare_lead_ns = int(prepare_lead_ns)

    def now_ns(self) -> int:
        return time.monotonic_ns()

    def sleep_until(self, deadline_ns: int, prepare: Callable[[], object] | None = None) -> int:
        """Sleep, then spin, to ``deadline_ns``; returns the wake time.

        ``prepare`` (the part of the next tick that needs no input) runs while spinning,
        ``prepare_lead_ns`` before the deadline, so that it finds the tick's code and data
        in the caches and the tick after the deadline does too. It is skipped when there is
        no time left for it (the tick then does that part itself, after its wake-up).
        """
        now = time.monotonic_ns()
        coarse = deadline_ns - self.spin_margin_ns - now
        if coarse > 0:
            time.sleep(coarse * 1e-9)
        now = time.monotonic_ns()
        if prepare is not None and self.prepare_lead_ns > 0:
            start = deadline_ns - self.prepare_lead_ns
            if now < start:
                while now < start:
                    now = time.monotonic_ns()
                prepare()
                now = time.monotonic_ns()
        while now < deadline_ns:
            now = time.monotonic_ns()
        return now


class PlainSleepClock:
    """A plain ``time.sleep`` to the deadline: the naive baseline in benchmarks."""

    def now_ns(self) -> int:
        return time.monotonic_ns()

    def sleep_until(self, deadline_ns: int, prepare: Callable[[], object] | None = None) -> int:
        remaining = deadline_ns - time.monotonic_ns()
        if remaining > 0:
            time.sleep(remaining * 1e-9)
        return time.monotonic_ns()


class VirtualClock:
    """A clock that never waits: sleeping jumps straight to the deadline.

    Used by ``--fast`` (the very same loop, faster than real time) and by tests,
    which inject stalls with :meth:`advance`.
    """

    def __init__(self, start_ns: int = 0) -> None:
        self._now = int(start_ns)

    def now_ns(self) -> int:
        return self._now

    def advance(self, ns: int) -> None:
        self._now += int(ns)

    def sleep_until(self, deadline_ns: int, prepare: Callable[[], object] | None = None) -> int:
        # no real time to use: the tick prepares itself
        if deadline_ns > self._now:
            self._now = deadline_ns
        return self._now
