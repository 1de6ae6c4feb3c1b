"""The input seam: what the control loop reads from a stick, whatever the stick is.

Modelled on python-can's ``BusABC``: one small abstract class and immutable
samples. The lazy registry of backends lives in ``app.stick.registry``.

The loop calls, once per tick and never blocking:

* :meth:`InputDevice.latest` -> the newest :class:`StickSample`,
* :meth:`InputDevice.drain_edges` -> every :class:`ButtonEdge` since the last call,
* :meth:`InputDevice.drain_faults` -> every :class:`Fault` since the last call.

A simulated participant also needs to see the screen; devices that simulate one
override :meth:`InputDevice.observe`, real devices ignore it.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

__all__ = [
    "ButtonEdge",
    "DeviceError",
    "Fault",
    "InputDevice",
    "StickSample",
]


class DeviceError(RuntimeError):
    """A device could not be opened or configured; the message names it."""


@dataclass(frozen=True, slots=True)
class StickSample:
    """The newest stick reading.

    Attributes
    ----------
    angle_deg : float
        Roll-axis deflection in degrees, positive to the right.
    valid : bool
        False for error / not-available values or a stale device.
    device_ts : float
        Timestamp given by the device or bus (s, the bus's own clock; NaN if none).
    recv_ns : int
        ``time.monotonic_ns()`` when the sample was received (0: nothing received yet).
    seq : int
        Sequence number, incremented for every received sample (0: nothing yet).
    """

    angle_deg: float
    valid: bool
    device_ts: float
    recv_ns: int
    seq: int


NO_SAMPLE = StickSample(angle_deg=0.0, valid=False, device_ts=float("nan"), recv_ns=0, seq=0)


@dataclass(frozen=True, slots=True)
class ButtonEdge:
    """One press (``pressed=True``) or release of the detection button."""

    pressed: bool
    recv_ns: int
    device_ts: float = float("nan")


@dataclass(frozen=True, slots=True)
class Fault:
    """Something wrong with an input: ``kind`` is a short stable word, ``detail`` free text.

    Kinds used so far: ``stale``, ``error_value``, ``not_available``, ``error_frame``,
    ``bus_off``, ``receiver_died``, ``recovered``.
    """

    kind: str
    detail: str
    recv_ns: int


class InputDevice(ABC):
    """A stick plus detection button, read by the loop without blocking."""

    #: nominal sample period of the device in seconds (used for staleness)
    period_s: float = 0.01

    def start(self) -> None:  # noqa: B027 - optional hook
        """Open the device; called once before the run. May raise :class:`DeviceError`."""

    def stop(self) -> None:  # noqa: B027 - optional hook
        """Release the device; must be safe to call twice."""

    def drain_stale(self) -> None:  # noqa: B027 - optional hook
        """Forget samples, edges and faults received before the run starts."""

    @abstractmethod
    def latest(self, now_ns: int) -> StickSample:
        """Return the newest sample; never blocks."""

    @abstractmethod
    def drain_edges(self) -> list[ButtonEdge]:
        """Return every button edge received since the previous call, oldest first."""

    def drain_faults(self) -> list[Fault]:
        """Return every fault detected since the previous call, oldest first."""
        return []

    def observe(self, t: float, ft_deg: float, y_deg: float, now_ns: int) -> None:  # noqa: B027
        """What the screen shows at measurement time ``t`` (simulated participants only)."""

    def run_report(self) -> dict[str, float | str]:
        """What the device has to say about the run, for the record's attributes.

        Called once after the last tick. A simulated participant says when and from which
        cues it noticed the change (``sim_*``); a real device has nothing to add.
        """
        return {}

    def warm(self) -> None:  # noqa: B027 - optional hook
        """Touch what the next :meth:`latest` will read, without taking any input.

        Called just before a tick's deadline, so that the read after the deadline finds
        its code and data in the caches. It must not consume or stamp input: a device
        that reads the bus in :meth:`latest` does nothing here.
        """

    def rehearse(self) -> None:  # noqa: B027 - optional hook
        """Read what the next :meth:`latest` (and the tick's other calls) will read.

        The loop calls this over and over while it spins for a deadline, so that the reads
        after the deadline run on a warm interpreter. Stricter than :meth:`warm`: no input
        consumed or stamped, nothing counted, nothing written or sent, no system call. A
        device may keep a copy of the newest sample it was handed (the next :meth:`latest`
        then only checks that nothing newer came); what :meth:`latest` returns is the
        same with or without rehearsals.
        """

    def __enter__(self) -> InputDevice:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
