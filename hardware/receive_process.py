"""The CAN receiver in a process of its own; the loop process only reads shared memory.

Why: a receive thread in the loop process takes the GIL from the tick whenever
a frame arrives, and polling the bus inside the tick costs a system call and a decode per
frame, on caches that the VM has cold by the time the tick runs. In a process of its own
the :class:`~hardware.receiver.Receiver` stamps each frame when it arrives
(``CLOCK_MONOTONIC`` is one clock for every process of the machine) and hands over:

* the newest stick sample through a :class:`~hardware.shm.Seqlock`: the reader copies
  five numbers and retries a bounded number of times in the rare case the writer was
  half-way through, so it never waits for the receiver -- not even for one that died
  half-way through a write;
* button edges and faults through a pipe, announced by a counter in the same block, so a
  tick with nothing new costs one comparison and never a system call.

The process ends when its owner stops it, or by itself when the owner dies.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import time
from dataclasses import dataclass
from multiprocessing.connection import Connection
from typing import Any

from hardware.children import (
    exit_words,
    ignore_group_signals,
    name_process,
    owner_alive,
    start_quietly,
    wait_started,
)
from hardware.device import NO_SAMPLE, ButtonEdge, DeviceError, Fault, StickSample
from hardware.shm import Seqlock

__all__ = ["Drained", "ProfileSpec", "Ready", "ReceiverProcess", "StartFailed"]

# control words: events announced (child -> owner), heartbeat (the child's monotonic time at
# its last turn), stop (owner -> child)
_EVENTS, _BEAT_NS, _STOP = range(3)
#: the sample's seqlock: ints (recv_ns, seq), floats (angle, valid, device_ts)
_SAMPLE_INTS, _SAMPLE_FLOATS = 2, 3
#: how long the receive process may take to come up (imports python-can and cantools)
_START_S = 20.0
#: one turn of the receive loop waits at most this long for a frame (then checks staleness)
_TURN_S = 0.002


@dataclass(frozen=True)
class ProfileSpec:
    """What :func:`~hardware.profiles.load_profile` needs: a loaded profile does not pickle."""

    name: str
    stick_sa: int
    button_sa: int
    max_deflection_deg: float

    def load(self) -> Any:
        from hardware.profiles import load_profile

        return load_profile(
            self.name,
            stick_sa=self.stick_sa,
            button_sa=self.button_sa,
            max_deflection_deg=self.max_deflection_deg,
        )


@dataclass(frozen=True)
class Ready:
    """Child -> owner: the bus is open, frames are being received."""


@dataclass(frozen=True)
class StartFailed:
    """Child -> owner: the bus or profile would not open (``text`` says why)."""

    text: str


@dataclass(frozen=True)
class Drained:
    """Child -> owner: everything before the owner's ``token`` has been sent (or forgotten)."""

    token: int


@dataclass(frozen=True)
class _BusSpec:
    interface: str
    channel: str
    bitrate: int | None
    filters: bool
    options: dict[str, Any]


def _child(
    bus_spec: _BusSpec,
    profile_spec: ProfileSpec,
    config: Any,
    ctl: Any,
    sample: Seqlock,
    events: Connection,
    commands: Connection,
    owner_pid: int,
) -> None:
    ignore_group_signals()
    name_process("trackexp-recv")
    try:
        _serve(bus_spec, profile_spec, config, ctl, sample, events, commands, owner_pid)
    except (EOFError, OSError):
        pass  # the owner is gone (its pipe ends closed): nobody to tell


def _serve(
    bus_spec: _BusSpec,
    profile_spec: ProfileSpec,
    config: Any,
    ctl: Any,
    shared: Seqlock,
    events: Connection,
    commands: Connection,
    owner_pid: int,
) -> None:
    from hardware.bus import open_bus
    from hardware.receiver import Receiver

    if not owner_alive(owner_pid):
        return  # the owner died while this process started
    ctl[_BEAT_NS] = time.monotonic_ns()
    try:
        profile = profile_spec.load()
        bus = open_bus(
            bus_spec.interface,
            bus_spec.channel,
            bus_spec.bitrate,
            filters=profile.filters if bus_spec.filters else None,
            **bus_spec.options,
        )
    except Exception as exc:  # the owner raises it as the device's error
        events.send(StartFailed(str(exc) if isinstance(exc, DeviceError) else repr(exc)))
        return
    receiver = Receiver(bus, profile, config)

    def wait(delay_s: float) -> None:  # a back-off that a stop ends early
        end = time.monotonic() + delay_s
        while not ctl[_STOP] and time.monotonic() < end:
            time.sleep(min(0.01, delay_s))

    try:
        events.send(Ready())
        seq = 0
        turns = 0
        while not ctl[_STOP]:
            ctl[_BEAT_NS] = time.monotonic_ns()  # the owner judges a freeze by this
            receiver.serve(_TURN_S, wait)
            sample = receiver.sample
            if sample.seq != seq:
                seq = sample.seq
                shared.write(
                    (sample.recv_ns, sample.seq),
                    (sample.angle_deg, 1.0 if sample.valid else 0.0, sample.device_ts),
                )
            n = 0
            for event in (*receiver.drain_edges(), *receiver.drain_faults()):
                events.send(event)  # ButtonEdge and Fault pickle as they are
                n += 1
            if commands.poll():
                token = commands.recv()
                receiver.drain_stale()  # re-reports what still holds, after the marker
                events.send(Drained(token))
                n += 1
            if n:
                ctl[_EVENTS] += n  # after the sends: the owner never reads an empty pipe
            turns += 1
            if turns % 256 == 0 and not owner_alive(owner_pid):
                break  # the owner died without stopping us
    finally:
        bus.shutdown()


class ReceiverProcess:
    """Owner's side of the receive process (see the module text).

    Parameters
    ----------
    interface, channel, bitrate
        The bus, opened in the child (a bus that will not open raises
        :class:`~hardware.device.DeviceError` from :meth:`start`, with python-can's words).
    profile : ProfileSpec
        Decodes the frames (loaded in the child).
    config : ReceiverConfig
        Staleness and back-off (the owner judges staleness from ``recv_ns`` too).
    filters : bool
        Install the profile's acceptance filters on the bus.
    bus_options : dict
        Further python-can options.
    """

    def __init__(
        self,
        interface: str,
        channel: str,
        bitrate: int | None,
        profile: ProfileSpec,
        config: Any,
        filters: bool = False,
        bus_options: dict[str, Any] | None = None,
        freeze_s: float = 0.5,
        read_tries: int = 64,
    ) -> None:
        ctx = mp.get_context("spawn")
        # shared words and pipes only: a semaphore (an Event) would leak when a process
        # is killed, and the resource tracker warns about it
        self._ctl = ctx.RawArray("q", 3)
        self._shared = Seqlock.allocate(ctx, _SAMPLE_INTS, _SAMPLE_FLOATS, read_tries)
        #: reads that found no consistent sample (the writer half-way, or dead half-way)
        self.torn_reads = 0
        self._events, child_events = ctx.Pipe(duplex=False)
        child_commands, self._commands = ctx.Pipe(duplex=False)
        self._freeze_ns = round(freeze_s * 1e9)
        self._frozen = False
        spec = _BusSpec(interface, channel, bitrate, filters, dict(bus_options or {}))
        self._proc = ctx.Process(
            target=_child,
            args=(spec, profile, config, self._ctl, self._shared, child_events,
                  child_commands, os.getpid()),
            name="trackexp-can-receiver",
            daemon=True,
        )  # fmt: skip
        self._child_ends = (child_events, child_commands)
        self.where = f"{interface}/{channel}"
        self._seen = 0
        self._edges: list[ButtonEdge] = []
        self._faults: list[Fault] = []
        self._sample: StickSample = NO_SAMPLE
        #: the seqlock version ``_sample`` was copied at (-1: none yet)
        self._version = -1
        self._died_reported = False
        self._checks = 0

    def start(self) -> None:
        """Start the child and wait until its bus is open; raise what it could not do."""
        start_quietly(self._proc)
        for end in self._child_ends:
            end.close()
        try:
            wait_started(self._proc, self._events.poll, _START_S)
        except DeviceError as exc:
            self.stop()
            raise DeviceError(f"CAN {self.where}: the receive process {exc}") from None
        msg = self._events.recv()
        if isinstance(msg, StartFailed):
            self.stop()
            raise DeviceError(msg.text)

    def stop(self) -> None:
        """Stop the child (safe twice)."""
        self._ctl[_STOP] = 1
        if self._proc.pid is not None:
            self._proc.join(2.0)
            if self._proc.is_alive():
                self._proc.kill()
                self._proc.join()

    def sample(self) -> StickSample:
        """The newest sample the child published (raw validity).

        One word when nothing was published since the copy this side holds (the loop's
        rehearsal takes it while it spins for the deadline, so the tick after the deadline
        mostly only compares the version). Otherwise a bounded read
        (:class:`~hardware.shm.Seqlock`): if no consistent copy comes within its tries (the
        child is half-way through a write, or died half-way) the previous sample is kept
        and :attr:`torn_reads` counts the miss; the tick never waits for the child.
        """
        if self._shared.version == self._version:
            return self._sample
        return self._copy(count_torn=True)

    def _copy(self, count_torn: bool) -> StickSample:
        got = self._shared.read_versioned()
        if got is None:
            if count_torn:
                self.torn_reads += 1
            return self._sample
        version, (recv_ns, seq), (angle, valid, ts) = got
        self._version = version
        if seq != self._sample.seq:
            self._sample = StickSample(angle, valid != 0.0, ts, recv_ns, seq)
        return self._sample

    def peek(self) -> None:
        """The loop's rehearsal of :meth:`sample` and of the drains while it spins for a
        deadline: a copy of the newest shared sample is taken (a torn read is not
        counted), and the event count is read. Nothing is consumed: the sample stays
        in shared memory, and :meth:`sample` still returns whatever is newest when the
        tick asks."""
        self._copy(count_torn=False)
        _ = self._ctl[_EVENTS] - self._seen

    def warm(self) -> None:
        """Read the shared block once (the next :meth:`sample` then runs on warm caches).

        Also where the child's life is checked (a system call: kept out of the tick).
        """
        self.sample()
        self._pull()  # edges and faults that came meanwhile wait in this process's lists
        self._checks += 1
        if self._checks % 32 == 0:
            self._check_alive()

    def _check_alive(self) -> None:
        if self._died_reported:
            return
        now = time.monotonic_ns()
        if not self._proc.is_alive():
            self._died_reported = True
            self._faults.append(
                Fault(
                    kind="receiver_died",
                    detail=f"CAN {self.where}: the receive process ended ({exit_words(self._proc)})"
                    "; no stick frames from now on",
                    recv_ns=now,
                )
            )
            return
        beat = self._ctl[_BEAT_NS]
        if now - beat > self._freeze_ns:
            if not self._frozen:
                self._frozen = True
                self._faults.append(
                    Fault(
                        kind="receiver_frozen",
                        detail=f"CAN {self.where}: the receive process has not run for more "
                        f"than {self._freeze_ns * 1e-9:g} s (stopped, or starved of CPU)",
                        recv_ns=beat + self._freeze_ns,
                    )
                )
        else:
            self._frozen = False

    def _pull(self) -> None:
        n = self._ctl[_EVENTS] - self._seen
        if n <= 0:  # nothing new (or drain_stale read ahead of the counter)
            return
        for _ in range(n):
            self._take(self._events.recv())
        self._seen += n

    def _take(self, msg: object) -> None:
        if isinstance(msg, ButtonEdge):
            self._edges.append(msg)
        elif isinstance(msg, Fault):
            self._faults.append(msg)

    def drain_edges(self) -> list[ButtonEdge]:
        self._pull()
        if not self._edges:
            return []
        edges, self._edges = self._edges, []
        return edges

    def drain_faults(self) -> list[Fault]:
        self._pull()
        if not self._faults:
            return []
        faults, self._faults = self._faults, []
        return faults

    def drain_stale(self, timeout_s: float = 5.0) -> None:
        """Forget edges and faults from before now; the child re-reports what still holds."""
        token = time.monotonic_ns()
        self._commands.send(token)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if not self._events.poll(0.05):
                if not self._proc.is_alive():
                    break
                continue
            msg = self._events.recv()
            self._seen += 1
            if msg == Drained(token):
                break
        self._edges.clear()
        self._faults.clear()
