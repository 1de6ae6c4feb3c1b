"""Clocks the loop runs on: the real monotonic clock, and a virtual one for ``--fast`` and tests."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal, Protocol

__all__ = [
    "REHEARSAL_STOP_NS",
    "Clock",
    "MonotonicClock",
    "PlainSleepClock",
    "VirtualClock",
    "WaitDesign",
    "wait_design",
]


class Clock(Protocol):
    """Integer nanoseconds; ``sleep_until`` returns the wake-up time."""

    def now_ns(self) -> int: ...

    def sleep_until(
        self,
        deadline_ns: int,
        prepare: Callable[[], object] | None = None,
        rehearse: Callable[[], object] | None = None,
    ) -> int: ...


#: a rehearsal (see :class:`MonotonicClock`) stops this long before the deadline: longer
#: than one rehearsal takes, so that the wake-up stays a plain spin's
REHEARSAL_STOP_NS = 20_000


class MonotonicClock:
    """``time.monotonic_ns`` with sleep-then-spin wake-up.

    ``time.sleep`` overshoots by 0.1-1 ms on a loaded Linux box (under SCHED_FIFO by
    tens of microseconds); sleeping until ``spin_margin_ns`` before the deadline and then
    spinning wakes within a few microseconds of it, for the cost of spinning at most the
    margin. Since Python 3.11 ``time.sleep`` is ``clock_nanosleep`` on the monotonic clock,
    the sleep ``cyclictest`` measures.

    Parameters
    ----------
    spin_margin_ns : int
        How long before the deadline to stop sleeping and start spinning.
    prepare_lead_ns : int
        The ``prepare`` callable given to :meth:`sleep_until` runs this long before the
        deadline (0: never; the tick then does that part itself).
    now : callable, optional
        The time in integer nanoseconds (default ``time.monotonic_ns``); tests inject one.
    sleep : callable, optional
        Sleeps a number of seconds (default ``time.sleep``); tests inject one.
    adapt_max_ns : int, optional
        Up to this much is added to the margin, from how late the recent sleeps woke
        (twice a running maximum that decays by 1/32 per sleep); 0: a fixed margin. Why:
        on a virtual machine a CPU that went idle during the sleep can take a millisecond
        or more to get back, while a CPU kept busy by other programs wakes at once; the
        margin follows whichever the machine does.
    rehearse_stop_ns : int, optional
        With a ``rehearse`` callable given to :meth:`sleep_until`, the spin calls it over
        and over until this long before the deadline, then spins plainly (0: never
        rehearse). Why: on a virtual machine the Python code that follows a plain
        clock-reading spin runs at about half speed (measured: a fixed piece of work
        34 us after a plain spin, 17 us after a spin that ran Python work); a spin that
        rehearses the tick's arithmetic leaves the tick itself warm.
    nap_ns : int, optional
        A sleep longer than this is taken in two: to ``nap_ns`` before its end, then the
        rest (0: one sleep). Why: at normal priority beside busy programs, a task woken from
        a long sleep was often left waiting for the next scheduler tick, one woken from a
        short sleep seldom (measured, docs/realtime.md).
    """

    def __init__(
        self,
        spin_margin_ns: int = 1_500_000,
        prepare_lead_ns: int = 0,
        now: Callable[[], int] = time.monotonic_ns,
        sleep: Callable[[float], object] = time.sleep,
        adapt_max_ns: int = 0,
        rehearse_stop_ns: int = 0,
        nap_ns: int = 0,
    ) -> None:
        self.nap_ns = int(nap_ns)
        self.spin_margin_ns = int(spin_margin_ns)
        self.rehearse_stop_ns = int(rehearse_stop_ns)
        self.prepare_lead_ns = int(prepare_lead_ns)
        self.adapt_max_ns = int(adapt_max_ns)
        #: running maximum of how late a sleep woke (ns)
        self.oversleep_ns = 0
        self._now = now
        self._sleep = sleep

    def now_ns(self) -> int:
        return self._now()

    def _wait(
        self, target_ns: int, margin_ns: int, rehearse: Callable[[], object] | None = None
    ) -> int:
        """Sleep until ``margin_ns`` before ``target_ns``, spin the rest (rehearsing until
        ``rehearse_stop_ns`` before it); returns the time."""
        now = self._now
        t = now()
        coarse = target_ns - margin_ns - t
        if self.nap_ns and coarse > self.nap_ns:
            self._sleep((coarse - self.nap_ns) * 1e-9)
            t = now()
            coarse = target_ns - margin_ns - t
        if coarse > 0:
            self._sleep(coarse * 1e-9)
            t = now()
            if self.adapt_max_ns:
                over = t - (target_ns - margin_ns)
                decayed = self.oversleep_ns - (self.oversleep_ns >> 5)
                self.oversleep_ns = over if over > decayed else decayed
        if rehearse is not None and self.rehearse_stop_ns:
            stop = target_ns - self.rehearse_stop_ns
            while t < stop:
                rehearse()
                t = now()
        while t < target_ns:
            t = now()
        return t

    def sleep_until(
        self,
        deadline_ns: int,
        prepare: Callable[[], object] | None = None,
        rehearse: Callable[[], object] | None = None,
    ) -> int:
        """Wait for ``deadline_ns``; returns the wake time (never before the deadline).

        ``prepare`` (the part of the next tick that needs no input) runs ``prepare_lead_ns``
        before the deadline, so that it finds the tick's code and data in the caches and the
        tick after the deadline does too. The time is read again after every sleep and spin:
        a wait that was preempted past the point where preparing could still finish in time
        (half the lead before the deadline) skips it, and the tick then does that part itself.
        ``rehearse`` (side-effect free) is what the spin after preparing runs, see
        ``rehearse_stop_ns``.
        """
        lead = self.prepare_lead_ns
        margin = self.spin_margin_ns
        if self.adapt_max_ns:
            margin += min(2 * self.oversleep_ns, self.adapt_max_ns)
        if prepare is not None and lead > 0:
            # when the spin covers the prepare point, spin through it; otherwise sleep to it
            now = self._wait(deadline_ns - lead, max(0, margin - lead))
            if now < deadline_ns - lead // 2:
                prepare()
            else:
                rehearse = None  # nothing prepared: nothing to rehearse
        return self._wait(deadline_ns, margin, rehearse)


class PlainSleepClock:
    """A plain ``time.sleep`` to the deadline: the naive baseline in benchmarks."""

    def now_ns(self) -> int:
        return time.monotonic_ns()

    def sleep_until(
        self,
        deadline_ns: int,
        prepare: Callable[[], object] | None = None,
        rehearse: Callable[[], object] | None = None,
    ) -> int:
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

    def sleep_until(
        self,
        deadline_ns: int,
        prepare: Callable[[], object] | None = None,
        rehearse: Callable[[], object] | None = None,
    ) -> int:
        # no real time to use: the tick prepares itself
        if deadline_ns > self._now:
            self._now = deadline_ns
        return self._now


#: without SCHED_FIFO the loop spins (and prepares) in at most 1/this of each period
_FAIR_BUSY_DIVISOR = 10


@dataclass(frozen=True)
class WaitDesign:
    """How the loop waits for its deadlines, chosen once per run by :func:`wait_design`."""

    spin_margin_ns: int
    prepare_lead_ns: int
    #: one line for the terminal and the record (``rt_wait_design``)
    description: str
    #: the margin grows by up to this much with how late sleeps wake (0: fixed)
    adapt_max_ns: int = 0
    #: the spin rehearses the tick until this long before the deadline (0: never)
    rehearse_stop_ns: int = 0
    #: a longer sleep ends in a second sleep this long (0: one sleep per wait)
    nap_ns: int = 0

    def clock(self) -> MonotonicClock:
        return MonotonicClock(
            self.spin_margin_ns,
            self.prepare_lead_ns,
            adapt_max_ns=self.adapt_max_ns,
            rehearse_stop_ns=self.rehearse_stop_ns,
            nap_ns=self.nap_ns,
        )


def wait_design(
    *,
    fifo: bool,
    own_cpu: bool,
    rate_hz: int,
    spin_margin_us: float,
    fifo_spin_us: float,
    prepare_lead_us: float,
    fifo_spin_max_us: float = 0.0,
    spin_whole_period: Literal["auto", "always", "never"],
    spin_rehearsal: bool = False,
    nap_us: float = 0.0,
) -> WaitDesign:
    """The waiting design for the scheduling the loop process actually got.

    * SCHED_FIFO: sleep to ``fifo_spin_us`` before the deadline, then spin (cyclictest's
      way). Nothing of normal priority preempts the spin, and spinning the whole period
      would starve the kernel's own work on that CPU.
    * Normal scheduling: sleep to ``spin_margin_us`` before the deadline (50 us by
      default, at most a tenth of the period), prepare (at most that early) and spin the
      rest, one wake-up per tick. The timer slack of 1 ns (``realtime.timerslack_ns``)
      makes the sleep end within tens of microseconds; a loop that runs longer than its
      short slice on waking is preempted at the next scheduler tick and waits for a whole
      slice of another program, so the spin stays short. A sleep longer than ``nap_us``
      ends in a second sleep of ``nap_us``: the wake-up at the deadline then follows a
      short sleep, which the fair scheduler lets onto a busy CPU far more often.
      ``spin_whole_period`` (``always``, or ``auto`` with a CPU of its own) spins instead:
      the best on an idle virtual machine, whose idle CPUs take milliseconds to wake.

    With ``spin_rehearsal`` and a prepare lead, the spin after preparing rehearses the
    tick until :data:`REHEARSAL_STOP_NS` before the deadline (see :class:`MonotonicClock`).
    """
    lead = round(prepare_lead_us * 1000)
    stop = REHEARSAL_STOP_NS if spin_rehearsal and lead else 0
    rehearsal = f"; rehearsed to {stop // 1000} us before the deadline" if stop else ""
    prep = f"; the tick's input-free part {lead // 1000} us before it{rehearsal}" if lead else ""
    if fifo:
        # never a sleep between preparing and the deadline: another program would run in
        # it and leave the tick cold caches (tick work median 121 us against 16 us)
        margin = max(round(fifo_spin_us * 1000), lead)
        # an idle virtual CPU wakes late (measured: lateness p99 1.7 ms at 100 Hz without
        # added load, 0.1 us with it): the margin grows with the late wake-ups, up to
        # fifo_spin_max_us and a quarter of the period
        top = min(round(fifo_spin_max_us * 1000), 1_000_000_000 // rate_hz // 4)
        adapt = max(0, top - margin)
        grows = f" (up to {(margin + adapt) // 1000} us after late wake-ups)" if adapt else ""
        return WaitDesign(
            margin,
            lead,
            f"SCHED_FIFO: sleep, then spin the last {margin // 1000} us{grows}{prep}",
            adapt,
            stop,
        )
    if spin_whole_period == "always" or (spin_whole_period == "auto" and own_cpu):
        where = " on a CPU of its own" if own_cpu else ""
        return WaitDesign(
            2 * 1_000_000_000 // rate_hz,
            lead,
            f"spin through the whole period{where}{prep}",
            rehearse_stop_ns=stop,
        )
    # measured under load (docs/realtime.md): at normal priority a loop that spins for
    # long (1 ms at 100 Hz: lateness p99 15x the plain sleep's) waits for other programs'
    # time slices, so the spin is short; and the wake-up at the deadline comes after a
    # short sleep (nap_us), which a busy CPU gives way to at once far more often
    period = 1_000_000_000 // rate_hz
    nap = round(nap_us * 1000)
    margin = min(round(spin_margin_us * 1000), period // _FAIR_BUSY_DIVISOR)
    lead = min(lead, margin)
    stop = stop if lead > stop else 0  # a lead shorter than the stop leaves no rehearsal
    rehearsal = f"; rehearsed to {stop // 1000} us before the deadline" if stop else ""
    prep = f"; the tick's input-free part {lead // 1000} us before it{rehearsal}" if lead else ""
    naps = f" (in two, the second {nap // 1000} us)" if nap else ""
    return WaitDesign(
        margin, lead, f"sleep{naps}, then spin the last {margin // 1000} us{prep}", 0, stop, nap
    )
