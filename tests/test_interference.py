"""Deadlines placed between the loop CPU's periodic interruptions (app.loop.interference).

Known answers on made-up gaps; the probe on an injected clock, never the wall.
"""

from __future__ import annotations

import numpy as np
import pytest

from app.loop.interference import choose_phase, phase_start, probe_gaps

MS = 1_000_000
PROBE = 200 * MS


def _host_like(tick_phase_ns: int, width_ns: int = 15_000) -> list[tuple[int, int]]:
    """An interruption at ``tick_phase_ns`` of every millisecond, and one at the turn of
    every fourth (the two the machine this was built on shows)."""
    gaps = []
    for k in range(PROBE // MS):
        gaps.append((k * MS + tick_phase_ns, k * MS + tick_phase_ns + width_ns))
        if k % 4 == 0:
            gaps.append((k * MS + 995_000, k * MS + 1_005_000))
    return gaps


def test_the_deadlines_go_in_the_middle_of_the_widest_quiet_stretch() -> None:
    plan = choose_phase(_host_like(285_000), PROBE, 10 * MS)
    # busy 10-us bins 28-30 and 99-0; the widest free stretch is 310-990 us (680 us):
    # its middle 650 us; the window 30 us before to 120 us after from 575 us: deadline 605
    assert plan.busy_ns == ((280_000, 310_000), (990_000, 1_010_000))
    assert plan.phase_ns == 605_000 and plan.margin_ns == 265_000
    assert plan.reason.startswith("applied: deadlines at 605 us of every 1000 us")
    assert "265 us clear" in plan.reason and "at 280-310 us, 990-1010 us" in plan.reason


@pytest.mark.parametrize("tick_phase_us", [0, 37, 285, 500, 777, 990])
def test_the_window_is_far_from_any_interruption_wherever_it_is(tick_phase_us: int) -> None:
    plan = choose_phase(_host_like(tick_phase_us * 1000), PROBE, 10 * MS)
    assert plan.phase_ns is not None
    lo, hi = plan.phase_ns - 30_000, plan.phase_ns + 120_000
    for a, b in plan.busy_ns:
        for shift in (-MS, 0, MS):  # circular distance
            gap_lo, gap_hi = a + shift, b + shift
            distance = max(gap_lo - hi, lo - gap_hi)
            assert distance >= plan.margin_ns >= 100_000
    # at 1 kHz every tick has the same phase too; at 60 Hz there is none to place
    assert choose_phase(_host_like(tick_phase_us * 1000), PROBE, MS).phase_ns == plan.phase_ns
    assert choose_phase(_host_like(tick_phase_us * 1000), PROBE, 16_666_666).phase_ns is None


def test_scattered_gaps_are_no_periodic_interruption() -> None:
    rng = np.random.default_rng(7)
    starts = np.sort(rng.integers(0, PROBE, 100))
    gaps = [
        (int(a), int(a) + int(w))
        for a, w in zip(starts, rng.integers(3_000, 20_000, 100), strict=True)
    ]
    plan = choose_phase(gaps, PROBE, 10 * MS)
    assert plan.phase_ns is None and plan.reason.startswith("not applied: no periodic")
    assert choose_phase([], PROBE, 10 * MS).phase_ns is None


def test_interruptions_everywhere_leave_nothing_to_place() -> None:
    gaps = [(k * 100_000, k * 100_000 + 60_000) for k in range(PROBE // 100_000)]
    plan = choose_phase(gaps, PROBE, 10 * MS)
    assert plan.phase_ns is None and "leave no 150 us free" in plan.reason


def test_the_probe_finds_the_interrupted_clock_readings() -> None:
    """A clock read every 200 ns, held 12 us at 285 us of every millisecond, and once for
    2 ms (a preemption, not a periodic interruption: left out)."""
    t = [10 * MS]

    def now() -> int:
        before = t[0]
        t[0] += 200
        if before // 1000 % 1000 == 285 and (t[0] - 200) % 1000 < 200:
            t[0] += 12_000
        if before == 15 * MS:
            t[0] += 2 * MS
        return before

    gaps = probe_gaps(now, 20 * MS)
    assert len(gaps) == 18  # 20 ms probed, 2 of them inside the preemption
    assert all(b - a == 12_200 and a % MS == 285_000 for a, b in gaps)
    plan = choose_phase(gaps, 20 * MS, 10 * MS)
    assert plan.busy_ns == ((280_000, 300_000),)


def test_the_grid_starts_at_the_first_moment_with_its_phase() -> None:
    assert phase_start(5 * MS + 700_000, 605_000) == 6 * MS + 605_000
    assert phase_start(5 * MS + 600_000, 605_000) == 5 * MS + 605_000
    assert phase_start(5 * MS + 605_000, 605_000) == 5 * MS + 605_000
    assert phase_start(5 * MS + 123, None) == 5 * MS + 123
