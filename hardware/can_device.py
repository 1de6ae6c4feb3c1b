"""The CAN side-stick and push button as an :class:`~hardware.device.InputDevice`.

Composition of three parts: a python-can bus (:func:`hardware.bus.open_bus`, or one passed
in), a profile (:func:`hardware.profiles.load_profile`) and a :class:`~hardware.receiver.Receiver`
(a thread, or polled from :meth:`CanInputDevice.latest`). The loop-facing calls never block.
The device reports validity raw (stale or invalid: ``valid=False`` with the last angle
received); what the loop uses in its place is the task's decision.
"""

from __future__ import annotations

import random
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, Literal, Protocol, cast
from uuid import uuid4

import can

if TYPE_CHECKING:
    import can.typechecking

from hardware.bus import open_bus
from hardware.codec import Profile
from hardware.device import ButtonEdge, DeviceError, Fault, InputDevice, StickSample
from hardware.profiles import load_profile
from hardware.receive_process import ProfileSpec, ReceiverProcess
from hardware.receiver import Receiver, ReceiverConfig
from hardware.send_process import SenderProcess, hand_over
from hardware.sender import StickSender

__all__ = [
    "KERNEL_FILTER_INTERFACES",
    "RECEIVE_DESIGNS",
    "SEND_DESIGNS",
    "CanInputDevice",
    "CanRoutedDevice",
]

#: interfaces whose acceptance filters run in the kernel / hardware and still let error
#: frames through; elsewhere python-can filters in Python and would drop error frames too,
#: so the profile does the filtering there.
KERNEL_FILTER_INTERFACES = frozenset({"socketcan"})


class CanInputDevice(InputDevice):
    """Side-stick and button over CAN.

    Parameters
    ----------
    profile : str or Profile
        ``"j1939-bjm1"``, ``"lab"``, a YAML mapping path, or a loaded profile.
    interface, channel : str
        python-can interface and channel (``socketcan``/``can0``, ``virtual``/any name, ...).
    bitrate : int, optional
        Bit rate in bit/s, passed to python-can unchanged; None leaves it to the interface.
    stick_sa, button_sa : int
        J1939 source addresses of stick and button (``j1939-bjm1`` only).
    max_deflection_deg : float
        Full deflection of the stick.
    device_period_s : float
        Nominal period of the stick's frames; staleness is judged in these periods.
    stale_periods : float
        The stick is stale (``valid=False``, a ``stale`` fault) when silent for more periods.
    receive : {"thread", "poll", "process"}
        ``"thread"``: a receive thread; ``"poll"``: no thread, :meth:`latest` reads what
        is waiting on the bus without blocking (the loop process then has one thread);
        ``"process"``: the receiver runs in a process of its own and the loop-facing calls
        read shared memory (:mod:`hardware.receive_process`; needs a profile by name or
        file and no ``bus``).
    bus : can.BusABC, optional
        An open bus to use instead of opening one; it is not shut down by :meth:`stop`.
    bus_filters : bool, optional
        Install the profile's acceptance filters on the bus; default: only for interfaces in
        :data:`KERNEL_FILTER_INTERFACES`.
    bus_options : dict, optional
        Further python-can options for :func:`~hardware.bus.open_bus`.
    clock : callable
        Monotonic ns clock, the loop's (``time.monotonic_ns``).
    freeze_s : float
        A receive process that has not run for longer is a ``receiver_frozen`` fault.
    """

    def __init__(
        self,
        profile: str | Profile,
        interface: str,
        channel: str,
        bitrate: int | None = None,
        stick_sa: int = 0x33,
        button_sa: int = 0x34,
        max_deflection_deg: float = 15.0,
        device_period_s: float = 0.01,
        stale_periods: float = 5,
        bus: can.BusABC | None = None,
        receive: Literal["thread", "poll", "process"] = "thread",
        bus_filters: bool | None = None,
        bus_options: dict[str, Any] | None = None,
        clock: Callable[[], int] = time.monotonic_ns,
        freeze_s: float = 0.5,
    ) -> None:
        self._profile_spec: ProfileSpec | None = None
        self.freeze_s = freeze_s
        if isinstance(profile, Profile):
            self.profile = profile
        else:
            self._profile_spec = ProfileSpec(
                str(profile), stick_sa, button_sa, float(max_deflection_deg)
            )
            self.profile = load_profile(
                profile,
                stick_sa=stick_sa,
                button_sa=button_sa,
                max_deflection_deg=max_deflection_deg,
            )
        self.interface = interface
        self.channel = channel
        self.bitrate = bitrate
        self.period_s = device_period_s
        if receive not in RECEIVE_DESIGNS:
            raise DeviceError(
                f"receive {receive!r}: expected one of {', '.join(map(repr, RECEIVE_DESIGNS))}"
            )
        if receive == "process" and interface == "virtual":
            raise DeviceError(
                "receive 'process' needs a bus that crosses processes; python-can's "
                "'virtual' bus lives inside one (use socketcan, udp_multicast, ...)"
            )
        if receive == "process" and (bus is not None or self._profile_spec is None):
            raise DeviceError(
                "receive 'process' opens its own bus from a profile name or file: "
                "pass neither an open bus nor a loaded profile"
            )
        self.receive = receive
        self.config = ReceiverConfig(period_s=device_period_s, stale_periods=stale_periods)
        self._bus = bus
        self._owns_bus = bus is None
        self._bus_filters = (
            interface in KERNEL_FILTER_INTERFACES if bus_filters is None else bus_filters
        )
        self._bus_options = dict(bus_options or {})
        self._clock = clock
        self._design: _ReceiveDesign | None = None

    @property
    def bus(self) -> can.BusABC | None:
        """The bus in use in this process (None before :meth:`start`, and with ``process``)."""
        return self._bus

    @property
    def receiver(self) -> Receiver:
        """The in-process receiver (the ``thread`` and ``poll`` designs)."""
        design = self._design
        if not isinstance(design, _InProcessReceive):
            raise DeviceError(f"CAN device {self.interface}/{self.channel} is not started")
        return design.receiver

    @property
    def torn_reads(self) -> int:
        """Reads of the receive process's sample that found no consistent copy."""
        design = self._design
        return design.process.torn_reads if isinstance(design, _ProcessReceive) else 0

    def start(self) -> None:
        """Open the bus (unless one was passed in) and start the receiver.

        Raises
        ------
        DeviceError
            The bus cannot be opened; names interface and channel.
        """
        if self._design is not None:
            return
        design = RECEIVE_DESIGNS[self.receive](self)
        design.start()
        self._design = design

    def stop(self) -> None:
        """Stop the receiver and shut down a bus this device opened; safe twice."""
        if self._design is not None:
            self._design.stop()
            self._design = None

    def _started(self) -> _ReceiveDesign:
        if self._design is None:
            raise DeviceError(f"CAN device {self.interface}/{self.channel} is not started")
        return self._design

    def drain_stale(self) -> None:
        """Forget edges and faults from before the run; still-present faults are re-reported."""
        self._started().drain_stale()

    def latest(self, now_ns: int) -> StickSample:
        """Newest sample; ``valid=False`` (angle untouched) when stale."""
        sample = self._started().sample(now_ns)
        if sample.valid and self.config.is_stale(sample, now_ns):
            s = sample
            return StickSample(s.angle_deg, False, s.device_ts, s.recv_ns, s.seq)
        return sample

    def warm(self) -> None:
        """See :meth:`InputDevice.warm` (only the process design has something to warm)."""
        self._started().warm()

    def rehearse(self) -> None:
        """See :meth:`InputDevice.rehearse` (the process design re-reads its shared sample)."""
        design = self._design
        if design is not None:
            design.rehearse()

    def drain_edges(self) -> list[ButtonEdge]:
        """Every press and release since the previous call, oldest first."""
        return self._started().drain_edges()

    def drain_faults(self) -> list[Fault]:
        """Every fault since the previous call (a receiver thread that died is restarted)."""
        return self._started().drain_faults()


class _ReceiveDesign(Protocol):
    """How a :class:`CanInputDevice` receives: one of :data:`RECEIVE_DESIGNS`."""

    def start(self) -> None: ...
    def stop(self) -> None: ...
    def drain_stale(self) -> None: ...
    def sample(self, now_ns: int) -> StickSample: ...
    def warm(self) -> None: ...
    def rehearse(self) -> None: ...
    def drain_edges(self) -> list[ButtonEdge]: ...
    def drain_faults(self) -> list[Fault]: ...


class _InProcessReceive:
    """A :class:`~hardware.receiver.Receiver` in this process, on a bus opened here (or the
    device's own): served by a thread (``thread``), or polled by the loop-facing calls
    (``poll``: no thread; the decode is part of the tick)."""

    threaded = True

    def __init__(self, dev: CanInputDevice) -> None:
        self.dev = dev
        self._receiver: Receiver | None = None

    @property
    def receiver(self) -> Receiver:
        assert self._receiver is not None
        return self._receiver

    def start(self) -> None:
        dev = self.dev
        if dev._bus is None:
            dev._bus = open_bus(
                dev.interface,
                dev.channel,
                dev.bitrate,
                filters=dev.profile.filters if dev._bus_filters else None,
                **dev._bus_options,
            )
        elif dev._bus_filters:
            # the profile's filters are python-can's can_filters (the codec imports no can)
            dev._bus.set_filters(cast("can.typechecking.CanFilters", dev.profile.filters))
        self._receiver = Receiver(dev._bus, dev.profile, dev.config, dev._clock)
        if self.threaded:
            self._receiver.start()
        else:
            self._receiver.poll()

    def stop(self) -> None:
        if self._receiver is not None:
            self._receiver.stop()
            self._receiver = None
        dev = self.dev
        if dev._owns_bus and dev._bus is not None:
            dev._bus.shutdown()
            dev._bus = None

    def drain_stale(self) -> None:
        if not self.threaded:
            while self.receiver.poll():  # what queued up before the run is read, then forgotten
                pass
        self.receiver.drain_stale()

    def sample(self, now_ns: int) -> StickSample:
        if not self.threaded:
            self.receiver.poll(now_ns)
        return self.receiver.sample

    def warm(self) -> None:
        pass  # a device that reads the bus in sample() must not read it here

    def rehearse(self) -> None:
        pass  # likewise

    def drain_edges(self) -> list[ButtonEdge]:
        return self.receiver.drain_edges()

    def drain_faults(self) -> list[Fault]:
        if self.threaded:
            self.receiver.ensure_running()
        return self.receiver.drain_faults()


class _PollReceive(_InProcessReceive):
    threaded = False


class _ProcessReceive:
    """The receiver in a process of its own (:mod:`hardware.receive_process`); the
    loop-facing calls read shared memory."""

    def __init__(self, dev: CanInputDevice) -> None:
        assert dev._profile_spec is not None
        self.process = ReceiverProcess(
            dev.interface,
            dev.channel,
            dev.bitrate,
            dev._profile_spec,
            dev.config,
            filters=dev._bus_filters,
            bus_options=dev._bus_options,
            freeze_s=dev.freeze_s,
        )

    def start(self) -> None:
        self.process.start()

    def stop(self) -> None:
        self.process.stop()

    def drain_stale(self) -> None:
        self.process.drain_stale()

    def sample(self, now_ns: int) -> StickSample:
        return self.process.sample()

    def warm(self) -> None:
        self.process.warm()

    def rehearse(self) -> None:
        self.process.peek()

    def drain_edges(self) -> list[ButtonEdge]:
        return self.process.drain_edges()

    def drain_faults(self) -> list[Fault]:
        return self.process.drain_faults()


#: the receive designs by name: the one place a name becomes a design (``thread`` and
#: ``poll`` remain as the bench's baselines and for python-can's in-process virtual bus)
RECEIVE_DESIGNS: dict[str, Callable[[CanInputDevice], _ReceiveDesign]] = {
    "thread": _InProcessReceive,
    "poll": _PollReceive,
    "process": _ProcessReceive,
}


class CanRoutedDevice(InputDevice):
    """Any input device (e.g. the simulated pilot's stick) routed through CAN.

    What ``inner`` produces is encoded with the profile and sent at the device's rate by a
    :class:`~hardware.sender.StickSender` onto a bus (``virtual`` by default, a fresh
    channel), and read back by a :class:`CanInputDevice`; so the loop sees the simulated
    stick through the same decode, resolution, staleness and edge path as the hardware.
    Until ``inner`` has a sample the sender sends the stick at rest (0 deg, released), as a
    real stick does.

    Parameters
    ----------
    inner : InputDevice
        The source; its :meth:`observe`, :meth:`latest` and :meth:`drain_edges` are called
        from :meth:`observe`.
    profile : str or Profile
        Wire format (see :class:`CanInputDevice`).
    interface, channel : str
        Bus for the round trip; the channel defaults to a unique ``virtual`` channel.
    device_period_s : float, optional
        Send period; ``inner.period_s`` if None.
    sender : {"thread", "process"}
        ``"thread"``: the sender is a thread of this process. ``"process"``: it is a
        process of its own, as a real stick is a device of its own, so it takes no GIL
        time from the loop; the round trip then needs a bus that crosses processes
        (``udp_multicast`` on a random local port unless ``interface`` says otherwise).
        ``inner`` then moves to the sender process too (it must pickle) and is stepped
        there, before every frame, through each row the display showed (handed over in
        shared memory), so its work is no part of the loop's tick either.
    **device_options
        Passed to :class:`CanInputDevice` (``stale_periods``, ``receive``, ...).
    """

    def __init__(
        self,
        inner: InputDevice,
        profile: str | Profile = "j1939-bjm1",
        interface: str = "virtual",
        channel: str | None = None,
        bitrate: int | None = None,
        device_period_s: float | None = None,
        sender: Literal["thread", "process"] = "thread",
        **device_options: Any,
    ) -> None:
        if sender not in SEND_DESIGNS:
            raise DeviceError(
                f"sender {sender!r}: expected one of {', '.join(map(repr, SEND_DESIGNS))}"
            )
        #: the bus was switched to UDP multicast so that it crosses processes
        self._implicit_udp = False
        self.inner = inner
        self.period_s = device_period_s if device_period_s is not None else inner.period_s
        self.sender_kind = sender
        crosses = sender == "process" or device_options.get("receive") == "process"
        if crosses and interface == "virtual":
            # python-can's virtual bus lives inside one process; UDP multicast crosses them
            interface, channel = "udp_multicast", _UDP_GROUP
            self._implicit_udp = True
            options = dict(device_options.pop("bus_options", None) or {})
            options.setdefault("port", random.randint(20_000, 60_000))
            options.setdefault("receive_own_messages", False)
            # hop limit 0: the frames are looped back on this machine and never sent out on
            # the network (python-can's default of 1 puts every frame on the lab's LAN; on a
            # virtual machine each send is also an exit to the host that can cost the vCPU
            # milliseconds: docs/realtime.md, "The simulated stick's frames")
            options.setdefault("hop_limit", 0)
            device_options["bus_options"] = options
        self.device = CanInputDevice(
            profile,
            interface,
            channel if channel is not None else f"trackexp-sim-{uuid4()}",
            bitrate,
            device_period_s=self.period_s,
            **device_options,
        )
        self.profile = self.device.profile
        self._design: _SendDesign | None = None

    @property
    def sender(self) -> StickSender | None:
        """The sending side in this process (``thread`` design; None before :meth:`start`)."""
        design = self._design
        return design.sender if isinstance(design, _ThreadSend) else None

    def start(self) -> None:
        """Start the receiving device, then the sender and ``inner`` (there or here).

        With the sender in a process of its own, that process and the receiving device
        come up side by side (each imports python-can and cantools: about a second).
        """
        if self._design is not None:
            return
        design = SEND_DESIGNS[self.sender_kind](self)
        try:
            design.start()
        except DeviceError as exc:
            if not self._implicit_udp or "cannot open CAN bus" not in str(exc):
                raise
            # a machine without a network (or a sandbox without one) cannot open it
            raise DeviceError(
                f"{exc} (a sender or receiver in a process of its own talks over UDP "
                "multicast, which needs a network interface; with both in threads, "
                "sim_sender: thread and can_receive: thread, the simulated stick needs none)"
            ) from exc
        self._design = design

    def stop(self) -> None:
        """Stop sender, receiver and ``inner``; safe twice."""
        if self._design is not None:
            self._design.stop()
            self._design = None
        self.device.stop()

    def drain_stale(self) -> None:
        self.inner.drain_stale()
        self.device.drain_stale()

    def observe(self, t: float, ft_deg: float, y_deg: float, now_ns: int) -> None:
        """Step ``inner`` and hand its newest values to the sender (never blocks).

        With the sender in a process of its own, ``inner`` lives there too: this only
        writes what the display showed into shared memory, and the sender process steps
        ``inner`` through every row before each frame it sends.
        """
        if self._design is not None:
            self._design.observe(t, ft_deg, y_deg, now_ns)

    def latest(self, now_ns: int) -> StickSample:
        return self.device.latest(now_ns)

    @property
    def torn_reads(self) -> int:
        return self.device.torn_reads

    def rehearse(self) -> None:
        self.device.rehearse()
        if self._design is not None:
            self._design.rehearse()

    def warm(self) -> None:
        self.device.warm()
        if self._design is not None:
            self._design.warm()

    def drain_edges(self) -> list[ButtonEdge]:
        return self.device.drain_edges()

    def drain_faults(self) -> list[Fault]:
        own = self._design.take_faults() if self._design is not None else []
        return [*self.inner.drain_faults(), *own, *self.device.drain_faults()]

    def run_report(self) -> dict[str, float | str]:
        # ``inner`` may live in the sender process: its design fetches the report
        return self._design.report() if self._design is not None else self.inner.run_report()


class _SendDesign(Protocol):
    """How a :class:`CanRoutedDevice` sends: one of :data:`SEND_DESIGNS`."""

    def start(self) -> None: ...
    def stop(self) -> None: ...
    def observe(self, t: float, ft_deg: float, y_deg: float, now_ns: int) -> None: ...
    def warm(self) -> None: ...
    def rehearse(self) -> None: ...
    def take_faults(self) -> list[Fault]: ...
    def report(self) -> dict[str, float | str]: ...


class _ThreadSend:
    """``inner`` stepped in the loop's tick, a :class:`~hardware.sender.StickSender` thread
    of this process sending its values."""

    def __init__(self, routed: CanRoutedDevice) -> None:
        self.routed = routed
        self.sender: StickSender | None = None
        self._bus: can.BusABC | None = None

    def start(self) -> None:
        r = self.routed
        dev = r.device
        dev.start()
        r.inner.start()
        try:
            self._bus = open_bus(dev.interface, dev.channel, dev.bitrate)
        except DeviceError:
            dev.stop()
            raise
        self.sender = StickSender(self._bus, r.profile, r.period_s)
        self.sender.start()

    def stop(self) -> None:
        if self.sender is not None:
            self.sender.stop()
            self.sender = None
            self.routed.inner.stop()
        if self._bus is not None:
            self._bus.shutdown()
            self._bus = None

    def observe(self, t: float, ft_deg: float, y_deg: float, now_ns: int) -> None:
        inner = self.routed.inner
        inner.observe(t, ft_deg, y_deg, now_ns)
        if self.sender is not None:
            hand_over(inner, self.sender, now_ns)

    def warm(self) -> None:
        pass

    def rehearse(self) -> None:
        pass  # ``inner`` is stepped in the tick: nothing to read ahead of it

    def take_faults(self) -> list[Fault]:
        return []

    def report(self) -> dict[str, float | str]:
        return self.routed.inner.run_report()


class _ProcessSend:
    """``inner`` and its sender in a process of their own (:mod:`hardware.send_process`);
    the tick only writes what the display showed into shared memory."""

    def __init__(self, routed: CanRoutedDevice) -> None:
        dev = routed.device
        if dev._profile_spec is None:
            raise DeviceError(
                "sender 'process' loads its profile by name or file: "
                "pass a profile name, not a loaded profile"
            )
        self.routed = routed
        self.process = SenderProcess(
            dev.interface, dev.channel, dev.bitrate, dev._bus_options,
            dev._profile_spec, routed.period_s, routed.inner, dev.freeze_s,
        )  # fmt: skip
        self._warms = 0

    def start(self) -> None:
        proc, dev = self.process, self.routed.device
        proc.launch()
        try:
            dev.start()
            proc.wait_ready()
        except DeviceError:
            proc.stop()
            dev.stop()
            raise

    def stop(self) -> None:
        self.process.stop()  # stops ``inner`` there

    def observe(self, t: float, ft_deg: float, y_deg: float, now_ns: int) -> None:
        self.process.rows.push(t, ft_deg, y_deg, now_ns)

    def warm(self) -> None:
        proc = self.process
        _ = proc.rows.count[0]  # touched for the caches (see InputDevice.warm)
        self._warms += 1
        if self._warms % 32 == 0:  # a system call: now and then, and never in the tick
            proc.check()

    def rehearse(self) -> None:
        self.process.rows.peek()

    def take_faults(self) -> list[Fault]:
        return self.process.take_faults()

    def report(self) -> dict[str, float | str]:
        return self.process.report()


#: the send designs by name: the one place a name becomes a design (``thread`` remains as
#: the bench's baseline and for python-can's in-process virtual bus)
SEND_DESIGNS: dict[str, Callable[[CanRoutedDevice], _SendDesign]] = {
    "thread": _ThreadSend,
    "process": _ProcessSend,
}


#: the multicast group of the simulated stick's cross-process bus (python-can's default)
_UDP_GROUP = "239.74.163.2"
