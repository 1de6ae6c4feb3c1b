"""Periodic interruptions of the loop's CPU, and deadlines placed between them.

Why: on a virtual machine the host interrupts each virtual CPU at a fixed rate (on the
machine this was built on, for 10-30 us once every millisecond, at a phase of the
guest's monotonic clock that moves by about 1 us a second). Nothing inside the guest
can stop it. A tick whose work (15-20 us) overlaps such an interruption takes twice as
long, and because the loop's deadlines keep one phase against a 1 ms grid, a run whose
deadlines happen to sit just before the interruptions has *every* tick slowed. So before
tick 0 the loop spins on its CPU for a moment, finds where in the millisecond the
interruptions fall (:func:`probe_gaps`), and starts its grid in the middle of the widest
quiet stretch (:func:`choose_phase`). The deadlines are still an exact grid on the
monotonic clock; only where the grid starts is chosen. On a machine without such
interruptions nothing is found and nothing changes.

Pure functions except :func:`probe_gaps`, which reads the clock it is given.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

__all__ = ["PhasePlan", "choose_phase", "phase_start", "probe_gaps"]

#: the period the interruptions are looked for at (the host's tick on the machine measured)
BASE_NS = 1_000_000
#: a clock read this much later than the previous one was interrupted
MIN_GAP_NS = 3_000
#: longer than this is a preemption or a stall, not a periodic interruption
MAX_GAP_NS = 300_000
#: the histogram's bin (ns)
BIN_NS = 10_000
#: a bin is busy when interruptions covered it in at least this share of the periods probed
BUSY_SHARE = 0.05


@dataclass(frozen=True)
class PhasePlan:
    """Where in each ``base_ns`` the deadlines go, and why.

    Attributes
    ----------
    phase_ns : int or None
        The deadlines' phase modulo ``base_ns``; None when it is left as it comes.
    margin_ns : int
        How far the protected window is from the nearest busy bin (either side).
    busy_ns : tuple of (int, int)
        The busy stretches found, as (start, end) phases in ns (end may wrap past base).
    reason : str
        One line for the record (``rt_deadline_phase``).
    """

    phase_ns: int | None
    margin_ns: int
    busy_ns: tuple[tuple[int, int], ...]
    reason: str


def probe_gaps(
    now_ns: Callable[[], int],
    duration_ns: int,
    min_gap_ns: int = MIN_GAP_NS,
    max_gap_ns: int = MAX_GAP_NS,
) -> list[tuple[int, int]]:
    """Spin reading ``now_ns`` for ``duration_ns``; return the (before, after) clock
    readings of every pair further apart than ``min_gap_ns`` and at most ``max_gap_ns``.

    Run by the loop on its own CPU at its own priority: what interrupts this spin
    interrupts the ticks.
    """
    gaps: list[tuple[int, int]] = []
    t0 = last = now_ns()
    end = t0 + duration_ns
    while last < end:
        t = now_ns()
        d = t - last
        if d > min_gap_ns and d <= max_gap_ns:
            gaps.append((last, t))
        last = t
    return gaps


def _busy_bins(
    gaps: Sequence[tuple[int, int]], duration_ns: int, base_ns: int, bin_ns: int
) -> list[bool]:
    n_bins = base_ns // bin_ns
    hits = [0] * n_bins
    for a, b in gaps:
        first, last = a // bin_ns, b // bin_ns  # absolute bins, so a wrap needs no care
        for j in range(first, min(last, first + n_bins - 1) + 1):
            hits[j % n_bins] += 1
    periods = max(1, duration_ns // base_ns)
    return [h >= BUSY_SHARE * periods for h in hits]


def choose_phase(
    gaps: Sequence[tuple[int, int]],
    duration_ns: int,
    period_ns: int,
    before_ns: int = 30_000,
    after_ns: int = 120_000,
    base_ns: int = BASE_NS,
    bin_ns: int = BIN_NS,
) -> PhasePlan:
    """The deadline phase that keeps ``[deadline - before_ns, deadline + after_ns]``
    furthest from the interruptions in ``gaps`` (from :func:`probe_gaps` over
    ``duration_ns``): the end of the wait and the tick's work.

    The window is centred in the widest stretch of bins that no interruption covered in
    at least :data:`BUSY_SHARE` of the periods probed; the interruptions' slow drift then
    has half of the rest of that stretch to cross either way before it reaches a tick.

    Parameters
    ----------
    gaps : sequence of (int, int)
        Interrupted clock readings, absolute ns on the loop's clock.
    duration_ns : int
        How long the probe spun.
    period_ns : int
        The loop's period: only a multiple of ``base_ns`` keeps one phase for every tick.
    before_ns, after_ns : int
        What each tick needs free before its deadline (the spin's last stretch, whose
        interruption would make the wake-up late) and after it (its work, with room).
    """
    window_ns = before_ns + after_ns
    if period_ns % base_ns:
        return PhasePlan(
            None, 0, (), f"not applied: the period ({period_ns / 1e3:g} us) is not a multiple "
            f"of {base_ns / 1e3:g} us, so the ticks have no one phase to place"
        )  # fmt: skip
    busy = _busy_bins(gaps, duration_ns, base_ns, bin_ns)
    n = len(busy)
    if not any(busy):
        return PhasePlan(
            None, 0, (), f"not applied: no periodic interruption of the loop's CPU found "
            f"({len(gaps)} short gaps in {duration_ns / 1e6:g} ms)"
        )  # fmt: skip
    # stretches of busy bins, and the widest stretch of free ones (circular)
    start = next(i for i in range(n) if busy[i] and not busy[i - 1]) if not all(busy) else 0
    stretches: list[tuple[int, int]] = []
    best_free = (0, 0)  # (length in bins, first bin)
    i = 0
    while i < n:
        j = (start + i) % n
        run = 0
        while i + run < n and busy[(start + i + run) % n] == busy[j]:
            run += 1
        if busy[j]:
            stretches.append((j * bin_ns, (j + run) * bin_ns))
        elif run > best_free[0]:
            best_free = (run, j)
        i += run
    free_ns = best_free[0] * bin_ns
    where = ", ".join(f"{a / 1e3:.0f}-{b / 1e3:.0f} us" for a, b in stretches)
    if free_ns < window_ns:
        return PhasePlan(
            None, 0, tuple(stretches), f"not applied: interruptions at {where} of every "
            f"{base_ns / 1e3:g} us leave no {window_ns / 1e3:g} us free"
        )  # fmt: skip
    centre = best_free[1] * bin_ns + free_ns // 2
    phase = (centre - window_ns // 2 + before_ns) % base_ns
    margin = (free_ns - window_ns) // 2
    return PhasePlan(
        phase, margin, tuple(stretches),
        f"applied: deadlines at {phase / 1e3:.0f} us of every {base_ns / 1e3:g} us of the "
        f"clock; the {before_ns / 1e3:g} us before and {after_ns / 1e3:g} us after each are "
        f"{margin / 1e3:.0f} us clear of the loop's CPU's periodic interruptions (at "
        f"{where}; probed {duration_ns / 1e6:g} ms)"
    )  # fmt: skip


def phase_start(earliest_ns: int, phase_ns: int | None, base_ns: int = BASE_NS) -> int:
    """The first time at or after ``earliest_ns`` whose phase modulo ``base_ns`` is
    ``phase_ns`` (``earliest_ns`` itself when there is no phase to keep)."""
    if phase_ns is None:
        return earliest_ns
    return earliest_ns + (phase_ns - earliest_ns) % base_ns
