"""The quieter loop process: polled CAN input, the sender in a process of its own,
and one validity policy (devices report raw validity, the task decides)."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import can
import pytest

from app.dynamics.controlled_element import ControlledElement
from app.dynamics.forcing import ForcingFunction
from app.loop.ring import StateRing
from app.loop.scheduler import Tick
from app.loop.task import TaskSpec, TrackingTask
from hardware.can_device import CanInputDevice, CanRoutedDevice
from hardware.device import ButtonEdge, InputDevice, StickSample
from hardware.profiles import load_profile
from hardware.receiver import Receiver, ReceiverConfig
from tests.conftest import wait_for


def _send(bus: can.BusABC, frame: tuple[int, bool, bytes]) -> None:
    arbitration_id, is_extended, data = frame
    bus.send(can.Message(arbitration_id=arbitration_id, is_extended_id=is_extended, data=data))


def test_polled_receiver_needs_no_thread(buses, channel) -> None:
    profile = load_profile("j1939-bjm1")
    tx, rx_bus = buses(channel), buses(channel)
    now = [1_000_000_000]
    rx = Receiver(rx_bus, profile, ReceiverConfig(period_s=0.01, stale_periods=5), lambda: now[0])
    before = threading.active_count()
    assert rx.poll() == 0 and rx.sample.seq == 0
    for angle in (3.0, 4.5):
        _send(tx, profile.encode_stick(angle))
    _send(tx, profile.encode_button(True))
    _send(tx, profile.encode_button(False))
    # the virtual bus delivers on send; everything waiting is read in one poll
    assert rx.poll() == 4
    assert threading.active_count() == before and not rx.alive
    assert (rx.sample.seq, rx.sample.valid) == (2, True)
    assert rx.sample.angle_deg == pytest.approx(4.5, abs=0.05)
    assert rx.sample.recv_ns == now[0]
    assert [e.pressed for e in rx.drain_edges()] == [True, False]
    # silent for more than 5 periods: a stale fault from the poll itself
    now[0] += 50_000_001
    assert rx.poll() == 0
    assert [f.kind for f in rx.drain_faults()] == ["stale"]
    assert rx.is_stale(rx.sample, now[0])


def test_polled_device_reads_in_latest(buses, channel) -> None:
    profile = load_profile("lab")
    tx = buses(channel)
    # stale only after 5 s: the sample is read at once, however loaded the machine
    dev = CanInputDevice(profile, "virtual", channel, device_period_s=1.0, receive="poll")
    dev.start()
    try:
        before = threading.active_count()
        _send(tx, profile.encode_stick(-2.0))
        s = dev.latest(time.monotonic_ns())
        assert s.seq == 1 and s.valid and s.angle_deg == pytest.approx(-2.0, abs=0.05)
        assert threading.active_count() == before
    finally:
        dev.stop()


class _Source(InputDevice):
    """A stick that moves with the display's time and presses once."""

    period_s = 0.01

    def __init__(self) -> None:
        self._s = StickSample(0.0, True, 0.0, 0, 0)
        self._edges: list[ButtonEdge] = []

    def latest(self, now_ns: int) -> StickSample:
        return self._s

    def drain_edges(self) -> list[ButtonEdge]:
        edges, self._edges = self._edges, []
        return edges

    def observe(self, t: float, ft_deg: float, y_deg: float, now_ns: int) -> None:
        self._s = StickSample(ft_deg, True, t, now_ns, self._s.seq + 1)
        if t == 1.0:
            self._edges.append(ButtonEdge(True, now_ns, t))

    def run_report(self) -> dict[str, float | str]:
        return {"sim_rows": float(self._s.seq), "sim_last_t": self._s.device_ts}


@pytest.mark.slow
def test_sender_in_its_own_process_reaches_the_polled_receiver() -> None:
    dev = CanRoutedDevice(_Source(), "lab", device_period_s=0.01, sender="process", receive="poll")
    dev.start()
    try:
        assert dev.device.interface == "udp_multicast"
        dev.observe(1.0, 7.25, 0.0, time.monotonic_ns())
        # a sender held up by a loaded machine gives stale samples for a while: wait for a fresh one
        sample = wait_for(
            lambda: (s := dev.latest(time.monotonic_ns())).angle_deg > 7 and s.valid and s,
            timeout_s=60.0,  # includes the sender process's start-up (python-can, cantools)
        )
        assert sample.valid and sample.angle_deg == pytest.approx(7.25, abs=0.05)
        # a polled receiver reads the bus only in latest(), as the loop calls it every tick;
        # the button frame may still be on its way when the stick frame was read
        edges = wait_for(
            lambda: (dev.latest(time.monotonic_ns()), dev.drain_edges())[1], timeout_s=20.0
        )
        assert [e.pressed for e in edges] == [True]
        # only the loop's own thread in this process: the sender lives elsewhere
        assert not any(t.name.startswith("can-") for t in threading.enumerate())
    finally:
        dev.stop()


@pytest.mark.slow
@pytest.mark.parametrize("sender", ["thread", "process"])
def test_the_run_report_comes_from_the_source_after_every_row(sender: str) -> None:
    # with the sender in a process of its own the source lives there: its account of the
    # run (a simulated participant's detection, sim_*) is fetched from it, once it has been
    # stepped through every row the loop handed over
    dev = CanRoutedDevice(_Source(), "lab", device_period_s=0.01, sender=sender, receive="poll")
    dev.start()
    try:
        n = 500
        for k in range(n):
            dev.observe(0.01 * (k + 1), 1.0, 0.0, time.monotonic_ns())
        assert dev.run_report() == {"sim_rows": float(n), "sim_last_t": pytest.approx(0.01 * n)}
    finally:
        dev.stop()
    assert _Source().run_report()["sim_rows"] == 0.0


def _sent_on_the_network() -> int:
    """Packets sent so far on every interface but the loopback one (Linux counters)."""
    total = 0
    for stats in Path("/sys/class/net").glob("*/statistics/tx_packets"):
        if stats.parent.parent.name != "lo":
            total += int(stats.read_text())
    return total


@pytest.mark.slow
def test_the_simulated_sticks_frames_stay_on_this_machine() -> None:
    # the sender process and the receiver meet on UDP multicast; with python-can's hop
    # limit of 1 every frame also went out on the lab's network, and on a virtual machine
    # each one cost the host an exit that took the vCPUs for milliseconds (docs/realtime.md)
    dev = CanRoutedDevice(_Source(), "lab", device_period_s=0.01, sender="process", receive="poll")
    assert dev.device.interface == "udp_multicast"
    assert dev.device._bus_options["hop_limit"] == 0
    dev.start()
    try:
        dev.observe(1.0, 5.5, 0.0, time.monotonic_ns())
        wait_for(lambda: dev.latest(time.monotonic_ns()).angle_deg > 5, timeout_s=60.0)
        seq0, sent0 = dev.latest(time.monotonic_ns()).seq, _sent_on_the_network()
        time.sleep(1.0)
        frames = dev.latest(time.monotonic_ns()).seq - seq0
        sent = _sent_on_the_network() - sent0
    finally:
        dev.stop()
    assert frames >= 20  # the sender ran (a stick and a button frame every 10 ms)
    # about 200 frames were sent in that second; the counters also count whatever else this
    # machine sent meanwhile, which is far less
    assert sent < 50, (sent, frames)


class _Invalid(InputDevice):
    """Valid 4 deg, then invalid samples that carry a raw angle of 9 deg."""

    period_s = 0.01

    def __init__(self) -> None:
        self.k = 0

    def latest(self, now_ns: int) -> StickSample:
        self.k += 1
        return StickSample(4.0 if self.k == 1 else 9.0, self.k == 1, 0.0, now_ns, self.k)

    def drain_edges(self) -> list[ButtonEdge]:
        return []


@pytest.mark.parametrize(("policy", "expected"), [("neutral", 0.0), ("hold", 4.0)])
def test_the_task_alone_decides_what_an_invalid_stick_means(policy: str, expected: float) -> None:
    spec = TaskSpec(100, 0.0, 1.0, invalid_input=policy)
    forcing = ForcingFunction(n=(1,), amp_deg=(0.0,), phase_rad=(0.0,))
    ring = StateRing.local(16)
    task = TrackingTask(
        spec, forcing, ControlledElement((1.0, 1.0), (1.0, 1.0), 0.0, 0.0), _Invalid(), ring
    )
    for k in range(3):
        task.tick(Tick(k, k * 10_000_000, k * 10_000_000, False))
        task.finish_tick(k, 0)
    assert list(ring.cols["u"][:3]) == [4.0, expected, expected]
    assert list(ring.cols["input/valid"][:3]) == [1, 0, 0]
