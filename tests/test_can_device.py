"""CanInputDevice and StickSender end to end on python-can virtual buses."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from typing import Any

import pytest

from hardware.can_device import CanInputDevice, CanRoutedDevice
from hardware.device import NO_SAMPLE, ButtonEdge, DeviceError, InputDevice, StickSample
from hardware.profiles import load_profile
from hardware.scripted import Presses, Script, Sine
from hardware.sender import StickSender
from tests.conftest import wait_for


@pytest.fixture
def devices() -> Iterator[Callable[..., CanInputDevice]]:
    made: list[CanInputDevice] = []

    def make(*args: Any, **kwargs: Any) -> CanInputDevice:
        device = CanInputDevice(*args, **kwargs)
        made.append(device)
        return device

    yield make
    for device in made:
        device.stop()


@pytest.fixture
def senders() -> Iterator[Callable[..., StickSender]]:
    made: list[StickSender] = []

    def make(*args: Any, **kwargs: Any) -> StickSender:
        sender = StickSender(*args, **kwargs)
        made.append(sender)
        return sender

    yield make
    for sender in made:
        sender.stop()


def test_is_an_input_device_and_opens_its_own_bus(devices, buses, channel) -> None:
    device = devices("lab", "virtual", channel)
    assert isinstance(device, InputDevice)
    assert device.period_s == 0.01
    device.start()
    assert device.latest(time.monotonic_ns()) == NO_SAMPLE
    tx = buses(channel)
    profile = load_profile("lab")
    sender = StickSender(tx, profile, 0.01)
    sender.set(-4.2, True)
    sender.send_once()
    wait_for(lambda: device.latest(time.monotonic_ns()).seq == 1)
    sample = device.latest(time.monotonic_ns())
    assert (sample.angle_deg, sample.valid) == (-4.2, True)
    assert [e.pressed for e in wait_for(device.drain_edges)] == [True]
    bus = device.bus
    assert bus is not None
    device.stop()
    device.stop()  # twice is fine
    assert bus._is_shutdown  # the device opened it, so it shut it


def test_passed_in_bus_is_used_and_left_open(devices, buses, channel) -> None:
    rx_bus = buses(channel)
    with devices("j1939-bjm1", "virtual", channel, bus=rx_bus) as device:
        assert device.bus is rx_bus
    assert not rx_bus._is_shutdown


def test_unopenable_bus_fails_at_start_naming_it(devices) -> None:
    device = devices("lab", "no_such_interface", "can9", bitrate=500000)
    with pytest.raises(DeviceError, match=r"'no_such_interface'.*'can9'"):
        device.start()


def test_stale_is_invalid_with_the_raw_angle_never_extrapolated(devices, buses, channel) -> None:
    """The device reports validity raw; neutral or hold is the task's decision."""
    profile = load_profile("lab")
    for receive in ("thread", "poll"):
        ch = f"{channel}-{receive}"
        expected = 6.0
        device = devices(
            profile, "virtual", ch, device_period_s=0.01, stale_periods=5, receive=receive
        )
        device.start()
        sender = StickSender(buses(ch), profile, 0.01)
        sender.set(5.0, False)
        sender.send_once()
        sender.set(6.0, False)
        sender.send_once()
        wait_for(lambda d=device: d.latest(time.monotonic_ns()).seq == 2)
        fresh = device.receiver.sample
        assert device.latest(fresh.recv_ns + 50_000_000) == fresh  # 5 periods: still fresh
        late = device.latest(fresh.recv_ns + 50_000_001)
        assert (late.valid, late.angle_deg) == (False, expected)
        assert (late.seq, late.recv_ns, late.device_ts) == (
            fresh.seq,
            fresh.recv_ns,
            fresh.device_ts,
        )


def test_bjm1_sim_path_stick_and_button_through_can(devices, senders, buses, channel) -> None:
    """The simulated stick travels the same encode -> bus -> decode path as hardware."""
    profile = load_profile("j1939-bjm1")
    device = devices("j1939-bjm1", "virtual", channel, device_period_s=0.005)
    device.start()
    device.drain_stale()
    script = Script(Sine(10.0, 4.0), Presses((0.2,), duration_s=0.05))
    sent: dict[int, float] = {}

    def source(t: float) -> tuple[float, bool]:
        value = script.value(t)
        sent[round(t / 0.005)] = value[0]
        return value

    sender = senders(buses(channel), profile, 0.005, source=source)
    sender.start()
    seen = []
    edges = []
    last_seq = 0
    deadline = time.monotonic() + 5.0
    while len(edges) < 2 and time.monotonic() < deadline:
        sample = device.latest(time.monotonic_ns())
        if sample.seq != last_seq and sample.valid:
            seen.append(sample.angle_deg)
            last_seq = sample.seq
        edges.extend(device.drain_edges())
        time.sleep(0.001)
    sender.stop()
    assert [e.pressed for e in edges] == [True, False]
    assert len(seen) > 10
    # every decoded angle is a value the script produced, to the profile's resolution
    for angle in seen:
        assert min(abs(angle - a) for a in sent.values()) <= profile.stick_resolution_deg / 2
    assert max(seen) > 5.0 and min(seen) < -5.0  # the sine's sign survives the wire
    assert [f.kind for f in device.drain_faults() if f.kind != "recovered"] in ([], ["stale"])


def test_sender_keeps_press_and_release_set_between_two_deadlines(buses, channel) -> None:
    profile = load_profile("lab")
    tx, rx = buses(channel), buses(channel)
    sender = StickSender(tx, profile, 0.01)
    sender.set(1.0, True)
    sender.set(1.5, False)
    sender.send_once()
    frames = []
    while (msg := rx.recv(timeout=0.1)) is not None:
        frames.append(profile.decode(msg.arbitration_id, msg.data, msg.is_extended_id)[0])
    assert [getattr(f, "angle_deg", None) for f in frames] == [1.5, None, None]
    assert [getattr(f, "pressed", None) for f in frames[1:]] == [True, False]
    assert sender.frames_sent == 3


def test_sender_uses_nominal_deadline_times(senders, buses, channel) -> None:
    profile = load_profile("lab")
    times: list[float] = []

    def source(t: float) -> tuple[float, bool]:
        times.append(t)
        return 0.0, False

    rx = buses(channel)
    sender = senders(buses(channel), profile, 0.002, source=source)
    sender.start()
    wait_for(lambda: len(times) >= 20)
    sender.stop()
    ticks = [round(t / 0.002) for t in times]
    assert times == [k * 0.002 for k in ticks]  # exactly k * period, never the wall clock
    assert ticks[0] == 0 and ticks == sorted(set(ticks))
    assert rx.recv(timeout=1.0) is not None


def test_sender_counts_send_errors(buses, channel) -> None:
    bus = buses(channel)
    sender = StickSender(bus, load_profile("lab"), 0.01)
    bus.shutdown()
    sender.send_once()
    assert (sender.frames_sent, sender.send_errors) == (0, 2)
    assert "closed bus" in sender.last_error


class ScriptedInner(InputDevice):
    """A source device for CanRoutedDevice: ``observe`` moves it along a script."""

    period_s = 0.005

    def __init__(self) -> None:
        self.sample = NO_SAMPLE
        self.edges: list[ButtonEdge] = []
        self.pressed = False

    def observe(self, t: float, ft_deg: float, y_deg: float, now_ns: int) -> None:
        self.sample = StickSample(ft_deg - y_deg, True, t, now_ns, self.sample.seq + 1)
        if t >= 0.05 and not self.pressed:  # a press and a release within one observation
            self.pressed = True
            self.edges += [ButtonEdge(True, now_ns, t), ButtonEdge(False, now_ns, t)]

    def latest(self, now_ns: int) -> StickSample:
        return self.sample

    def drain_edges(self) -> list[ButtonEdge]:
        edges, self.edges = self.edges, []
        return edges


def test_routed_device_sends_inner_values_through_can() -> None:
    inner = ScriptedInner()
    routed = CanRoutedDevice(inner, "j1939-bjm1")
    assert routed.period_s == 0.005
    with routed:
        first = wait_for(lambda: (s := routed.latest(time.monotonic_ns())).seq and s)
        assert (first.angle_deg, first.valid) == (0.0, True)  # a stick at rest before observe
        edges: list[ButtonEdge] = []
        t = 0.0
        while len(edges) < 2 and t < 5.0:
            routed.observe(t, 2.0, -1.0, time.monotonic_ns())  # e = 3 deg
            edges += routed.drain_edges()
            time.sleep(0.002)
            t += 0.002
        sample = wait_for(lambda: (s := routed.latest(time.monotonic_ns())).angle_deg and s)
        assert sample.angle_deg == pytest.approx(3.0)
        assert [e.pressed for e in edges] == [True, False]
        assert routed.sender is not None and routed.sender.send_errors == 0
    assert routed.sender is None
