"""How the ticks of a run are driven: in this process on a virtual clock, or in real time.

:func:`app.run.execute.execute_run` runs one phase sequence (ready, countdown,
run, score) over a :class:`RunDriver`:

* :class:`VirtualClockDriver` (``--fast``): the tick code in this process on a
  :class:`~app.loop.clock.VirtualClock`; the presenter's frames advance the loop
  (a few ticks per frame) and the recorder is drained between ticks.
* :class:`ProcessDriver` (real time): the loop in a process of its own
  (:mod:`app.loop.process`) sharing a :class:`~app.loop.ring.StateRing`; the
  recorder drains it from a thread of this process.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from contextlib import AbstractContextManager
from typing import Protocol, TypedDict

from app.config import ExperimentConfig, LabConfig
from app.errors import UserError
from app.loop.clock import VirtualClock
from app.loop.process import LoopProcess, start_resource_tracker
from app.loop.ring import H_STOP, StateRing, remove_orphan_rings
from app.loop.rt_settings import cpu_plan, keep_off
from app.loop.runner import TickRunner, gc_paused
from app.loop.scheduler import Scheduler
from app.record.folders import is_disk_full
from app.record.hdf5 import RecordWriter
from app.record.layout import Col
from app.run.build import build_device, build_task, loop_builder
from app.run.plan import RunPlan
from app.run.recorder import Recorder, RecorderThread
from hardware.device import DeviceError, InputDevice

__all__ = ["FrameOptions", "ProcessDriver", "RunDriver", "State", "VirtualClockDriver"]

#: the newest ``(tick, t, ft_deg, y_deg, input_recv_ns)`` a presenter shows, or None
State = tuple[int, float, float, float, int] | None


class FrameOptions(TypedDict, total=False):
    """Keyword arguments a driver passes to ``Presenter.run_frames``."""

    paced: bool | None
    clock_ns: Callable[[], int] | None
    refresh_hz: float | None
    after_flip: Callable[[], None] | None


class RunDriver(Protocol):
    """What the phase sequence needs of whoever drives the ticks."""

    #: whether the phases wait in real time (countdown steps, score hold)
    real_time: bool
    ring: StateRing
    period_ns: int
    #: what the loop process reported of its real-time settings (empty in ``--fast``)
    realtime_report: dict[str, str]

    @property
    def error(self) -> str | None:
        """A failure of the loop reported after start-up (None: none)."""

    @property
    def error_kind(self) -> str:
        """The fault kind of :attr:`error` (``loop_failed``, ``loop_died``)."""

    def prepare(self) -> None:
        """Build the loop's parts and wait until it can start; raises UserError."""

    def gc_paused(self) -> AbstractContextManager[None]:
        """No full collection while the run goes (how, depends on the driver)."""

    def go(self, rec: Recorder, writer: RecordWriter) -> None:
        """Start the ticks; ``rec`` drains the ring into ``writer`` as the driver can."""

    def newest(self) -> State:
        """The state a frame shows now (``--fast``: after advancing the loop to it)."""

    def finished(self) -> bool:
        """True once no more ticks will come (done, stopped, failed)."""

    def stop(self) -> None:
        """End the run after the current tick (Esc, a signal, a full disk)."""

    def wait(self) -> None:
        """Until :meth:`finished` without a presenter (headless)."""

    def end(self) -> None:
        """After the run: the last ticks recorded; re-raises a recorder failure."""

    def frame_options(self) -> FrameOptions:
        """Keyword arguments for ``run_frames`` (pacing, frame clock)."""

    @property
    def overruns(self) -> int: ...

    @property
    def torn_reads(self) -> int:
        """Reads of the stick's shared sample that gave "no sample" (see hardware.shm)."""

    @property
    def device_report(self) -> dict[str, float | str]:
        """The input device's own account of the run (``InputDevice.run_report``)."""

    def abandon(self) -> None:
        """Stop at once, nothing more recorded (the display died; the process ends)."""

    def close(self) -> None:
        """Free what :meth:`prepare` took; safe after any failure."""


def _state(ring: StateRing) -> State:
    row = ring.newest()
    if row is None:
        return None
    return (
        int(row[Col.TICK]),
        float(row[Col.T]),
        float(row[Col.FT]),
        float(row[Col.Y]),
        int(row[Col.RECV_NS]),
    )


class VirtualClockDriver:
    """``--fast``: the tick code in this process on a virtual clock."""

    real_time = False

    def __init__(
        self,
        exp: ExperimentConfig,
        lab: LabConfig,
        plan: RunPlan,
        stick: str,
        frame_hz: float,
        with_frames: bool,
    ) -> None:
        self.exp, self.lab, self.plan, self.stick = exp, lab, plan, stick
        rate = lab.loop.rate_hz
        # drain in big blocks: fewer h5py calls, and a 10 s block still takes well under
        # a second of wall time, so the flush interval holds
        self._drain_every = rate * 10
        self.ring = StateRing.local(2 * self._drain_every)
        self.period_ns = 1_000_000_000 // rate
        self.realtime_report: dict[str, str] = {}
        self.error: str | None = None
        self.error_kind = "loop_failed"
        self._frame_hz = frame_hz
        self._ticks_per_frame = max(1, round(rate / frame_hz)) if with_frames else 0
        self._device: InputDevice | None = None
        self._clock = VirtualClock(time.monotonic_ns())
        self._sched = Scheduler(self._clock, rate, lab.loop.max_catchup_ticks)
        self._runner: TickRunner | None = None
        self._rec: Recorder | None = None
        self._writer: RecordWriter | None = None
        self.device_report: dict[str, float | str] = {}

    def prepare(self) -> None:
        try:
            self._device = build_device(self.exp, self.lab, self.plan, self.stick, fast=True)
            self._device.start()
        except DeviceError as exc:
            raise UserError(str(exc)) from None

    def gc_paused(self) -> AbstractContextManager[None]:
        return gc_paused(collect=False)

    def go(self, rec: Recorder, writer: RecordWriter) -> None:
        assert self._device is not None
        task = build_task(self.exp, self.lab, self.plan, self._device, self.ring)
        self._rec, self._writer = rec, writer
        self._device.drain_stale()
        self._runner = TickRunner(
            task, self._sched, self._clock.now_ns(), time.perf_counter_ns, self._idle, 1
        )

    def _idle(self, k: int) -> None:
        if (k + 1) % self._drain_every == 0:
            assert self._rec is not None and self._writer is not None
            self._rec.drain()
            if self._writer.disk_full:
                self.ring.header[H_STOP] = 1

    def _run(self, max_ticks: int | None = None) -> None:
        """Run ticks; an exception inside a tick ends the run (``error``), the record kept."""
        assert self._runner is not None
        if self.error is not None:
            return
        try:
            self._runner.run(max_ticks)
        except Exception as exc:
            if is_disk_full(exc):
                raise
            self.error = f"{type(exc).__name__}: {exc}"
            self.ring.header[H_STOP] = 1

    def newest(self) -> State:
        self._run(self._ticks_per_frame)
        return _state(self.ring)

    def finished(self) -> bool:
        return self._runner is None or self._runner.finished or self.error is not None

    def stop(self) -> None:
        self.ring.header[H_STOP] = 1

    def wait(self) -> None:
        if self._runner is not None:
            self._run()

    def end(self) -> None:
        assert self._rec is not None
        self._rec.drain()
        if self._device is not None:
            self.device_report = self._device.run_report()

    def frame_options(self) -> FrameOptions:
        # unpaced, and each flip logged on the loop's clock at the rate it is drawn
        return FrameOptions(paced=False, clock_ns=self._clock.now_ns, refresh_hz=self._frame_hz)

    @property
    def overruns(self) -> int:
        return self._sched.overruns

    @property
    def torn_reads(self) -> int:
        return int(getattr(self._device, "torn_reads", 0))

    def abandon(self) -> None:
        self.stop()

    def close(self) -> None:
        if self._device is not None:
            self._device.stop()
            self._device = None


class ProcessDriver:
    """Real time: the loop in a process of its own, recorded from a thread of this one."""

    real_time = True

    def __init__(self, exp: ExperimentConfig, lab: LabConfig, plan: RunPlan, stick: str) -> None:
        self.period_ns = 1_000_000_000 // lab.loop.rate_hz
        remove_orphan_rings()  # blocks of runs that were killed (kill -9, power cut)
        start_resource_tracker()  # before the ring registers with it
        self.ring = StateRing.create(max(16, round(lab.loop.rate_hz * lab.loop.ring_s)))
        self._builder = loop_builder(exp, lab, plan, stick)
        self._cpus = cpu_plan(lab.realtime)
        self._restore_cpus: Callable[[], None] | None = None
        self._lp: LoopProcess | None = None
        self._thread: RecorderThread | None = None
        self._flipped = threading.Event()
        self._writer: RecordWriter | None = None
        self.realtime_report: dict[str, str] = {}

    @property
    def error(self) -> str | None:
        return self._lp.error if self._lp is not None else None

    @property
    def error_kind(self) -> str:
        return self._lp.error_kind if self._lp is not None else "loop_failed"

    def prepare(self) -> None:
        if self._cpus is not None and self._restore_cpus is None:
            # this process (display, recorder) keeps off the loop's CPU for the run; the
            # loop process inherits that and moves itself once its device has started
            self._restore_cpus = keep_off(self._cpus.others)
        self._lp = LoopProcess(self._builder, self.ring, self._cpus)
        try:
            self._lp.wait_ready()
        except (UserError, RuntimeError):
            self._lp.join()
            self._restore()
            raise
        self.realtime_report = self._lp.realtime_report
        if self.realtime_report.get("policy") != "SCHED_FIFO":
            self._restore()  # the kernel refused it: the loop has no CPU to keep free

    def _restore(self) -> None:
        if self._restore_cpus is not None:
            self._restore_cpus()
            self._restore_cpus = None

    def gc_paused(self) -> AbstractContextManager[None]:
        # this process renders and records: a full collection here would drop frames
        return gc_paused(disable=False)

    def go(self, rec: Recorder, writer: RecordWriter) -> None:
        assert self._lp is not None
        self._writer = writer
        self._thread = RecorderThread(rec, 0.1, after_flip=self._flipped)
        self._thread.start()
        self._lp.go()

    def newest(self) -> State:
        return _state(self.ring)

    def _trouble(self) -> bool:
        thread, writer = self._thread, self._writer
        return (thread is not None and (thread.error is not None or thread.recorder.overrun)) or (
            writer is not None and writer.disk_full
        )

    def finished(self) -> bool:
        assert self._lp is not None
        return self._lp.finished() or self._trouble()

    def stop(self) -> None:
        if self._lp is not None and self.ring.name is not None:  # not after abandon()
            self._lp.stop()

    def wait(self) -> None:
        assert self._lp is not None
        while not self._lp.finished():
            if self._trouble():
                self._lp.stop()
            time.sleep(0.02)

    def end(self) -> None:
        assert self._lp is not None and self._thread is not None
        self._lp.join()
        self._thread.stop()
        self._restore()
        if self._thread.error is not None:
            raise self._thread.error

    def frame_options(self) -> FrameOptions:
        return FrameOptions(after_flip=self._flipped.set)

    @property
    def overruns(self) -> int:
        return int(self._lp.summary.get("overruns", 0)) if self._lp is not None else 0

    @property
    def torn_reads(self) -> int:
        return int(self._lp.summary.get("torn_reads", 0)) if self._lp is not None else 0

    @property
    def device_report(self) -> dict[str, float | str]:
        return dict(self._lp.summary.get("device_report", {})) if self._lp is not None else {}

    def abandon(self) -> None:
        self.stop()
        if self._thread is not None:
            self._thread.stop()
        self._restore()
        self.ring.close(unlink=True)

    def close(self) -> None:
        lp = self._lp
        if lp is not None and lp.proc.is_alive():
            self.stop()
            lp.join()
        self._restore()
        self.ring.close(unlink=True)
