"""The simulated stick's sender as a process of its own, as a real stick is a device of its own.

The loop writes what the display showed into :class:`DisplayRows` (shared memory, never
waiting); the child steps the simulated participant through every row before each frame
and sends the stick and button on the bus. Start-up, stop and the heartbeat go through a
few shared words (no semaphore, which a killed process would leak).
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import pickle
import time
from dataclasses import dataclass
from typing import Any

from hardware.bus import open_bus
from hardware.children import (
    exit_words,
    ignore_group_signals,
    name_process,
    owner_alive,
    start_quietly,
    wait_started,
)
from hardware.device import DeviceError, Fault, InputDevice
from hardware.receive_process import ProfileSpec
from hardware.sender import StickSender
from hardware.shm import Ring, RingLapped, RingReader, word_view

__all__ = ["DisplayRows", "SenderProcess", "hand_over"]

#: how long the sender process may take to come up (imports python-can and cantools)
_SENDER_START_S = 20.0
#: display rows the loop can be ahead of the sender process (40 s at 100 Hz, 4 s at 1 kHz)
_DISPLAY_ROWS = 4096


class DisplayRows:
    """What the display showed, tick by tick: written by the loop, read by the sender process.

    Rows ``(t, f_t, y, now_ns)`` in shared memory behind a :class:`~hardware.shm.Ring`, so
    the reader reads only complete rows and the writer never waits.
    """

    def __init__(self, ctx: Any, n: int = _DISPLAY_ROWS) -> None:
        self.n = n
        self.values = ctx.RawArray("d", 3 * n)
        self.ns = ctx.RawArray("q", n)
        self.count = ctx.RawArray("q", 1)
        self.ring = Ring(self.count, n)
        self._bind()

    def _bind(self) -> None:
        self._values = word_view(self.values, "d")
        self._ns = word_view(self.ns, "q")

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        for view in ("_values", "_ns"):  # rebuilt on the other side
            del state[view]
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._bind()

    def push(self, t: float, ft_deg: float, y_deg: float, now_ns: int) -> None:
        """Append one row (the loop, the one writer); part of the tick, so the words are
        written through memoryviews, and the ring publishes the count last."""
        ring = self.ring
        k = ring.count
        i = ring.slot(k)
        j = 3 * i
        values = self._values
        values[j] = t
        values[j + 1] = ft_deg
        values[j + 2] = y_deg
        self._ns[i] = now_ns
        ring.publish(k)

    def peek(self) -> None:
        """Read the words the next :meth:`push` writes, and write nothing: the loop's
        rehearsal of it while it spins for a deadline (the slot may still hold a row the
        reader has not copied, so it is not written ahead)."""
        ring = self.ring
        i = ring.slot(ring.count)
        j = 3 * i
        values = self._values
        _ = (values[j], values[j + 1], values[j + 2], self._ns[i])


class _Follower:
    """In the sender process: steps ``inner`` through every new display row, then sets the
    sender's values (each button change queued), as :meth:`CanRoutedDevice.observe` does in
    the thread design. Each call is also the process's heartbeat."""

    def __init__(self, inner: InputDevice, rows: DisplayRows, ctl: Any) -> None:
        self.inner = inner
        self.rows = rows
        self.reader = RingReader(rows.ring, "the simulated stick")
        self.ctl = ctl
        self.now_ns = 0

    def __call__(self, sender: StickSender) -> None:
        self.ctl[_C_BEAT_NS] = time.monotonic_ns()
        rows, inner, reader = self.rows, self.inner, self.reader
        try:
            new = reader.pending()
        except RingLapped:  # fell a whole ring behind: the oldest rows are gone
            reader.skip_lapped()
            new = reader.pending()
        values, ns, n = rows.values, rows.ns, rows.n
        for k in new:
            i = k % n
            j = 3 * i
            self.now_ns = ns[i]
            inner.observe(values[j], values[j + 1], values[j + 2], self.now_ns)
        reader.pos = new.stop
        hand_over(inner, sender, self.now_ns)


def hand_over(inner: InputDevice, sender: StickSender, now_ns: int) -> None:
    """Give the sender ``inner``'s newest angle and every button change since the last call."""
    sample = inner.latest(now_ns)
    angle = sample.angle_deg
    valid = sample.valid or sample.seq == 0  # no sample yet: a stick at rest
    for edge in inner.drain_edges():  # each edge queued: press+release both go
        sender.set(angle, edge.pressed, valid)
    sender.set(angle, sender.pressed, valid)


#: the sender process's control words: stop (owner -> child), ready and failed (child ->
#: owner), heartbeat (the child's monotonic time at its last frame), the run report asked
#: (owner -> child) and its length once written (child -> owner, -1 until then)
_C_STOP, _C_READY, _C_FAILED, _C_BEAT_NS, _C_REPORT_ASK, _C_REPORT_LEN = range(6)
#: room for ``inner.run_report()`` as JSON
_REPORT_BYTES = 4096


@dataclass(frozen=True)
class _SenderSpec:
    """What the sender process needs to open its bus and send (picklable for ``spawn``)."""

    interface: str
    channel: str
    bitrate: int | None
    bus_options: dict[str, Any]
    profile: ProfileSpec
    period_s: float
    owner_pid: int  # handed over at start: a parent read later may already be init


def _sender_main(
    spec: _SenderSpec, inner: InputDevice, rows: DisplayRows, ctl: Any, report: Any
) -> None:
    ignore_group_signals()
    name_process("trackexp-send")
    try:
        _send_until_stopped(spec, inner, rows, ctl, report)
    except Exception:  # the owner sees ``failed`` (or the process gone) and says so
        ctl[_C_FAILED] = 1


def _write_report(follower: _Follower, ctl: Any, report: Any) -> None:
    """``inner``'s run report, once it has been stepped through every row pushed so far."""
    until = time.monotonic() + 0.5
    while follower.reader.pos < follower.rows.count[0] and time.monotonic() < until:
        time.sleep(0.002)
    text = json.dumps(follower.inner.run_report()).encode()
    if len(text) > _REPORT_BYTES:
        text = json.dumps({"sim_report": "too long for the sender's report"}).encode()
    report[: len(text)] = text
    ctl[_C_REPORT_LEN] = len(text)


def _send_until_stopped(
    spec: _SenderSpec, inner: InputDevice, rows: DisplayRows, ctl: Any, report: Any
) -> None:
    if not owner_alive(spec.owner_pid):
        return  # the owner died while this process started: nobody to send for
    ctl[_C_BEAT_NS] = time.monotonic_ns()
    prof = spec.profile.load()
    opts = {k: v for k, v in spec.bus_options.items() if k != "receive_own_messages"}
    bus = open_bus(spec.interface, spec.channel, spec.bitrate, **opts)
    inner.start()
    try:
        follower = _Follower(inner, rows, ctl)
        sender = StickSender(bus, prof, spec.period_s, feed=follower)
        sender.start()
        ctl[_C_READY] = 1
        while not ctl[_C_STOP]:
            time.sleep(0.05)  # few wake-ups while the run goes on; the report waits for it
            if ctl[_C_REPORT_ASK] and ctl[_C_REPORT_LEN] < 0:
                _write_report(follower, ctl, report)
            if not owner_alive(spec.owner_pid):  # the owner died without stopping us
                break
        sender.stop()
    finally:
        inner.stop()
        bus.shutdown()


class SenderProcess:
    """The simulated stick, and its sender, as a process of its own (see
    ."""

    def __init__(
        self,
        interface: str,
        channel: str,
        bitrate: int | None,
        bus_options: dict[str, Any],
        profile: ProfileSpec,
        period_s: float,
        inner: InputDevice,
        freeze_s: float = 0.5,
    ) -> None:
        ctx = mp.get_context("spawn")
        self.rows = DisplayRows(ctx)
        # shared words, no Event: a semaphore would leak when a process is killed
        self._ctl = ctx.RawArray("q", 6)
        self._ctl[_C_REPORT_LEN] = -1
        self._report = ctx.RawArray("c", _REPORT_BYTES)
        self._freeze_ns = round(freeze_s * 1e9)
        self._faults: list[Fault] = []
        self._died = False
        self._frozen = False
        self._proc = ctx.Process(
            target=_sender_main,
            args=(
                _SenderSpec(
                    interface, channel, bitrate, bus_options, profile, period_s, os.getpid()
                ),
                inner,
                self.rows,
                self._ctl,
                self._report,
            ),
            name="trackexp-stick-sender",
            daemon=True,
        )  # fmt: skip

    def launch(self) -> None:
        """Start the process; :meth:`wait_ready` waits for its bus."""
        try:
            start_quietly(self._proc)
        except (TypeError, AttributeError, pickle.PicklingError) as exc:
            raise DeviceError(
                f"the simulated stick cannot be moved to a sender process ({exc}); "
                "use sender 'thread'"
            ) from None

    def _ready(self, timeout_s: float) -> bool:
        if not self._ctl[_C_READY] and not self._ctl[_C_FAILED]:
            time.sleep(timeout_s)
        return bool(self._ctl[_C_READY])

    def wait_ready(self) -> None:
        try:
            if self._ctl[_C_FAILED]:
                raise DeviceError("could not open its bus")
            wait_started(self._proc, self._ready, _SENDER_START_S)
        except DeviceError as exc:
            self.stop()
            raise DeviceError(f"the simulated stick's sender process {exc}") from None

    def check(self) -> None:
        """Whether the process still runs and sends: a fault when it died or froze."""
        if self._died:
            return
        now = time.monotonic_ns()
        if not self._proc.is_alive():
            self._died = True
            self._faults.append(
                Fault(
                    "sender_died",
                    f"the simulated stick's sender process ended ({exit_words(self._proc)}); "
                    "no stick frames from now on",
                    now,
                )
            )
            return
        beat = self._ctl[_C_BEAT_NS]
        if now - beat > self._freeze_ns:
            if not self._frozen:
                self._frozen = True
                self._faults.append(
                    Fault(
                        "sender_frozen",
                        "the simulated stick's sender process has not sent for more than "
                        f"{self._freeze_ns * 1e-9:g} s (stopped, or starved of CPU)",
                        beat + self._freeze_ns,
                    )
                )
        else:
            self._frozen = False

    def report(self, timeout_s: float = 1.0) -> dict[str, float | str]:
        """``inner.run_report()`` from the process, after it has followed every row.

        Empty when the process is gone or does not answer within ``timeout_s``.
        """
        ctl = self._ctl
        ctl[_C_REPORT_ASK] = 1
        until = time.monotonic() + timeout_s
        while ctl[_C_REPORT_LEN] < 0:
            if not self._proc.is_alive() or time.monotonic() > until:
                return {}
            time.sleep(0.005)
        out: dict[str, float | str] = json.loads(bytes(self._report[: ctl[_C_REPORT_LEN]]))
        return out

    def take_faults(self) -> list[Fault]:
        if not self._faults:
            return []
        faults, self._faults = self._faults, []
        return faults

    def stop(self) -> None:
        self._ctl[_C_STOP] = 1
        if self._proc.pid is None:
            return
        self._proc.join(2.0)
        if self._proc.is_alive():
            self._proc.kill()
            self._proc.join()
