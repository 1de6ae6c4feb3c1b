"""The real-time loop in a process of its own.

Why a process: pygame must render in the main thread of the main process,
and a render thread in the same process raises the loop's p99 lateness from
tens of microseconds to milliseconds through the GIL. The loop process shares
only a :class:`~app.loop.ring.StateRing` with the main process, plus a pipe
for start-up and summary messages.

Protocol: the loop builds its parts, publishes ``STATE_READY`` and waits for
``H_GO``; the main process sets it after the countdown. The loop then drains
stale input, fixes tick 0's deadline a little ahead, runs, and publishes
``STATE_DONE`` (or ``STATE_FAILED`` with a message on the pipe). ``H_STOP``
(Esc, Ctrl-C, SIGTERM in the main process) ends it after the current tick.
"""

from __future__ import annotations

import gc
import importlib
import multiprocessing as mp
import os
import signal
import sys
import time
import traceback
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from multiprocessing.connection import Connection
from typing import Any, Literal

from app.errors import UserError
from app.loop.clock import wait_design
from app.loop.interference import PhasePlan, choose_phase, phase_start, probe_gaps
from app.loop.ring import (
    H_GO,
    H_START_NS,
    H_STATE,
    H_STOP,
    STATE_DONE,
    STATE_FAILED,
    STATE_READY,
    STATE_RUNNING,
    StateRing,
)
from app.loop.rt_settings import CpuPlan, RealtimeRequest, apply_realtime
from app.loop.runner import gc_paused, run_ticks
from app.loop.scheduler import Scheduler
from app.loop.task import TrackingTask
from hardware.children import ignore_group_signals, name_process, owner_alive, start_quietly
from hardware.device import DeviceError, InputDevice

__all__ = ["LoopBuilder", "LoopDone", "LoopError", "LoopParts", "LoopProcess", "LoopReady"]

#: tick 0 is due this long after GO, so the first tick is not late by start-up work
_START_LEAD_NS = 20_000_000


@dataclass(frozen=True)
class LoopParts:
    """What a :class:`LoopBuilder` makes inside the loop process."""

    device: InputDevice
    task: TrackingTask
    rate_hz: int
    max_catchup_ticks: int
    spin_margin_us: float
    realtime: RealtimeRequest
    #: sys.setswitchinterval while the loop runs
    switch_interval_s: float = 0.0002
    #: the tick's input-free part runs this long before the deadline (0: after the wake-up)
    prepare_lead_us: float = 0.0
    #: spin through the whole period rather than sleep first ("auto": with a CPU of its own)
    spin_whole_period: Literal["auto", "always", "never"] = "never"
    #: rehearse the tick while spinning for its deadline (loop.spin_rehearsal)
    spin_rehearsal: bool = False
    #: without SCHED_FIFO: the last part of a long sleep is a sleep of its own (loop.nap_us)
    nap_us: float = 0.0


@dataclass(frozen=True)
class LoopBuilder:
    """A picklable recipe for the loop's parts: ``"module:function"`` and frozen arguments.

    The function is imported and called in the loop process as
    ``function(ring, *args)`` and returns :class:`LoopParts`. Like the stick
    registry, the reference keeps this package from importing the layers that
    know the configuration (:mod:`app.run`, :mod:`app.config`).
    """

    target: str
    args: tuple[Any, ...] = ()

    def build(self, ring: StateRing) -> LoopParts:
        module_name, _, attr = self.target.partition(":")
        fn = getattr(importlib.import_module(module_name), attr)
        parts = fn(ring, *self.args)
        if not isinstance(parts, LoopParts):
            raise TypeError(f"{self.target} returned {type(parts).__name__}, expected LoopParts")
        return parts


@dataclass(frozen=True)
class LoopReady:
    """Loop -> main: built, waiting for GO; what it could set of its real-time settings."""

    report: dict[str, str]


@dataclass(frozen=True)
class LoopDone:
    """Loop -> main: the run's ticks are done (or it was stopped)."""

    ticks: int
    overruns: int
    missed: int
    #: reads of the stick's shared sample that found no consistent copy
    torn_reads: int = 0
    #: where the deadlines' grid was started (app.loop.interference), for rt_deadline_phase
    deadline_phase: str = ""
    #: the input device's account of the run (``InputDevice.run_report``)
    device_report: dict[str, float | str] = field(default_factory=dict)


@dataclass(frozen=True)
class LoopError:
    """Loop -> main: it failed (``user``: bad input, the text says it all)."""

    text: str
    traceback: str
    user: bool


@dataclass(frozen=True)
class _Args:
    shm_name: str
    tick_capacity: int
    event_capacity: int
    builder: LoopBuilder
    cpus: CpuPlan | None
    #: the main process: the loop ends when it is gone (hardware.children.owner_alive)
    owner_pid: int


#: how long the loop spins on its CPU before tick 0 to find the CPU's periodic interruptions
_PROBE_NS = 150_000_000


def _deadline_phase(parts: LoopParts, fifo: bool, now_ns: Callable[[], int]) -> PhasePlan:
    """Where the deadlines' grid starts: between the CPU's periodic interruptions, when
    the loop runs under SCHED_FIFO (only then does a spin see the CPU's own interruptions
    rather than other programs) and ``realtime.deadline_phase`` is on."""
    if not parts.realtime.deadline_phase:
        return PhasePlan(None, 0, (), "off (realtime.deadline_phase: false)")
    if not fifo:
        return PhasePlan(None, 0, (), "not applied: without SCHED_FIFO")
    gaps = probe_gaps(now_ns, _PROBE_NS)
    return choose_phase(gaps, _PROBE_NS, 1_000_000_000 // parts.rate_hz)


def _main(args: _Args, conn: Connection) -> None:
    # Ctrl-C, SIGTERM and a closed terminal reach the whole process group; the main process
    # decides what they mean (the children this process starts inherit the ignoring)
    ignore_group_signals()
    name_process("trackexp-loop")
    try:
        _serve(args, conn)
    except (EOFError, OSError):
        pass  # the main process is gone: nobody to tell


def _serve(args: _Args, conn: Connection) -> None:
    parent = args.owner_pid
    ring = StateRing.attach(args.shm_name, args.tick_capacity, args.event_capacity)
    header = ring.header  # a view into the shared block; dropped before the block is closed
    device = None
    rt = None
    try:
        ring.prefault()
        parts = args.builder.build(ring)
        device, task = parts.device, parts.task
        # threads that share this interpreter (a CAN receiver or sender, if the design has
        # them): a short switch interval bounds how long the loop waits for the GIL
        sys.setswitchinterval(parts.switch_interval_s)
        # the one full collection of the run, before the device's threads exist: done
        # later it holds the GIL for 30-60 ms and starves the CAN receiver into "stale"
        gc.collect()
        device.start()
        # after the device's processes and threads exist: they keep the CPUs inherited
        rt = apply_realtime(parts.realtime, args.cpus)
        fifo = rt.report["policy"] == "SCHED_FIFO"
        wait = wait_design(
            fifo=fifo,
            own_cpu=rt.own_cpu,
            rate_hz=parts.rate_hz,
            spin_margin_us=parts.spin_margin_us,
            fifo_spin_us=parts.realtime.fifo_spin_us,
            fifo_spin_max_us=parts.realtime.fifo_spin_max_us,
            prepare_lead_us=parts.prepare_lead_us,
            spin_whole_period=parts.spin_whole_period,
            spin_rehearsal=parts.spin_rehearsal,
            nap_us=parts.nap_us,
        )
        rt.report["wait_design"] = wait.description
        clock = wait.clock()
        sched = Scheduler(clock, parts.rate_hz, parts.max_catchup_ticks)
        conn.send(LoopReady(rt.report))
        header[H_STATE] = STATE_READY
        while not header[H_GO] and not header[H_STOP]:
            if not owner_alive(parent):
                return
            time.sleep(0.001)
        if header[H_STOP]:
            header[H_STATE] = STATE_DONE
            conn.send(LoopDone(0, 0, 0))
            return

        def watch_parent(_k: int) -> None:
            if not owner_alive(parent):  # the main process died: nobody records, stop
                ring.header[H_STOP] = 1

        with gc_paused(collect=False):
            device.drain_stale()
            phase = _deadline_phase(parts, fifo, clock.now_ns)
            start = phase_start(clock.now_ns() + _START_LEAD_NS, phase.phase_ns)
            header[H_START_NS] = start
            header[H_STATE] = STATE_RUNNING
            ticks = run_ticks(task, sched, start, clock.now_ns, watch_parent, 64)
        header[H_STATE] = STATE_DONE
        torn = int(getattr(device, "torn_reads", 0))
        conn.send(
            LoopDone(ticks, sched.overruns, sched.missed, torn, phase.reason, device.run_report())
        )
    except BaseException as exc:  # report every failure to the main process, then stop
        header[H_STATE] = STATE_FAILED
        user = isinstance(exc, (DeviceError, UserError))
        text = str(exc) if user else f"{type(exc).__name__}: {exc}"
        try:
            conn.send(LoopError(text, traceback.format_exc(), user))
        except OSError:
            pass
    finally:
        if device is not None:
            device.stop()
        if rt is not None:
            rt.release()
        del header  # the view must go before the block is closed
        ring.close()
        conn.close()


def start_resource_tracker() -> None:
    """Start multiprocessing's resource tracker now, ignoring SIGHUP.

    Why: it unlinks the ring if this process is killed, and it ignores SIGINT and SIGTERM
    itself, but not SIGHUP: a closed terminal would kill it, and every process that later
    tells it something prints a traceback. Started here, it inherits the ignoring.
    """
    from multiprocessing import resource_tracker

    old = signal.signal(signal.SIGHUP, signal.SIG_IGN)
    try:
        resource_tracker.ensure_running()
    finally:
        signal.signal(signal.SIGHUP, old)


class LoopProcess:
    """Starts and talks to the loop process (main-process side)."""

    def __init__(self, builder: LoopBuilder, ring: StateRing, cpus: CpuPlan | None = None) -> None:
        ctx = mp.get_context("spawn")
        self.ring = ring
        self._conn, child = ctx.Pipe(duplex=False)
        assert ring.name is not None
        args = _Args(
            ring.name,
            ring.layout.tick_capacity,
            ring.layout.event_capacity,
            builder,
            cpus,
            os.getpid(),
        )
        # not daemonic, so that a device may run a process of its own (the simulated stick's
        # sender); the loop still ends with this process: it watches its parent's pid
        self.proc = ctx.Process(target=_main, args=(args, child), name="trackexp-loop")
        start_resource_tracker()
        start_quietly(self.proc)
        child.close()
        self.realtime_report: dict[str, str] = {}
        self.summary: dict[str, Any] = {}
        self.error: str | None = None
        #: the fault kind of ``error``: ``loop_failed`` (it reported an exception) or
        #: ``loop_died`` (it ended without a word: killed, or crashed in C)
        self.error_kind = "loop_failed"

    def wait_ready(self, timeout_s: float = 30.0) -> None:
        """Block until the loop is ready to start; raise if it failed."""
        if not self._conn.poll(timeout_s):
            raise RuntimeError("the loop process did not become ready")
        try:
            msg = self._conn.recv()
        except EOFError:
            raise RuntimeError(
                f"the loop process exited during start-up (exit code {self.proc.exitcode})"
            ) from None
        if isinstance(msg, LoopError):
            self.error = msg.text
            if msg.user:  # bad input (a device that will not open ...): the message says it all
                raise UserError(msg.text)
            raise RuntimeError(f"loop process failed to start: {msg.text}\n{msg.traceback}")
        assert isinstance(msg, LoopReady)
        self.realtime_report = msg.report

    def go(self) -> None:
        self.ring.header[H_GO] = 1

    def stop(self) -> None:
        self.ring.header[H_STOP] = 1

    @property
    def state(self) -> int:
        return int(self.ring.header[H_STATE])

    def finished(self) -> bool:
        return self.state in (STATE_DONE, STATE_FAILED) or not self.proc.is_alive()

    def _take_messages(self, timeout_s: float = 0.0) -> None:
        try:
            while not self._conn.closed and self._conn.poll(timeout_s):
                msg = self._conn.recv()
                if isinstance(msg, LoopDone):
                    self.summary = asdict(msg)
                    if msg.deadline_phase:  # decided at GO, so it comes with the end
                        self.realtime_report["deadline_phase"] = msg.deadline_phase
                elif isinstance(msg, LoopError):
                    self.error = msg.text
                timeout_s = 0.0
        except (EOFError, OSError):
            pass

    def join(self, timeout_s: float = 10.0) -> None:
        self._take_messages()
        self.proc.join(timeout_s)
        if self.proc.is_alive():
            self.proc.kill()
            self.proc.join()
        if not self.summary and not self.error:
            self._take_messages(0.5)
        if not self.summary and not self.error:
            self.error_kind = "loop_died"
            code = self.proc.exitcode
            how = (
                f"signal {signal.Signals(-code).name}"
                if code is not None and code < 0
                else (f"exit code {code}")
            )
            self.error = f"the loop process ended without finishing ({how})"
        if not self._conn.closed:
            self._conn.close()
