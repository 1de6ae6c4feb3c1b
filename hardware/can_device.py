"""The CAN side-stick and push button as an :class:`~hardware.device.InputDevice`.

Composition of three parts: a python-can bus (:func:`hardware.bus.open_bus`, or one passed
in), a profile (:func:`hardware.profiles.load_profile`) and a :class:`~hardware.receiver.Receiver`
thread. The loop-facing calls only read what the receiver published, so none blocks.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import replace
from typing import TYPE_CHECKING, Any, Literal, cast
from uuid import uuid4

import can

if TYPE_CHECKING:
    import can.typechecking

from hardware.bus import open_bus
from hardware.codec import Profile
from hardware.device import ButtonEdge, DeviceError, Fault, InputDevice, StickSample
from hardware.profiles import load_profile
from hardware.receiver import Receiver, ReceiverConfig
from hardware.sender import StickSender

__all__ = ["KERNEL_FILTER_INTERFACES", "CanInputDevice", "CanRoutedDevice"]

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
    stale_value : {"neutral", "hold"}
        Angle returned while stale or invalid: 0.0, or the last valid angle.
    bus : can.BusABC, optional
        An open bus to use instead of opening one; it is not shut down by :meth:`stop`.
    bus_filters : bool, optional
        Install the profile's acceptance filters on the bus; default: only for interfaces in
        :data:`KERNEL_FILTER_INTERFACES`.
    bus_options : dict, optional
        Further python-can options for :func:`~hardware.bus.open_bus`.
    clock : callable
        Monotonic ns clock, the loop's (``time.monotonic_ns``).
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
        stale_value: Literal["neutral", "hold"] = "neutral",
        bus_filters: bool | None = None,
        bus_options: dict[str, Any] | None = None,
        clock: Callable[[], int] = time.monotonic_ns,
    ) -> None:
        if isinstance(profile, Profile):
            self.profile = profile
        else:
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
        self.config = ReceiverConfig(
            period_s=device_period_s, stale_periods=stale_periods, stale_value=stale_value
        )
        self._bus = bus
        self._owns_bus = bus is None
        self._bus_filters = (
            interface in KERNEL_FILTER_INTERFACES if bus_filters is None else bus_filters
        )
        self._bus_options = dict(bus_options or {})
        self._clock = clock
        self._receiver: Receiver | None = None

    @property
    def bus(self) -> can.BusABC | None:
        """The bus in use (None before :meth:`start`)."""
        return self._bus

    @property
    def receiver(self) -> Receiver:
        if self._receiver is None:
            raise DeviceError(f"CAN device {self.interface}/{self.channel} is not started")
        return self._receiver

    def start(self) -> None:
        """Open the bus (unless one was passed in) and start the receiver.

        Raises
        ------
        DeviceError
            The bus cannot be opened; names interface and channel.
        """
        if self._receiver is not None:
            return
        if self._bus is None:
            self._bus = open_bus(
                self.interface,
                self.channel,
                self.bitrate,
                filters=self.profile.filters if self._bus_filters else None,
                **self._bus_options,
            )
        elif self._bus_filters:
            # the profile's filters are python-can's can_filters (the codec imports no can)
            self._bus.set_filters(cast("can.typechecking.CanFilters", self.profile.filters))
        self._receiver = Receiver(self._bus, self.profile, self.config, self._clock)
        self._receiver.start()

    def stop(self) -> None:
        """Stop the receiver and shut down a bus this device opened; safe twice."""
        if self._receiver is not None:
            self._receiver.stop()
            self._receiver = None
        if self._owns_bus and self._bus is not None:
            self._bus.shutdown()
            self._bus = None

    def drain_stale(self) -> None:
        """Forget edges and faults from before the run; still-present faults are re-reported."""
        self.receiver.drain_stale()

    def latest(self, now_ns: int) -> StickSample:
        """Newest sample; ``valid=False`` and neutral (or held) angle when stale."""
        receiver = self.receiver
        sample = receiver.sample
        if receiver.is_stale(sample, now_ns):
            angle = sample.angle_deg if self.config.stale_value == "hold" else 0.0
            if sample.valid or sample.angle_deg != angle:
                return replace(sample, angle_deg=angle, valid=False)
        return sample

    def drain_edges(self) -> list[ButtonEdge]:
        """Every press and release since the previous call, oldest first."""
        return self.receiver.drain_edges()

    def drain_faults(self) -> list[Fault]:
        """Every fault since the previous call; restarts a receiver thread that died."""
        receiver = self.receiver
        receiver.ensure_running()
        return receiver.drain_faults()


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
    **device_options
        Passed to :class:`CanInputDevice` (``stale_periods``, ``stale_value``, ...).
    """

    def __init__(
        self,
        inner: InputDevice,
        profile: str | Profile = "j1939-bjm1",
        interface: str = "virtual",
        channel: str | None = None,
        bitrate: int | None = None,
        device_period_s: float | None = None,
        **device_options: Any,
    ) -> None:
        self.inner = inner
        self.period_s = device_period_s if device_period_s is not None else inner.period_s
        self.device = CanInputDevice(
            profile,
            interface,
            channel if channel is not None else f"trackexp-sim-{uuid4()}",
            bitrate,
            device_period_s=self.period_s,
            **device_options,
        )
        self.profile = self.device.profile
        self._tx_bus: can.BusABC | None = None
        self._sender: StickSender | None = None

    @property
    def sender(self) -> StickSender | None:
        """The sending side (None before :meth:`start`)."""
        return self._sender

    def start(self) -> None:
        """Start ``inner``, the receiving device, then the sender."""
        if self._sender is not None:
            return
        self.inner.start()
        self.device.start()
        try:
            self._tx_bus = open_bus(self.device.interface, self.device.channel, self.device.bitrate)
        except DeviceError:
            self.device.stop()
            raise
        self._sender = StickSender(self._tx_bus, self.profile, self.period_s)
        self._sender.start()

    def stop(self) -> None:
        """Stop sender, receiver and ``inner``; safe twice."""
        if self._sender is not None:
            self._sender.stop()
            self._sender = None
        if self._tx_bus is not None:
            self._tx_bus.shutdown()
            self._tx_bus = None
        self.device.stop()
        self.inner.stop()

    def drain_stale(self) -> None:
        self.inner.drain_stale()
        self.device.drain_stale()

    def observe(self, t: float, ft_deg: float, y_deg: float, now_ns: int) -> None:
        """Step ``inner`` and hand its newest values to the sender (never blocks)."""
        self.inner.observe(t, ft_deg, y_deg, now_ns)
        sender = self._sender
        if sender is None:
            return
        sample = self.inner.latest(now_ns)
        angle = sample.angle_deg
        valid = sample.valid or sample.seq == 0  # no sample yet: a stick at rest
        for edge in self.inner.drain_edges():  # each edge queued: press+release both go
            sender.set(angle, edge.pressed, valid)
        sender.set(angle, sender.pressed, valid)

    def latest(self, now_ns: int) -> StickSample:
        return self.device.latest(now_ns)

    def drain_edges(self) -> list[ButtonEdge]:
        return self.device.drain_edges()

    def drain_faults(self) -> list[Fault]:
        return [*self.inner.drain_faults(), *self.device.drain_faults()]
