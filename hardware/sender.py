"""Send stick and button frames at a device's rate: a stand-in for the hardware.

Used to route the simulated pilot through CAN (so ``--stick sim`` exercises decode,
staleness and edges) and by ``trackexp simstick``. Frames are encoded with the same
profile the receiver decodes with.

Timing: the thread sleeps to absolute deadlines ``t0 + k * period`` on
``time.monotonic_ns``, so the rate does not drift; when it falls more than a period
behind it skips the missed deadlines (counted in :attr:`StickSender.overruns`) instead of
sending a burst.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable

import can

from hardware.codec import Frame, Profile

__all__ = ["Source", "StickSender"]

#: ``source(t) -> (angle_deg, pressed)`` with ``t`` the nominal send time in s since start
Source = Callable[[float], tuple[float, bool]]


class StickSender:
    """Thread that sends the stick's and button's frames every ``period_s``.

    Parameters
    ----------
    bus : can.BusABC
        Open bus to send on (not shut down by :meth:`stop`).
    profile : Profile
        Encodes the frames (clips to the stick's range and resolution).
    period_s : float
        Send period, the real device's (J1939 joysticks: 0.01-0.05 s).
    source : callable, optional
        ``source(t) -> (angle_deg, pressed)`` evaluated at every deadline with the nominal
        time ``t = k * period_s``; without it the values given to :meth:`set` are sent.
    feed : callable, optional
        ``feed(sender)`` called at every deadline before sending, to :meth:`set` what is
        to go (every button change queued): how a device that runs in the sender's own
        process, such as the simulated pilot, hands over its values.
    clock : callable
        Monotonic ns clock.

    Attributes
    ----------
    frames_sent, send_errors, overruns : int
        Counters for diagnostics.
    last_error : str
        The last send error, empty if none.
    """

    def __init__(
        self,
        bus: can.BusABC,
        profile: Profile,
        period_s: float,
        source: Source | None = None,
        clock: Callable[[], int] = time.monotonic_ns,
        feed: Callable[[StickSender], None] | None = None,
    ) -> None:
        if not period_s > 0:
            raise ValueError(f"period_s must be > 0, got {period_s}")
        self.bus = bus
        self.profile = profile
        self.period_s = period_s
        self.source = source
        self.feed = feed
        self._clock = clock
        self._state: tuple[float, bool, bool] = (0.0, False, True)
        self._presses: deque[bool] = deque()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.frames_sent = 0
        self.send_errors = 0
        self.overruns = 0
        self.last_error = ""

    def set(self, angle_deg: float, pressed: bool, valid: bool = True) -> None:
        """What to send from the next deadline on.

        A button change is queued, so a press and a release set between two deadlines
        are both sent (as consecutive button frames).
        """
        if pressed != self._state[1]:
            self._presses.append(pressed)
        self._state = (float(angle_deg), bool(pressed), bool(valid))

    @property
    def pressed(self) -> bool:
        """The button state last given to :meth:`set`."""
        return self._state[1]

    def frames_for(self, angle_deg: float, pressed: bool, valid: bool = True) -> list[Frame]:
        """The frames of one sample, without sending (pure)."""
        return list(self.profile.encode(angle_deg, pressed, valid))

    def send_once(self) -> None:
        """Send the current values now (also what each deadline does)."""
        angle, pressed, valid = self._state
        changes: list[bool] = []
        while self._presses:
            changes.append(self._presses.popleft())
        frames: list[Frame] = []
        if changes and not self.profile.shared_frame:
            frames.append(self.profile.encode_stick(angle, valid))
            frames.extend(self.profile.encode_button(p) for p in changes)
        elif changes:
            frames.extend(self.profile.encode(angle, p, valid)[0] for p in changes)
        else:
            frames.extend(self.profile.encode(angle, pressed, valid))
        for frame in frames:
            self._send(frame)

    def _send(self, frame: Frame) -> None:
        msg = can.Message(
            arbitration_id=frame.arbitration_id,
            is_extended_id=frame.is_extended,
            data=frame.data,
        )
        try:
            self.bus.send(msg, timeout=self.period_s)
        except (can.CanError, OSError) as exc:
            self.send_errors += 1
            self.last_error = f"{type(exc).__name__}: {exc}"
        else:
            self.frames_sent += 1

    def start(self) -> None:
        """Start sending (idempotent)."""
        if self._thread is not None and self._thread.is_alive():
            return
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="can-stick-sender", daemon=True)
        self._thread.start()

    def stop(self, timeout_s: float = 2.0) -> None:
        """Stop sending; safe to call twice. Does not shut the bus down."""
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout_s)

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def _run(self) -> None:
        period_ns = round(self.period_s * 1e9)
        t0 = self._clock()
        k = 0
        while True:
            delay_ns = t0 + k * period_ns - self._clock()
            if delay_ns > 0 and self._stop.wait(delay_ns / 1e9):
                return
            if self._stop.is_set():
                return
            if self.source is not None:
                angle, pressed = self.source(k * self.period_s)
                self.set(angle, pressed)
            if self.feed is not None:
                self.feed(self)
            self.send_once()
            k += 1
            behind_ns = self._clock() - (t0 + k * period_ns)
            if behind_ns > period_ns:
                skipped = behind_ns // period_ns
                self.overruns += skipped
                k += skipped
