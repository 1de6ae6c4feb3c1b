"""The quieter loop: the tick split around its deadline, the CAN receiver
in a process of its own, the simulated stick in the sender's process, and the loop's own CPU.
"""

from __future__ import annotations

import math
import os
import random
import re
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import can
import numpy as np
import pytest

from app.config import LabConfig, load_config
from app.dynamics.controlled_element import ControlledElement
from app.dynamics.forcing import ForcingFunction
from app.loop.clock import MonotonicClock, VirtualClock, wait_design
from app.loop.ring import StateRing
from app.loop.rt_settings import CpuPlan, apply_realtime, cpu_plan, keep_off
from app.loop.scheduler import Scheduler, Tick
from app.loop.task import TaskSpec, TrackingTask
from app.record.layout import TICK_DATASETS
from hardware.can_device import CanInputDevice
from hardware.device import DeviceError, InputDevice, StickSample
from hardware.profiles import load_profile
from tests.conftest import ROOT, wait_for
from tests.test_simstick import MULTICAST_GROUP, _multicast_unavailable


# ------------------------------------------------------------------ the tick, split in two
@pytest.mark.parametrize("gain_on", ["input", "output"])
def test_coefficients_then_advance_is_step_to_the_last_bit(gain_on: str) -> None:
    a = ControlledElement((15.0, 0.0), (2.0, 6.0), 0.5, 5.0, gain_on)
    b = ControlledElement((15.0, 0.0), (2.0, 6.0), 0.5, 5.0, gain_on)
    rng = np.random.default_rng(3)
    dt = 0.01
    for k in range(1500):  # through the whole sigmoid
        t = k * dt
        u = float(rng.normal(0.0, 3.0))
        ya = a.step(u, t, dt)
        yb = b.advance(b.coefficients(t, dt), u)
        assert ya == yb and (a.x1, a.x2, a.y) == (b.x1, b.x2, b.y)


class _Replay(InputDevice):
    """A stick whose samples depend on the wake time only, so two tasks see the same input."""

    period_s = 0.01

    def latest(self, now_ns: int) -> StickSample:
        return StickSample(5.0 * math.sin(now_ns * 1e-9), True, 0.0, now_ns, now_ns // 10_000_000)

    def drain_edges(self) -> list:
        return []


def _task() -> tuple[TrackingTask, StateRing]:
    ring = StateRing.local(4096)
    forcing = ForcingFunction(n=(3, 7), amp_deg=(1.0, 0.5), phase_rad=(0.1, 0.2))
    ce = ControlledElement((15.0, 0.0), (2.0, 6.0), 0.5, 2.0)
    return TrackingTask(TaskSpec(100, 1.0, 4.0), forcing, ce, _Replay(), ring), ring


def test_a_prepared_tick_writes_the_same_row_as_an_unprepared_one() -> None:
    plain, ring_a = _task()
    prepared, ring_b = _task()
    for k in range(plain.spec.n_ticks):
        deadline = k * 10_000_000
        tick = Tick(k, deadline, deadline + 1234, False)
        plain.tick(tick)
        plain.finish_tick(k, 7)
        prepared.prepare(k, deadline)  # what the clock does before the deadline
        prepared.tick(tick)
        prepared.finish_tick(k, 7)
    n = plain.spec.n_ticks
    for name in TICK_DATASETS:
        np.testing.assert_array_equal(ring_a.cols[name][:n], ring_b.cols[name][:n], err_msg=name)
    assert ring_a.cols["timing/deadline_ns"][n - 1] == (n - 1) * 10_000_000


def test_rehearsing_a_tick_changes_nothing_it_writes() -> None:
    plain, ring_a = _task()
    rehearsed, ring_b = _task()
    rehearsed.rehearse()  # nothing prepared yet: nothing to rehearse
    for k in range(plain.spec.n_ticks):
        deadline = k * 10_000_000
        tick = Tick(k, deadline, deadline + 1234, False)
        for task in (plain, rehearsed):
            task.prepare(k, deadline)
        for _ in range(3):  # what the clock's spin does until just before the deadline
            rehearsed.rehearse()
        for task in (plain, rehearsed):
            task.tick(tick)
            task.finish_tick(k, 7)
        assert (plain.ce.x1, plain.ce.x2) == (rehearsed.ce.x1, rehearsed.ce.x2)
    n = plain.spec.n_ticks
    for name in TICK_DATASETS:
        np.testing.assert_array_equal(ring_a.cols[name][:n], ring_b.cols[name][:n], err_msg=name)


@pytest.mark.parametrize("gain_on", ["input", "output"])
def test_the_ce_peek_is_the_y_that_advance_returns(gain_on: str) -> None:
    ce = ControlledElement((15.0, 0.0), (2.0, 6.0), 0.5, 5.0, gain_on)
    rng = np.random.default_rng(5)
    for k in range(1500):
        c = ce.coefficients(k * 0.01, 0.01)
        u = float(rng.normal(0.0, 3.0))
        state = (ce.x1, ce.x2, ce.y)
        peeked = ce.peek(c, u)
        assert (ce.x1, ce.x2, ce.y) == state  # peeking moved nothing
        assert ce.advance(c, u) == peeked == ce.y


class _Time:
    """Injected time for the clock: every reading costs ``step`` ns (a spin), a sleep
    overshoots by ``overshoot`` ns, and ``preempt`` = (at, ns) makes the first reading at
    or after ``at`` jump ``ns`` ahead (another process took the CPU)."""

    def __init__(self, start: int = 0, step: int = 1_000, overshoot: int = 0) -> None:
        self.t = start
        self.step = step
        self.overshoot = overshoot
        self.preempt: tuple[int, int] | None = None
        self.sleeps: list[tuple[int, int]] = []  # (from, to)

    def now(self) -> int:
        self.t += self.step
        if self.preempt is not None and self.t >= self.preempt[0]:
            self.t += self.preempt[1]
            self.preempt = None
        return self.t

    def sleep(self, s: float) -> None:
        before = self.t
        self.t += round(s * 1e9) + self.overshoot
        self.sleeps.append((before, self.t))


def _clock(tm: _Time, margin_us: int, lead_us: int) -> MonotonicClock:
    return MonotonicClock(margin_us * 1000, lead_us * 1000, tm.now, tm.sleep)


def test_the_clock_prepares_before_the_deadline_then_spins_to_it() -> None:
    tm = _Time()
    clock = _clock(tm, 300, 500)  # the FIFO design: sleep, prepare, sleep, spin 300 us
    seen: list[int] = []
    deadline = 10_000_000
    wake = clock.sleep_until(deadline, lambda: seen.append(tm.t))
    assert len(seen) == 1 and deadline - 500_000 <= seen[0] < deadline - 250_000
    assert deadline <= wake <= deadline + tm.step
    # slept to the prepare point, then to 300 us before the deadline, then spun
    assert [to for _from, to in tm.sleeps] == [deadline - 500_000, deadline - 300_000]


def test_the_spin_rehearses_until_just_before_the_deadline_and_never_past_it() -> None:
    tm = _Time(step=1_000)
    clock = MonotonicClock(500_000, 500_000, tm.now, tm.sleep, rehearse_stop_ns=20_000)
    seen: list[int] = []
    rehearsed: list[int] = []
    deadline = 10_000_000
    wake = clock.sleep_until(deadline, lambda: seen.append(tm.t), lambda: rehearsed.append(tm.t))
    assert len(seen) == 1 and seen[0] <= rehearsed[0]
    # rehearsed at every reading of the spin after preparing, up to the stop point, then a
    # plain spin: the wake-up is a plain spin's (within one reading of the deadline)
    assert deadline - 500_000 <= rehearsed[0] and max(rehearsed) < deadline - 20_000
    assert len(rehearsed) >= (500_000 - 20_000) // tm.step - 2
    assert deadline <= wake <= deadline + tm.step
    # no stop point (the default): no rehearsal
    plain = MonotonicClock(500_000, 500_000, tm.now, tm.sleep)
    calls: list[int] = []
    plain.sleep_until(2 * deadline, lambda: None, lambda: calls.append(0))
    assert calls == []
    # nothing prepared (preempted past the prepare point): nothing rehearsed
    late = MonotonicClock(500_000, 500_000, tm.now, tm.sleep, rehearse_stop_ns=20_000)
    tm.preempt = (tm.t + 1, 3 * deadline - tm.t - 200_000)  # lands 200 us before the deadline
    late.sleep_until(3 * deadline, lambda: calls.append(1), lambda: calls.append(2))
    assert calls == []


def test_the_clock_spins_through_the_prepare_point_when_its_margin_covers_it() -> None:
    tm = _Time()
    clock = _clock(tm, 1500, 500)
    seen: list[int] = []
    wake = clock.sleep_until(10_000_000, lambda: seen.append(tm.t))
    assert [to for _from, to in tm.sleeps] == [8_500_000]  # one sleep, the rest spun
    assert 9_500_000 <= seen[0] <= 9_500_000 + tm.step and 10_000_000 <= wake


def test_the_clock_reads_the_time_again_after_a_preempted_spin() -> None:
    # preempted for 4.5 ms while spinning to the prepare point: past it by the time the
    # spin ends, so preparing would make the tick late; the tick does it itself
    tm = _Time()
    tm.preempt = (9_400_000, 4_500_000)
    clock = _clock(tm, 1500, 500)
    seen: list[int] = []
    wake = clock.sleep_until(10_000_000, lambda: seen.append(tm.t))
    assert seen == [] and wake >= 13_900_000


def test_the_clock_skips_preparing_after_a_sleep_that_overshot() -> None:
    tm = _Time(overshoot=400_000)  # woke 100 us before the deadline
    clock = _clock(tm, 300, 500)
    seen: list[int] = []
    wake = clock.sleep_until(10_000_000, lambda: seen.append(tm.t))
    assert seen == [] and 10_000_000 <= wake <= 10_000_000 + tm.step
    # already late: neither sleep nor prepare, the time is returned as it is
    late = tm.t + 1
    assert clock.sleep_until(late - 50_000, lambda: seen.append(0)) >= late
    assert seen == [] and len(tm.sleeps) == 1


def test_the_fifo_margin_grows_with_late_wake_ups_and_shrinks_again() -> None:
    # an idle virtual CPU: every sleep wakes 1 ms late
    tm = _Time(overshoot=1_000_000)
    fixed = _clock(tm, 500, 500)
    assert fixed.sleep_until(10_000_000) >= 10_500_000  # late by the overshoot, every time
    adaptive = MonotonicClock(500_000, 500_000, tm.now, tm.sleep, adapt_max_ns=2_000_000)
    late = []
    for k in range(1, 6):
        deadline = 10_000_000 * (k + 1)
        seen: list[int] = []
        wake = adaptive.sleep_until(deadline, lambda seen=seen: seen.append(tm.t))
        late.append(wake - deadline)
    assert late[0] > 400_000 and all(x <= tm.step for x in late[1:])  # learnt after one
    assert 1_000_000 <= adaptive.oversleep_ns <= 1_000_000 + tm.step  # (one reading late)
    # the machine gets busy (sleeps wake on time): the extra margin decays
    tm.overshoot = 0
    for k in range(200):
        adaptive.sleep_until(100_000_000 + 10_000_000 * k)
    assert adaptive.oversleep_ns < 5_000


def test_a_long_sleep_ends_in_a_nap_and_a_short_one_does_not() -> None:
    # without SCHED_FIFO the wake-up at the deadline follows a short sleep (loop.nap_us)
    tm = _Time()
    clock = MonotonicClock(50_000, 50_000, tm.now, tm.sleep, nap_ns=2_000_000)
    wake = clock.sleep_until(10_000_000)
    assert [to for _from, to in tm.sleeps] == [7_950_000, 9_950_000]
    assert 10_000_000 <= wake <= 10_000_000 + tm.step
    # a wait shorter than the nap (1 kHz) is one sleep
    clock.sleep_until(11_000_000)
    assert [to for _from, to in tm.sleeps[2:]] == [10_950_000]
    # the first sleep overshot into the nap: the second sleeps only what is left
    tm2 = _Time(overshoot=1_500_000)
    late = MonotonicClock(50_000, 0, tm2.now, tm2.sleep, nap_ns=2_000_000)
    late.sleep_until(10_000_000)
    (_a, b), (c, d) = tm2.sleeps
    assert b == 7_950_000 + 1_500_000 and abs((d - c) - (500_000 + 1_500_000)) <= tm2.step
    w = wait_design(
        fifo=False, own_cpu=False, rate_hz=100, spin_margin_us=50, fifo_spin_us=300,
        prepare_lead_us=50, spin_whole_period="never", nap_us=2000,
    )  # fmt: skip
    assert w.clock().nap_ns == 2_000_000 and w.description.startswith(
        "sleep (in two, the second 2000 us), then spin"
    )
    fifo = wait_design(
        fifo=True, own_cpu=True, rate_hz=100, spin_margin_us=50, fifo_spin_us=300,
        prepare_lead_us=500, spin_whole_period="never", nap_us=2000,
    )  # fmt: skip
    assert fifo.clock().nap_ns == 0  # a SCHED_FIFO sleep wakes at once: nothing to gain


def test_the_clock_never_prepares_in_fast_mode() -> None:
    seen: list[int] = []
    VirtualClock().sleep_until(10**9, lambda: seen.append(0))
    assert seen == []


@pytest.mark.timing
def test_the_real_clock_never_wakes_before_a_deadline() -> None:
    # real time: only what load cannot break (a wake-up may be late, never early)
    clock = MonotonicClock(300_000, 500_000)
    prepared: list[int] = []
    for k in range(20):
        deadline = time.monotonic_ns() + 2_000_000 + k * 1000
        wake = clock.sleep_until(deadline, lambda: prepared.append(time.monotonic_ns()))
        assert wake >= deadline and time.monotonic_ns() >= deadline
        assert all(p < wake for p in prepared)
    assert len(prepared) <= 20


@pytest.mark.parametrize(
    ("fifo", "own_cpu", "whole", "margin_ns", "words"),
    [
        (True, True, "auto", 500_000, "SCHED_FIFO: sleep, then spin the last 500 us"),
        (False, True, "auto", 20_000_000, "spin through the whole period on a CPU of its own"),
        (False, False, "auto", 800_000, "sleep, then spin the last 800 us"),
        (False, False, "always", 20_000_000, "spin through the whole period"),
        (False, True, "never", 800_000, "sleep, then spin the last 800 us"),
    ],
)
def test_the_wait_design_follows_the_scheduling_the_loop_got(
    fifo: bool, own_cpu: bool, whole: str, margin_ns: int, words: str
) -> None:
    w = wait_design(
        fifo=fifo,
        own_cpu=own_cpu,
        rate_hz=100,
        spin_margin_us=800,
        fifo_spin_us=300,
        prepare_lead_us=500,
        spin_whole_period=whole,  # type: ignore[arg-type]
    )
    assert (w.spin_margin_ns, w.prepare_lead_ns) == (margin_ns, 500_000)
    assert w.description.startswith(words) and "500 us before it" in w.description
    assert w.clock().spin_margin_ns == margin_ns


def test_without_fifo_the_loop_is_busy_in_at_most_a_tenth_of_its_period() -> None:
    kw = {"fifo": False, "own_cpu": False, "spin_margin_us": 1000, "fifo_spin_us": 300}
    w = wait_design(rate_hz=1000, prepare_lead_us=500, spin_whole_period="never", **kw)  # type: ignore[arg-type]
    assert (w.spin_margin_ns, w.prepare_lead_ns) == (100_000, 100_000)
    w = wait_design(rate_hz=100, prepare_lead_us=500, spin_whole_period="never", **kw)  # type: ignore[arg-type]
    assert (w.spin_margin_ns, w.prepare_lead_ns) == (1_000_000, 500_000)
    # under FIFO the spin covers the prepare point: no sleep between preparing and the tick
    kw["fifo"] = True
    w = wait_design(rate_hz=1000, prepare_lead_us=500, spin_whole_period="never", **kw)  # type: ignore[arg-type]
    assert (w.spin_margin_ns, w.prepare_lead_ns) == (500_000, 500_000)
    assert w.adapt_max_ns == 0 and "after late wake-ups" not in w.description
    # at 100 Hz it may grow to fifo_spin_max_us, within a quarter of the period
    w = wait_design(
        rate_hz=100, prepare_lead_us=500, spin_whole_period="never", fifo_spin_max_us=2500, **kw
    )  # type: ignore[arg-type]
    assert (w.spin_margin_ns, w.adapt_max_ns) == (500_000, 2_000_000)
    assert "(up to 2500 us after late wake-ups)" in w.description
    assert w.clock().adapt_max_ns == 2_000_000
    # the rehearsal is said, and reaches the clock, only when asked for
    assert w.rehearse_stop_ns == 0 and "rehearsed" not in w.description
    for fifo in (True, False):
        kw["fifo"] = fifo
        w = wait_design(
            rate_hz=100, prepare_lead_us=500, spin_whole_period="never", spin_rehearsal=True, **kw
        )  # type: ignore[arg-type]
        assert w.clock().rehearse_stop_ns == 20_000
        assert "rehearsed to 20 us before the deadline" in w.description


def test_the_scheduler_hands_each_tick_and_its_deadline_to_prepare() -> None:
    class Recording(VirtualClock):
        def sleep_until(self, deadline_ns: int, prepare=None) -> int:  # type: ignore[no-untyped-def]
            assert prepare is not None
            prepare()
            return super().sleep_until(deadline_ns)

    calls: list[tuple[int, int]] = []
    sched = Scheduler(Recording(), 1000)
    ticks = list(sched.ticks(4, 5_000, lambda k, d: calls.append((k, d))))
    assert calls == [(0, 5_000), (1, 1_005_000), (2, 2_005_000), (3, 3_005_000)]
    assert [t.deadline_ns for t in ticks] == [d for _k, d in calls]


# ------------------------------------------------------------ the receiver's own process
@pytest.fixture
def udp() -> tuple[str, int]:
    reason = _multicast_unavailable()
    if reason:
        print(f"skipped: {reason}")
        pytest.skip(reason)
    return MULTICAST_GROUP, random.randint(20_000, 60_000)


def _send(bus: can.BusABC, frame) -> None:  # type: ignore[no-untyped-def]
    bus.send(
        can.Message(
            arbitration_id=frame.arbitration_id, is_extended_id=frame.is_extended, data=frame.data
        )
    )


@pytest.mark.slow
def test_receive_process_hands_samples_edges_and_faults_over(udp: tuple[str, int]) -> None:
    group, port = udp
    profile = load_profile("lab")
    dev = CanInputDevice(
        "lab",
        "udp_multicast",
        group,
        device_period_s=0.01,
        stale_periods=5,
        receive="process",
        bus_options={"port": port},
    )
    tx = can.Bus(
        interface="udp_multicast", channel=group, port=port, receive_own_messages=False, hop_limit=0
    )
    dev.start()
    try:
        threads = threading.active_count()
        t0 = time.monotonic_ns()
        _send(tx, profile.encode_stick(-3.5))
        s = wait_for(lambda: (x := dev.latest(time.monotonic_ns())).seq and x, timeout_s=20.0)
        assert s.valid and s.angle_deg == pytest.approx(-3.5, abs=0.05)
        # stamped by the receive process on the one monotonic clock of the machine
        assert t0 <= s.recv_ns <= time.monotonic_ns()
        _send(tx, profile.encode_button(True))
        _send(tx, profile.encode_button(False))
        edges: list = []
        wait_for(lambda: edges.extend(dev.drain_edges()) or len(edges) == 2, timeout_s=20.0)
        assert [e.pressed for e in edges] == [True, False]
        assert t0 <= edges[0].recv_ns <= edges[1].recv_ns
        # silence: stale by age in this process, and a stale fault from the receiver
        faults: list = []
        wait_for(
            lambda: faults.extend(dev.drain_faults()) or "stale" in [f.kind for f in faults],
            timeout_s=20.0,
        )
        stale = dev.latest(time.monotonic_ns())
        assert not stale.valid and stale.angle_deg == pytest.approx(-3.5, abs=0.05)
        # before a run: what came before is forgotten, what still holds is said again
        _send(tx, profile.encode_button(True))
        time.sleep(1.0)  # long enough for a receive process held up by a loaded machine
        dev.drain_stale()
        assert dev.drain_edges() == []
        again: list = []
        wait_for(lambda: again.extend(dev.drain_faults()) or again, timeout_s=20.0)
        assert [f.kind for f in again] == ["stale"] and "at run start" in again[0].detail
        assert threading.active_count() == threads  # nothing of it runs in this process
    finally:
        tx.shutdown()
        dev.stop()


def test_receive_process_names_a_bus_that_will_not_open() -> None:
    dev = CanInputDevice("lab", "socketcan", "trackexp-no-such-can", receive="process")
    with pytest.raises(DeviceError, match=r"cannot open CAN bus: interface 'socketcan', channel"):
        dev.start()
    dev.stop()


@pytest.mark.parametrize(
    ("kwargs", "words"),
    [
        ({"interface": "virtual", "channel": "x"}, "crosses processes"),
        ({"interface": "udp_multicast", "channel": MULTICAST_GROUP, "bus": object()}, "open bus"),
    ],
)
def test_receive_process_refuses_what_it_cannot_do(kwargs: dict, words: str) -> None:
    with pytest.raises(DeviceError, match=words):
        CanInputDevice("lab", receive="process", **kwargs)


@pytest.mark.slow
def test_receive_process_ends_when_its_owner_is_killed(udp: tuple[str, int]) -> None:
    group, port = udp
    code = textwrap.dedent(
        f"""
        import multiprocessing as mp, sys, time
        from hardware.can_device import CanInputDevice
        if __name__ == "__main__":
            dev = CanInputDevice("lab", "udp_multicast", {group!r}, receive="process",
                                 bus_options={{"port": {port}}})
            dev.start()
            print(*[c.pid for c in mp.active_children()], flush=True)
            time.sleep(60)
        """
    )
    owner = subprocess.Popen(
        [sys.executable, "-c", code], cwd=ROOT, stdout=subprocess.PIPE, text=True
    )
    try:
        assert owner.stdout is not None
        (child,) = (int(p) for p in owner.stdout.readline().split())
        os.kill(child, 0)  # alive while its owner is
        owner.kill()
        owner.wait(10)

        def gone() -> bool:
            try:
                os.kill(child, 0)
            except ProcessLookupError:
                return True
            return Path(f"/proc/{child}/status").read_text().find("State:\tZ") >= 0

        wait_for(gone, timeout_s=20.0)
    finally:
        if owner.poll() is None:
            owner.kill()


# ------------------------------------------------------------------------ the loop's CPU
def _lab(**values: object) -> LabConfig:
    return load_config(LabConfig, None, {f"realtime.{k}": v for k, v in values.items()})


def test_the_loop_takes_the_last_cpu_and_the_rest_keep_off_it() -> None:
    allowed = os.sched_getaffinity(0)
    may = lambda: (True, "root")  # noqa: E731 - SCHED_FIFO allowed, whoever runs the test
    plan = cpu_plan(_lab().realtime, may)
    if len(allowed) < 2:
        assert plan is None  # one CPU: nothing to share out
        return
    assert plan == CpuPlan(frozenset({max(allowed)}), frozenset(allowed - {max(allowed)}))
    assert "loop on CPU" in plan.describe()
    assert cpu_plan(_lab(isolate_loop_cpu=False).realtime, may) is None
    first = min(allowed)
    named = cpu_plan(_lab(cpu_affinity=[first]).realtime, may)
    assert named == CpuPlan(frozenset({first}), frozenset(allowed - {first}))
    # a loop without SCHED_FIFO has no CPU to keep free: everything shares every CPU
    assert cpu_plan(_lab(sched_fifo=False).realtime, may) is None
    assert cpu_plan(_lab().realtime, lambda: (False, "not root")) is None


def test_a_loop_refused_sched_fifo_takes_back_every_cpu() -> None:
    allowed = os.sched_getaffinity(0)
    if len(allowed) < 2:
        pytest.skip("one CPU")
    plan = CpuPlan(frozenset({max(allowed)}), frozenset(allowed - {max(allowed)}))
    # as the loop process starts: with the CPUs of the rest of trackexp, then no SCHED_FIFO
    # (sched_fifo: false stands for the kernel's refusal; nothing else that changes this
    # process is asked for)
    cfg = _lab(
        sched_fifo=False, own_autogroup=False, slice_us=0, timerslack_ns=0, main_nice=0
    ).realtime
    os.sched_setaffinity(0, plan.others)
    try:
        st = apply_realtime(cfg, plan)
        assert os.sched_getaffinity(0) == allowed and not st.own_cpu
        assert st.report["cpu_affinity"].startswith("not applied: without SCHED_FIFO")
    finally:
        os.sched_setaffinity(0, allowed)


def test_keep_off_moves_every_thread_and_puts_them_back() -> None:
    allowed = os.sched_getaffinity(0)
    if len(allowed) < 2:
        pytest.skip("one CPU")
    stop = threading.Event()
    helper = threading.Thread(target=stop.wait)
    helper.start()
    try:
        others = frozenset({min(allowed)})
        restore = keep_off(others)
        tid = helper.native_id
        assert tid is not None
        assert os.sched_getaffinity(0) == others and os.sched_getaffinity(tid) == others
        restore()
        assert os.sched_getaffinity(0) == allowed and os.sched_getaffinity(tid) == allowed
    finally:
        stop.set()
        helper.join()


@pytest.mark.slow
def test_a_receive_process_that_dies_is_a_fault(udp: tuple[str, int]) -> None:
    import multiprocessing as mp

    group, port = udp
    dev = CanInputDevice(
        "lab", "udp_multicast", group, receive="process", bus_options={"port": port}
    )
    dev.start()
    try:
        (child,) = mp.active_children()
        os.kill(child.pid or 0, 9)
        faults: list = []

        def died() -> bool:
            dev.warm()  # where the loop checks, before each deadline
            faults.extend(dev.drain_faults())
            return "receiver_died" in [f.kind for f in faults]

        wait_for(died, timeout_s=20.0)
        (fault,) = [f for f in faults if f.kind == "receiver_died"]
        assert f"CAN udp_multicast/{group}" in fault.detail and "signal SIGKILL" in fault.detail
    finally:
        dev.stop()


def test_the_lab_stick_on_a_virtual_bus_is_received_in_this_process() -> None:
    """python-can's virtual bus lives in one process: a receive process would hear nothing."""
    from app.config import ExperimentConfig
    from app.stick.can import can_device

    exp = load_config(ExperimentConfig)
    kw = {"G": 0.0, "realization": 1, "display": "compensatory", "rate_hz": 100, "seed": 1}
    virtual = can_device(exp, load_config(LabConfig), **kw)
    assert isinstance(virtual, CanInputDevice) and virtual.receive == "thread"
    udp = load_config(
        LabConfig,
        None,
        {"stick.can.interface": "udp_multicast", "stick.can.channel": MULTICAST_GROUP},
    )
    crossing = can_device(exp, udp, **kw)
    assert isinstance(crossing, CanInputDevice) and crossing.receive == "process"


# ------------------------------------------------------------------ real-time priority
_REPORT = """
import json
from app.config import LabConfig, load_config
from app.loop.rt_settings import apply_realtime, fifo_permission
lab = load_config(LabConfig, None, {SETTINGS})
rt = apply_realtime(lab.realtime)
print(json.dumps({"report": rt.report, "permission": fifo_permission()}))
"""


def _report_of(settings: dict[str, object], user: list[str] | None = None) -> dict:
    import json

    code = _REPORT.replace("{SETTINGS}", repr(settings))
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    p = subprocess.run(
        [*(user or []), sys.executable, "-c", code],
        cwd="/",
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert p.returncode == 0, p.stderr
    return json.loads(p.stdout.splitlines()[-1])


def test_sched_fifo_auto_takes_fifo_exactly_when_the_user_may() -> None:
    from app.loop.rt_settings import NO_RT_NOTICE

    assert LabConfig().realtime.sched_fifo == "auto"
    out = _report_of({})  # a process of its own: this one keeps its scheduling
    r, (allowed, why) = out["report"], out["permission"]
    if allowed and r["policy"] == "SCHED_FIFO":
        assert r["priority"] == "50" and f"allowed ({why})" in r["reason"]
        assert "notice" not in r and r["sched_fifo"].startswith("applied")
    else:  # not permitted, or refused by the kernel (a container, a cgroup)
        assert r["policy"] == "SCHED_OTHER" and r["notice"] == NO_RT_NOTICE
        assert r["sched_fifo"].startswith("not applied") and "sched_fifo: auto" in r["reason"]


def test_sched_fifo_false_is_never_asked_for_and_says_so() -> None:
    from app.loop.rt_settings import NO_RT_NOTICE, apply_realtime

    # no session of its own: that would move the test process itself (setsid) out of the
    # terminal's session and its children into one CPU share
    lab = load_config(
        LabConfig, None, {"realtime.sched_fifo": False, "realtime.own_autogroup": False}
    )
    assert lab.realtime.sched_fifo is False
    assert load_config(LabConfig, None, {"realtime.sched_fifo": True}).realtime.sched_fifo is True
    before, session = os.sched_getscheduler(0), os.getsid(0)
    r = apply_realtime(lab.realtime).report
    assert os.sched_getscheduler(0) == before and os.getsid(0) == session
    assert (r["policy"], r["sched_fifo"], r["notice"]) == ("SCHED_OTHER", "off", NO_RT_NOTICE)


def test_without_privileges_auto_runs_at_normal_priority() -> None:
    import shutil

    from app.loop.rt_settings import NO_RT_NOTICE

    setpriv = shutil.which("setpriv")
    if os.geteuid() != 0 or setpriv is None:
        pytest.skip("needs root and setpriv to run a child as an unprivileged user")
    nobody = [setpriv, "--reuid=65534", "--regid=65534", "--clear-groups", "--inh-caps=-all"]
    out = _report_of({"realtime.sched_fifo": "auto"}, nobody)
    r = out["report"]
    assert out["permission"][0] is False
    assert r["policy"] == "SCHED_OTHER" and r["notice"] == NO_RT_NOTICE
    assert "needs root, CAP_SYS_NICE or RLIMIT_RTPRIO > 0" in r["sched_fifo"]


def test_the_main_threads_get_the_nice_they_may_and_it_is_put_back() -> None:
    from app.loop.rt_settings import main_priority

    tid = threading.get_native_id()
    before = os.getpriority(os.PRIO_PROCESS, tid)
    inside: list[int] = []
    with main_priority(-3) as report:
        t = threading.Thread(target=lambda: inside.append(os.getpriority(os.PRIO_PROCESS, 0)))
        t.start()
        t.join()
        now = os.getpriority(os.PRIO_PROCESS, tid)
    if report["main_nice"].startswith("applied"):
        assert now == min(before, -3) and inside == [now]  # a new thread inherits it
    else:
        assert report["main_nice"].startswith("not applied") and now == before
    assert os.getpriority(os.PRIO_PROCESS, tid) == before
    with main_priority(0) as off:
        assert off == {"main_nice": "off"}


def test_the_display_thread_asks_for_a_short_slice_and_gives_it_back() -> None:
    from app.loop.rt_settings import main_priority

    with main_priority(0, slice_us=100) as report:
        pass
    # 'asked' on a kernel with sched_setattr; what was refused is said, never raised
    assert report["main_slice"].startswith(("asked for 100 us", "not applied"))
    with main_priority(0) as off:
        assert "main_slice" not in off


@pytest.mark.slow
@pytest.mark.parametrize("fifo", ["false", "auto"])
def test_a_real_time_run_records_the_scheduling_it_got_and_says_it_plainly(
    tmp_path: Path, fifo: str
) -> None:
    import h5py

    from app.loop.rt_settings import NO_RT_NOTICE, fifo_permission
    from tests.conftest import cli, run_args

    short = ["--set", "experiment.measurement_s=1", "--set", "experiment.M_s=0.5"]
    short += ["--set", "experiment.steady_state_s=0.5", "--set", f"lab.realtime.sched_fifo={fifo}"]
    p = cli(*run_args(tmp_path, extra=short), timeout=300)
    (path,) = tmp_path.glob("*.h5")
    with h5py.File(path) as f:
        attrs = {k: str(v) for k, v in f.attrs.items() if k.startswith("rt_")}
        deadlines = f["timing/deadline_ns"][:]
        sim = {k: v for k, v in f.attrs.items() if k.startswith("sim_")}
    assert "Traceback" not in p.stderr
    # the simulated participant's own account, from the sender process via the loop's
    # LoopDone: a 1 s DYN1 run is over before it has learnt its spread, so nothing noticed
    assert sim["sim_detection"] == "perceived" and sim["sim_detect_cues"] == ""
    assert math.isnan(sim["sim_detected_s"]) and 0.05 < sim["sim_reaction_time_s"] < 5.0
    if fifo == "auto" and attrs["rt_policy"] == "SCHED_FIFO":
        assert fifo_permission()[0] and NO_RT_NOTICE not in p.stderr and "rt_notice" not in attrs
        assert attrs["rt_wait_design"].startswith("SCHED_FIFO: sleep, then spin")
        # the grid starts where the probe said, or the record says why it did not
        phase = attrs["rt_deadline_phase"]
        placed = re.match(r"applied: deadlines at (\d+) us of every 1000 us", phase)
        if placed:
            assert set((deadlines % 1_000_000).tolist()) == {int(placed[1]) * 1000}
        else:  # nothing periodic found (a machine of its own), or nowhere quiet enough
            assert phase.startswith("not applied: "), phase
    else:
        assert attrs["rt_deadline_phase"] == "not applied: without SCHED_FIFO"
    if fifo != "auto" or attrs["rt_policy"] != "SCHED_FIFO":
        # said once on the terminal, and in the record
        assert p.stderr.count(NO_RT_NOTICE) == 1 and attrs["rt_notice"] == NO_RT_NOTICE
        assert attrs["rt_policy"] == "SCHED_OTHER" and attrs["rt_priority"] == "0"
        assert attrs["rt_wait_design"].startswith(
            "sleep (in two, the second 2000 us), then spin the last 50 us"
        )
        assert attrs["rt_timerslack_ns"].startswith("applied: 1 ns")
        assert attrs["rt_autogroup"].startswith("applied: a session of its own")
    assert attrs["rt_reason"].startswith(f"sched_fifo: {fifo}")
    assert {"rt_main_nice", "rt_slice", "rt_cpu_affinity", "rt_timerslack_ns"} <= attrs.keys()


def test_the_simulated_participant_sees_a_tick_after_its_row_is_published() -> None:
    """The hand-over of what the display showed is no part of the tick's work: the runner
    gives it to the device after the row is out, and the device sees every tick's values."""
    from app.loop.runner import run_ticks

    class Watching(_Replay):
        def __init__(self, ring: StateRing) -> None:
            self.ring = ring
            self.seen: list[tuple[float, float, float, int, int]] = []

        def observe(self, t: float, ft_deg: float, y_deg: float, now_ns: int) -> None:
            self.seen.append((t, ft_deg, y_deg, now_ns, self.ring.count))

    ring = StateRing.local(4096)
    forcing = ForcingFunction(n=(3, 7), amp_deg=(1.0, 0.5), phase_rad=(0.1, 0.2))
    ce = ControlledElement((15.0, 0.0), (2.0, 6.0), 0.5, 2.0)
    dev = Watching(ring)
    task = TrackingTask(TaskSpec(100, 0.5, 1.0), forcing, ce, dev, ring)
    clock = VirtualClock(0)
    n = run_ticks(task, Scheduler(clock, 100), 0, clock.now_ns)
    assert n == task.spec.n_ticks == len(dev.seen) == 150
    cols = ring.cols
    for k, (t, ft, y, now_ns, published) in enumerate(dev.seen):
        assert published == k + 1  # row k was out before the device saw tick k
        assert (t, ft, y) == (cols["t"][k], cols["ft"][k], cols["y"][k])
        assert now_ns == cols["timing/wake_ns"][k] == k * 10_000_000
