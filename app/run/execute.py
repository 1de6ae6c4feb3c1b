"""One run from start to record: one phase sequence over a driver, display, recorder.

The phases (ready, countdown, run, score) are the same for every run; what
drives the ticks is a :class:`~app.run.drivers.RunDriver`: in real time the
loop runs in its own process (:mod:`app.loop.process`) while this process shows
the display in its main thread and records in a thread, both reading the shared
ring; in ``--fast`` the very same tick code runs on a virtual clock in this
process, advanced frame by frame (or all at once headless), the recorder
drained between ticks.
"""

from __future__ import annotations

import math
import platform
import signal
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import AbstractContextManager, contextmanager, nullcontext
from dataclasses import dataclass, field
from datetime import UTC, datetime
from enum import StrEnum
from pathlib import Path
from typing import Any, Protocol

from app import __version__
from app.config import ExperimentConfig, LabConfig, dump_yaml
from app.errors import RecordError, UserError
from app.loop.ring import EV_FAULT, EV_PRESS, EV_RELEASE, StateRing
from app.loop.rt_settings import main_priority, steal_ms
from app.loop.scheduler import TimingStats
from app.markers.sink import RunMarkers
from app.record.folders import prepare_out_dir
from app.record.hdf5 import RecordWriter, creating_name, is_disk_full
from app.record.layout import FINAL_SUFFIX, PARTIAL_SUFFIX
from app.record.lock import lock_name, reserve_record
from app.run.build import build_forcing, geometry_from_lab, task_spec
from app.run.drivers import ProcessDriver, RunDriver, State, VirtualClockDriver
from app.run.plan import RunPlan
from app.run.recorder import Recorder

__all__ = [
    "RunOptions",
    "RunOutcome",
    "RunPresenter",
    "RunResult",
    "StopWord",
    "execute_run",
    "record_path",
]


class StopWord(StrEnum):
    """Why a run ended early (the record's ``stop_reason`` joins them with commas)."""

    ABORT = "abort"  # Esc
    QUIT = "quit"  # q or the window's close button
    SKIP = "skip"  # s at the ready screen
    SIGINT = "SIGINT"
    SIGTERM = "SIGTERM"
    SIGHUP = "SIGHUP"  # the terminal was closed
    DISK_FULL = "disk full"
    ERROR = "error"  # an exception inside a tick, or the loop process died
    RECORDER_OVERRUN = "recorder_overrun"  # the recorder fell a whole ring behind


#: faults that say something about the run but do not invalidate its input
_BENIGN_FAULTS = frozenset({"recovered"})


@dataclass(frozen=True)
class RunOptions:
    """How to run (not what): stick source, fast or real time, waiting for the experimenter."""

    stick: str = "sim"
    fast: bool = False
    auto: bool = True
    #: frames per simulated second rendered in --fast with a screen
    fast_frame_hz: float = 10.0
    #: where markers go (app.markers.EventSink, e.g. LSL); None: nowhere
    markers: Any | None = None
    #: ``watch(recorder, presenter)``: a context manager around the recording, for a live
    #: view of the recorder's running totals (the session's terminal view); None: nothing
    watch: Callable[[Recorder, Any], AbstractContextManager[Any]] | None = None


def _watching(opts: RunOptions, rec: Recorder, presenter: Any) -> AbstractContextManager[Any]:
    return opts.watch(rec, presenter) if opts.watch is not None else nullcontext()


class FrameLogLike(Protocol):
    """What a presenter's frame log gives the record (:class:`app.display.presenter.FrameLog`)."""

    @property
    def flip_ns(self) -> Any: ...
    @property
    def tick(self) -> Any: ...
    @property
    def aborted(self) -> bool: ...
    @property
    def stop_word(self) -> str: ...

    def __len__(self) -> int: ...
    def stats(self) -> Any: ...


class ScreenLike(Protocol):
    def attrs(self) -> dict[str, Any]: ...


class RunPresenter(Protocol):
    """The seam between a run and its display (:class:`app.display.presenter.Presenter`)."""

    @property
    def screen(self) -> ScreenLike: ...

    def wait_ready(self, auto: bool) -> str: ...
    def countdown(self, seconds: int = 3, auto_fast: bool = False) -> str: ...
    def run_frames(
        self,
        source: Callable[[], State],
        done: Callable[[], bool],
        *,
        paced: bool | None = None,
        clock_ns: Callable[[], int] | None = None,
        refresh_hz: float | None = None,
        after_flip: Callable[[], None] | None = None,
    ) -> FrameLogLike: ...
    def show_score(self, rmse_deg: float, hold_s: float, auto: bool) -> str: ...


@dataclass
class RunResult:
    """What a finished (or aborted) run left behind."""

    path: Path | None
    plan: RunPlan
    complete: bool
    valid: bool
    aborted: bool
    stops: tuple[StopWord, ...]
    rmse_deg: float
    rmse_ss_deg: float
    timing: TimingStats | None
    frame_summary: str = ""
    dropped_frames: int = 0
    faults: list[tuple[float, str, str]] = field(default_factory=list)
    presses: list[float] = field(default_factory=list)
    invalid_reason: str = ""
    realtime: dict[str, str] = field(default_factory=dict)
    wall_s: float = 0.0
    #: CPU time the hypervisor took from this machine during the run (ms, NaN: unknown)
    steal_ms: float = math.nan

    @property
    def stop_word(self) -> str:
        """The stop words as the record's ``stop_reason`` writes them (``""``: none)."""
        return ",".join(self.stops)


def record_path(out_dir: Path, stem: str) -> Path:
    """A final name under ``out_dir`` that neither exists nor has a partial file."""
    for n in range(1, 10_000):
        name = stem if n == 1 else f"{stem}_{n}"
        final = out_dir / f"{name}{FINAL_SUFFIX}"
        taken = (final, out_dir / f"{name}{PARTIAL_SUFFIX}", creating_name(final), lock_name(final))
        if not any(p.exists() for p in taken):
            return final
    raise UserError(f"{out_dir}: too many records named {stem}*")


def _start_attrs(
    plan: RunPlan, exp: ExperimentConfig, lab: LabConfig, opts: RunOptions
) -> dict[str, Any]:
    geom = geometry_from_lab(lab)
    return {
        "participant": plan.participant,
        "display": plan.display,
        "case": plan.case,
        "G": float(plan.G),
        "realization": int(plan.realization),
        "run_in_s": float(plan.run_in_s),
        "M_s": float(exp.M_s),
        "measurement_s": float(exp.measurement_s),
        "steady_state_s": float(exp.steady_state_s),
        "rate_hz": int(lab.loop.rate_hz),
        "run_index": int(plan.run_index),
        "session": plan.session,
        "training": bool(plan.training),
        "complete": False,
        "valid": False,
        "rmse_deg": math.nan,
        "seed": int(plan.seed),
        "stick": opts.stick,
        "mode": "fast" if opts.fast else "realtime",
        "gain_on": exp.gain_on,
        "config_yaml": dump_yaml({"experiment": exp, "lab": lab}),
        "software_version": __version__,
        "python_version": platform.python_version(),
        "host": platform.node(),
        "start_time_utc": datetime.now(UTC).isoformat(timespec="microseconds"),
        **geom.to_attrs(),
    }


class _Caught(list[StopWord]):
    """The stop words of the signals caught so far, and the handlers they replaced."""

    old: dict[int, Any]

    @contextmanager
    def as_before(self) -> Iterator[None]:
        """The handlers from before the run, for a wait on the experimenter (Ctrl-C at the
        ready screen quits as it always did)."""
        mine = {s: signal.signal(s, h) for s, h in self.old.items()}
        try:
            yield
        finally:
            for s, h in mine.items():
                signal.signal(s, h)


@contextmanager
def _stop_on_signals(stop: Callable[[], None]) -> Iterator[_Caught]:
    """SIGINT, SIGTERM and SIGHUP (terminal closed) end the run cleanly (record kept, incomplete)."""
    caught = _Caught()

    def handler(signum: int, _frame: object) -> None:
        caught.append(StopWord(signal.Signals(signum).name))
        stop()

    caught.old = {
        s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
    }
    try:
        yield caught
    finally:
        for s, h in caught.old.items():
            signal.signal(s, h)


def _disk_full(final: Path) -> UserError:
    return UserError(
        f"{final.parent}: disk full while recording; everything written so "
        f"far is kept in {final.name[: -len(FINAL_SUFFIX)]}{PARTIAL_SUFFIX} "
        "(free space, then `trackexp recover` it)"
    )


#: faults that end the record where they happen: the reason above all others
_FAILURES = {
    "loop_failed": "loop failure",
    "loop_died": "loop failure",
    "recorder_overrun": "recording failure",
}
#: faults of the run's own processes (not of the input)
_PROCESS_FAULTS = frozenset({"receiver_died", "receiver_frozen", "sender_died", "sender_frozen"})


def _fault_word(kind: str) -> str:
    if kind.startswith("stall_"):
        return "loop stall"
    if kind in _PROCESS_FAULTS:
        return "process fault"
    return _FAILURES.get(kind, "input fault")


def _show_fault(t: float, kind: str, detail: str) -> None:
    print(f"  {_fault_word(kind)} at t = {t:.3f} s: {kind}: {detail}", file=sys.stderr, flush=True)


#: the ring's event codes as the markers name them
_EVENT_KINDS = {EV_PRESS: "press", EV_RELEASE: "release", EV_FAULT: "fault"}


def _recorder(
    writer: RecordWriter,
    ring: StateRing,
    exp: ExperimentConfig,
    lab: LabConfig,
    plan: RunPlan,
    opts: RunOptions,
) -> Recorder:
    return Recorder(
        writer,
        ring,
        exp.measurement_s,
        lab.loop.flush_interval_s,
        exp.steady_state_s,
        on_fault=_show_fault,
        markers=RunMarkers(opts.markers, plan, _EVENT_KINDS) if opts.markers is not None else None,
        stall=lab.stall_limits,
        rate_hz=lab.loop.rate_hz,
    )


def _abandon(writer: RecordWriter) -> None:
    """Leave the partial file for ``trackexp recover``, even if closing it fails too."""
    try:
        writer.abandon()
    except (OSError, RuntimeError, RecordError):
        pass


def _disk_outcome(result: RunResult, reserve_used: bool) -> None:
    """Say what a full disk did: stopped the run (an error), or only used the reserve."""
    if StopWord.DISK_FULL in result.stops:
        raise _disk_filled_up(result)
    if reserve_used:
        print(
            f"note: the disk filled up during the run; the space reserved for {result.path} "
            "covered it, so nothing was lost. Free some space before the next run.",
            file=sys.stderr,
            flush=True,
        )


def _disk_filled_up(result: RunResult) -> UserError:
    n = result.timing.ticks if result.timing else 0
    return UserError(
        f"{result.path}: the disk filled up during the run, so it was stopped "
        f"({n} ticks recorded); everything recorded is kept in this record, marked "
        "incomplete. Free some space before the next run."
    )


def execute_run(
    plan: RunPlan,
    exp: ExperimentConfig,
    lab: LabConfig,
    out_dir: Path,
    opts: RunOptions,
    presenter: RunPresenter | None = None,
    stem: str | None = None,
    extra_attrs: dict[str, Any] | None = None,
) -> RunResult:
    """Run one tracking run and record it.

    Parameters
    ----------
    plan : RunPlan
    exp, lab : configuration
    out_dir : pathlib.Path
        The record goes here (created if missing); an existing file is never overwritten.
    opts : RunOptions
    presenter : RunPresenter, optional
        Shows ready screen, countdown, the run and the score; None runs headless.
    stem : str, optional
        File name without suffix (default from the plan).

    Returns
    -------
    RunResult
        ``path`` is None when the run was aborted at the ready screen (nothing recorded).
    """
    if plan.realization not in exp.forcing.realizations:
        raise UserError(
            f"realization {plan.realization}: expected one of {sorted(exp.forcing.realizations)}"
        )
    try:  # fail here, with a clear message, rather than inside the loop process
        build_forcing(exp, plan.realization, plan.run_in_s)
    except ValueError as exc:
        raise UserError(f"run {plan.case} realization {plan.realization}: {exc}") from None
    prepare_out_dir(out_dir)
    # the name is reserved (and locked) until the record has its final name: no other run
    # takes it, and no recover / resume touches the partial while this run writes it
    name_lock = reserve_record(out_dir, stem or plan.file_stem())
    try:
        final = name_lock.final
        attrs = _start_attrs(plan, exp, lab, opts) | (extra_attrs or {})
        if presenter is not None:
            attrs |= presenter.screen.attrs()
        driver: RunDriver
        if opts.fast:
            driver = VirtualClockDriver(
                exp, lab, plan, opts.stick, opts.fast_frame_hz, presenter is not None
            )
        else:
            driver = ProcessDriver(exp, lab, plan, opts.stick)
        # the display and recorder threads get what priority they may (rt_main_nice)
        prio: AbstractContextManager[dict[str, str]] = (
            nullcontext({})
            if opts.fast
            else main_priority(lab.realtime.main_nice, lab.realtime.slice_us)
        )
        try:
            # from the first child process to the last: a signal at any moment ends the
            # run cleanly (start-up, countdown, run, finish)
            with prio as prio_report, _stop_on_signals(driver.stop) as caught:
                attrs |= {f"rt_{k}": v for k, v in prio_report.items()}
                return _phases(plan, exp, lab, final, attrs, opts, presenter, driver, caught)
        finally:
            driver.close()
    finally:
        name_lock.release()


@dataclass(frozen=True)
class RunOutcome:
    """How a run ended, handed to :func:`_finish` to complete its record."""

    plan: RunPlan
    writer: RecordWriter
    rec: Recorder
    n_ticks: int
    period_ns: int
    aborted: bool
    stops: tuple[StopWord, ...]
    frame_log: FrameLogLike | None
    realtime: dict[str, str]
    t0: float
    overruns: int
    #: reads of the stick's shared sample that gave "no sample" (the writer half-way)
    torn_reads: int = 0
    #: CPU time the hypervisor took from this machine during the run (ms, NaN: unknown)
    steal_ms: float = math.nan
    #: the input device's account of the run (``sim_*`` of a simulated participant)
    device: dict[str, float | str] = field(default_factory=dict)


def _phases(
    plan: RunPlan,
    exp: ExperimentConfig,
    lab: LabConfig,
    final: Path,
    attrs: dict[str, Any],
    opts: RunOptions,
    presenter: RunPresenter | None,
    driver: RunDriver,
    caught: _Caught,
) -> RunResult:
    """Ready, countdown, run, score: the one sequence of every run."""
    t0 = time.monotonic()
    waits = driver.real_time

    def not_started(word: StopWord) -> RunResult:
        driver.stop()
        return RunResult(None, plan, False, False, True, (word,), math.nan, math.nan, None)

    driver.prepare()
    if "notice" in driver.realtime_report:  # no real-time priority: said once, plainly
        print(driver.realtime_report["notice"], file=sys.stderr, flush=True)
    if caught:
        return not_started(caught[0])
    # -- ready, countdown
    if presenter is not None:
        auto = opts.auto or not waits
        with caught.as_before() if not auto else nullcontext():
            word = presenter.wait_ready(auto)
        if caught:
            return not_started(caught[0])
        if word in ("abort", "quit", "skip"):
            return not_started(StopWord(word))
        word = presenter.countdown(3, auto_fast=not waits)
        if caught:
            return not_started(caught[0])
        if word in ("abort", "quit"):
            return not_started(StopWord(word))
    # -- run
    attrs = attrs | {f"rt_{k}": v for k, v in driver.realtime_report.items()}
    writer: RecordWriter | None = RecordWriter(
        final, attrs, expected_ticks=task_spec(exp, lab, plan).n_ticks
    )
    assert writer is not None
    try:
        rec = _recorder(writer, driver.ring, exp, lab, plan, opts)
        stops: list[StopWord] = []
        frame_log: FrameLogLike | None = None
        steal = math.nan
        try:
            with (
                driver.gc_paused(),
                _watching(opts, rec, presenter),
                _on_display_lost(presenter, driver, writer),
            ):
                steal0 = steal_ms()
                driver.go(rec, writer)
                if presenter is not None:
                    frame_log = presenter.run_frames(
                        driver.newest, driver.finished, **driver.frame_options()
                    )
                    if frame_log.aborted:
                        stops.append(StopWord(frame_log.stop_word))
                        driver.stop()
                driver.wait()
                driver.end()  # inside the watch: it shows the run's final totals
                steal = steal_ms() - steal0
                rec.drain()  # everything the loop published, before deciding how the run ended
        except Exception as exc:
            _abandon(writer)
            writer = None
            if is_disk_full(exc):
                raise _disk_full(final) from None
            raise
        n_ticks = task_spec(exp, lab, plan).n_ticks
        if driver.error:
            # at the tick that failed: the one after the last recorded
            last = rec.last_tick
            t_fail = float(last["t"]) + driver.period_ns * 1e-9 if last is not None else math.nan
            rec.add_faults([t_fail], [driver.error_kind], [driver.error])
            stops.append(StopWord.ERROR)
        if rec.overrun:
            stops.append(StopWord.RECORDER_OVERRUN)
        if writer.disk_full and rec.ticks < n_ticks:  # stopped for the disk, not only warned
            stops = [StopWord.DISK_FULL]
        outcome = RunOutcome(
            plan=plan,
            writer=writer,
            rec=rec,
            n_ticks=task_spec(exp, lab, plan).n_ticks,
            period_ns=driver.period_ns,
            aborted=bool(caught) or bool(stops) or bool(driver.error),
            stops=tuple(stops or caught),
            frame_log=frame_log,
            realtime=driver.realtime_report,
            t0=t0,
            overruns=driver.overruns,
            torn_reads=driver.torn_reads,
            steal_ms=steal,
            device=driver.device_report,
        )
        result = _finish(outcome)
        reserve_used, writer = writer.reserve_used, None
    finally:
        if writer is not None:
            _abandon(writer)
    _disk_outcome(result, reserve_used)
    # -- score
    if presenter is not None:
        presenter.show_score(
            result.rmse_deg, lab.screen.score_hold_s if waits else 0.0, opts.auto or not waits
        )
    return result


@contextmanager
def _on_display_lost(
    presenter: RunPresenter | None, driver: RunDriver, writer: RecordWriter
) -> Iterator[None]:
    """If the display's X connection dies, stop the loop and leave a clean partial record.

    The process ends right after (Xlib's rule); what is recorded stays in the ``.partial``
    for ``trackexp recover`` or session resume, the ring is unlinked.
    """
    callbacks = getattr(getattr(presenter, "screen", None), "on_lost", None)
    if callbacks is None:
        yield
        return

    def lost() -> None:
        driver.abandon()
        _abandon(writer)
        print(
            f"trackexp: the record so far is kept in {writer.partial}; "
            "`trackexp recover` it (a session resume does it too)",
            file=sys.stderr,
            flush=True,
        )

    callbacks.append(lost)
    try:
        yield
    finally:
        callbacks.remove(lost)


def _finish(o: RunOutcome) -> RunResult:
    rec = o.rec
    rec.drain()
    timing = rec.timing_stats(o.period_ns)
    frame_summary = ""
    dropped = 0
    final_attrs: dict[str, Any] = {}
    if o.frame_log is not None and len(o.frame_log):
        rec.add_frames(o.frame_log.flip_ns, o.frame_log.tick)
        fs = o.frame_log.stats()
        frame_summary = fs.summary()
        dropped = int(fs.to_attrs().get("frames_dropped", 0))
        final_attrs.update(
            {
                f"frames_{k}" if not k.startswith("frames") else k: v
                for k, v in fs.to_attrs().items()
            }
        )
    input_faults = [f for f in rec.faults if f[1] not in _BENIGN_FAULTS]
    complete = rec.ticks == o.n_ticks and not o.aborted
    reason = ""
    if input_faults:
        # a failed loop is the reason above all others (its record ends there)
        failures = [f for f in input_faults if f[1] in _FAILURES]
        first = (failures or input_faults)[0]
        reason = f"{_fault_word(first[1])} at t={first[0]:.3f} s: {first[1]} ({first[2]})"
    valid = not input_faults
    if rec.markers is not None:
        final_attrs.update(rec.markers.finish({"complete": int(complete), "valid": int(valid)}))
    final_attrs.update(
        complete=complete,
        valid=valid,
        invalid_reason=reason,
        rmse_deg=rec.rmse_deg,
        rmse_ss_deg=rec.rmse_ss_deg,
        ticks=rec.ticks,
        ticks_planned=o.n_ticks,
        missed_ticks=int(timing.missed),
        late_period_ticks=int(timing.late_period),
        lateness_median_us=timing.lateness_median_us,
        lateness_p99_us=timing.lateness_p99_us,
        lateness_max_us=timing.lateness_max_us,
        work_p99_us=timing.work_p99_us,
        n_faults=len(rec.faults),
        aborted=o.aborted,
        stop_reason=",".join(o.stops),
        end_time_utc=datetime.now(UTC).isoformat(timespec="microseconds"),
        overruns=o.overruns,
        input_torn_reads=o.torn_reads,
        steal_ms=o.steal_ms,
        disk_reserve_used=o.writer.reserve_used,
        **{f"rt_{k}": v for k, v in o.realtime.items()},
        **o.device,
    )
    path = o.writer.finish(final_attrs)
    return RunResult(
        path=path,
        plan=o.plan,
        complete=complete,
        valid=valid,
        aborted=o.aborted,
        stops=o.stops,
        rmse_deg=rec.rmse_deg,
        rmse_ss_deg=rec.rmse_ss_deg,
        timing=timing,
        frame_summary=frame_summary,
        dropped_frames=dropped,
        faults=list(rec.faults),
        presses=list(rec.presses),
        invalid_reason=reason,
        realtime=o.realtime,
        wall_s=time.monotonic() - o.t0,
        steal_ms=o.steal_ms,
    )
