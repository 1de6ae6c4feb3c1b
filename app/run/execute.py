"""One run from start to record: loop (real-time process or ``--fast``), display, recorder.

Real time: the loop runs in its own process (:mod:`app.loop.process`); this
process shows the display in its main thread and records in a thread, both
reading the shared ring. ``--fast``: the very same tick code on a virtual
clock in this process, the recorder drained between ticks.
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
from pathlib import Path
from typing import Any

from app import __version__
from app.config import ExperimentConfig, LabConfig, dump_yaml
from app.errors import RecordError, UserError
from app.loop.clock import VirtualClock
from app.loop.process import LoopProcess
from app.loop.ring import H_STOP, StateRing, remove_orphan_rings
from app.loop.runner import gc_paused, run_ticks
from app.loop.scheduler import Scheduler, TimingStats
from app.record.folders import prepare_out_dir
from app.record.hdf5 import RecordWriter, creating_name, is_disk_full
from app.record.layout import FINAL_SUFFIX, PARTIAL_SUFFIX
from app.record.lock import lock_name, reserve_record
from app.run.build import (
    build_device,
    build_forcing,
    build_task,
    geometry_from_lab,
    loop_builder,
    task_spec,
)
from app.run.plan import RunPlan
from app.run.recorder import Recorder, RecorderThread
from hardware.device import DeviceError

__all__ = ["RunOptions", "RunResult", "execute_run", "record_path"]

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
    #: ``watch(recorder, presenter)``: a context manager around the recording, for a live
    #: view of the recorder's running totals (the session's terminal view); None: nothing
    watch: Callable[[Recorder, Any], AbstractContextManager[Any]] | None = None


def _watching(opts: RunOptions, rec: Recorder, presenter: Any) -> AbstractContextManager[Any]:
    return opts.watch(rec, presenter) if opts.watch is not None else nullcontext()


@dataclass
class RunResult:
    """What a finished (or aborted) run left behind."""

    path: Path | None
    plan: RunPlan
    complete: bool
    valid: bool
    aborted: bool
    stop_word: str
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


@contextmanager
def _stop_on_signals(stop: Callable[[], None]) -> Iterator[list[str]]:
    """SIGINT, SIGTERM and SIGHUP (terminal closed) end the run cleanly (record kept, incomplete)."""
    caught: list[str] = []

    def handler(signum: int, _frame: object) -> None:
        caught.append(signal.Signals(signum).name)
        stop()

    old = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)}
    try:
        yield caught
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def _disk_full(final: Path) -> UserError:
    return UserError(
        f"{final.parent}: disk full while recording; everything written so "
        f"far is kept in {final.name[: -len(FINAL_SUFFIX)]}{PARTIAL_SUFFIX} "
        "(free space, then `trackexp recover` it)"
    )


def _fault_word(kind: str) -> str:
    if kind.startswith("stall_"):
        return "loop stall"
    return "loop failure" if kind in ("tick_failed", "loop_failed") else "input fault"


def _show_fault(t: float, kind: str, detail: str) -> None:
    print(f"  {_fault_word(kind)} at t = {t:.3f} s: {kind}: {detail}", file=sys.stderr, flush=True)


def _recorder(
    writer: RecordWriter, ring: StateRing, exp: ExperimentConfig, lab: LabConfig
) -> Recorder:
    return Recorder(
        writer,
        ring,
        exp.measurement_s,
        lab.loop.flush_interval_s,
        exp.steady_state_s,
        on_fault=_show_fault,
        stall=lab.stall_limits,
    )


def _abandon(writer: RecordWriter) -> None:
    """Leave the partial file for ``trackexp recover``, even if closing it fails too."""
    try:
        writer.abandon()
    except (OSError, RuntimeError, RecordError):
        pass


def _tick_failed(rec: Recorder, exc: BaseException, dt: float) -> str:
    """An exception inside a tick ends the run: a fault at the failing tick, the record kept.

    Returns the run's stop word.
    """
    rec.drain()  # every tick that completed is in the record
    last = rec.last_tick
    t = float(last["t"]) + dt if last is not None else math.nan
    text = f"{type(exc).__name__}: {exc}"
    rec.add_faults([t], ["tick_failed"], [text])
    return "error"


def _disk_outcome(result: RunResult, reserve_used: bool) -> None:
    """Say what a full disk did: stopped the run (an error), or only used the reserve."""
    if result.stop_word == "disk full":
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
    presenter: Any | None = None,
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
    presenter : app.display.presenter.Presenter, optional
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
        if opts.fast:
            return _run_fast(plan, exp, lab, final, attrs, opts, presenter)
        return _run_realtime(plan, exp, lab, final, attrs, opts, presenter)
    finally:
        name_lock.release()


def _ring_capacity(lab: LabConfig, seconds: float) -> int:
    return max(1024, int(lab.loop.rate_hz * seconds))


def _finish(
    plan: RunPlan,
    writer: RecordWriter,
    rec: Recorder,
    n_ticks: int,
    period_ns: int,
    aborted: bool,
    stop_word: str,
    frame_log: Any | None,
    realtime: dict[str, str],
    t0: float,
    extra: dict[str, Any],
) -> RunResult:
    rec.drain()
    timing = rec.timing_stats(period_ns)
    frame_summary = ""
    dropped = 0
    final_attrs: dict[str, Any] = {}
    if frame_log is not None and len(frame_log):
        rec.add_frames(frame_log.flip_ns, frame_log.tick)
        fs = frame_log.stats()
        frame_summary = fs.summary()
        dropped = int(fs.to_attrs().get("frames_dropped", 0))
        final_attrs.update(
            {
                f"frames_{k}" if not k.startswith("frames") else k: v
                for k, v in fs.to_attrs().items()
            }
        )
    input_faults = [f for f in rec.faults if f[1] not in _BENIGN_FAULTS]
    complete = rec.ticks == n_ticks and not aborted
    reason = ""
    if input_faults:
        # a failed loop is the reason above all others (its record ends there)
        failures = [f for f in input_faults if _fault_word(f[1]) == "loop failure"]
        first = (failures or input_faults)[0]
        reason = f"{_fault_word(first[1])} at t={first[0]:.3f} s: {first[1]} ({first[2]})"
    valid = not input_faults
    final_attrs.update(
        complete=complete,
        valid=valid,
        invalid_reason=reason,
        rmse_deg=rec.rmse_deg,
        rmse_ss_deg=rec.rmse_ss_deg,
        ticks=rec.ticks,
        ticks_planned=n_ticks,
        missed_ticks=int(timing.missed),
        late_period_ticks=int(timing.late_period),
        lateness_median_us=timing.lateness_median_us,
        lateness_p99_us=timing.lateness_p99_us,
        lateness_max_us=timing.lateness_max_us,
        work_p99_us=timing.work_p99_us,
        n_faults=len(rec.faults),
        aborted=aborted,
        stop_reason=stop_word,
        end_time_utc=datetime.now(UTC).isoformat(timespec="microseconds"),
        **{f"rt_{k}": v for k, v in realtime.items()},
        **extra,
    )
    path = writer.finish(final_attrs)
    return RunResult(
        path=path,
        plan=plan,
        complete=complete,
        valid=valid,
        aborted=aborted,
        stop_word=stop_word,
        rmse_deg=rec.rmse_deg,
        rmse_ss_deg=rec.rmse_ss_deg,
        timing=timing,
        frame_summary=frame_summary,
        dropped_frames=dropped,
        faults=list(rec.faults),
        presses=list(rec.presses),
        invalid_reason=reason,
        realtime=realtime,
        wall_s=time.monotonic() - t0,
    )


def _run_fast(
    plan: RunPlan,
    exp: ExperimentConfig,
    lab: LabConfig,
    final: Path,
    attrs: dict[str, Any],
    opts: RunOptions,
    presenter: Any | None,
) -> RunResult:
    t0 = time.monotonic()
    spec = task_spec(exp, lab, plan)
    rate = lab.loop.rate_hz
    # drain in big blocks: fewer h5py calls, and a 10 s block still takes well under
    # a second of wall time, so the flush interval holds
    drain_every = rate * 10
    ring = StateRing.local(2 * drain_every)
    try:
        device = build_device(exp, lab, plan, opts.stick, fast=True)
        device.start()
    except DeviceError as exc:
        raise UserError(str(exc)) from None
    try:
        task = build_task(exp, lab, plan, device, ring)
        clock = VirtualClock(time.monotonic_ns())
        sched = Scheduler(clock, rate, lab.loop.max_catchup_ticks)
        writer = RecordWriter(final, attrs, expected_ticks=spec.n_ticks)
        rec = _recorder(writer, ring, exp, lab)
        frame_every = max(1, round(rate / opts.fast_frame_hz)) if presenter is not None else 0
        flips: list[int] = []
        frame_ticks: list[int] = []
        stopped_for_disk: list[int] = []

        def idle(k: int) -> None:
            if (k + 1) % drain_every == 0:
                rec.drain()
                if writer.disk_full and not ring.header[H_STOP]:
                    stopped_for_disk.append(k)
                    ring.header[H_STOP] = 1
            if frame_every and (k + 1) % frame_every == 0:
                row = ring.newest()
                if row is not None:
                    presenter.renderer.draw_run(
                        presenter.screen.surface, plan.display, float(row["ft"]), float(row["y"])
                    )
                    presenter.screen.flip()
                    flips.append(int(row["timing/wake_ns"]))
                    frame_ticks.append(int(row["timing/tick"]))

        device.drain_stale()
        start = clock.now_ns()
        failed = ""
        try:
            with (
                _stop_on_signals(lambda: ring.header.__setitem__(H_STOP, 1)) as caught,
                gc_paused(collect=False),
                _watching(opts, rec, presenter),
            ):
                try:
                    run_ticks(task, sched, start, time.perf_counter_ns, idle, 1)
                except Exception as exc:
                    if is_disk_full(exc):
                        raise
                    failed = _tick_failed(rec, exc, 1.0 / rate)
                rec.drain()
        except (OSError, RuntimeError, RecordError) as exc:
            _abandon(writer)
            if is_disk_full(exc):
                raise _disk_full(final) from None
            raise
        disk_stop = bool(stopped_for_disk)
        aborted = bool(caught) or disk_stop or bool(failed)
        if frame_every:
            rec.add_frames(flips, frame_ticks)
        result = _finish(
            plan,
            writer,
            rec,
            spec.n_ticks,
            sched.period_ns,
            aborted,
            "disk full" if disk_stop else (failed or ",".join(caught)),
            None,
            {},
            t0,
            {"overruns": sched.overruns, "disk_reserve_used": writer.reserve_used},
        )
        _disk_outcome(result, writer.reserve_used)
        if presenter is not None:
            presenter.show_score(result.rmse_deg, 0.0, True)
        return result
    finally:
        device.stop()


@contextmanager
def _on_display_lost(
    presenter: Any | None, lp: Any, thread: RecorderThread, writer: RecordWriter, ring: StateRing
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
        lp.stop()
        thread.stop()
        _abandon(writer)
        ring.close(unlink=True)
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


def _run_realtime(
    plan: RunPlan,
    exp: ExperimentConfig,
    lab: LabConfig,
    final: Path,
    attrs: dict[str, Any],
    opts: RunOptions,
    presenter: Any | None,
) -> RunResult:
    t0 = time.monotonic()
    spec = task_spec(exp, lab, plan)
    remove_orphan_rings()  # blocks of runs that were killed (kill -9, power cut)
    ring = StateRing.create(_ring_capacity(lab, 8.0))
    lp = LoopProcess(loop_builder(exp, lab, plan, opts.stick), ring)
    writer: RecordWriter | None = None
    try:
        try:
            lp.wait_ready()
        except (UserError, RuntimeError):
            lp.join()
            raise
        if presenter is not None:
            word = presenter.wait_ready(opts.auto)
            if word in ("abort", "quit", "skip"):
                lp.stop()
                lp.join()
                return RunResult(None, plan, False, False, True, word, math.nan, math.nan, None)
            word = presenter.countdown(3, auto_fast=False)
            if word in ("abort", "quit"):
                lp.stop()
                lp.join()
                return RunResult(None, plan, False, False, True, word, math.nan, math.nan, None)
        attrs = attrs | {f"rt_{k}": v for k, v in lp.realtime_report.items()}
        writer = RecordWriter(final, attrs, expected_ticks=spec.n_ticks)
        rec = _recorder(writer, ring, exp, lab)
        thread = RecorderThread(rec, 0.1)
        thread.start()
        stop_word = ""
        frame_log = None
        disk_stop = False
        # the main process renders and records: a full collection here would drop frames
        with (
            _stop_on_signals(lp.stop) as caught,
            gc_paused(disable=False),
            _watching(opts, rec, presenter),
            _on_display_lost(presenter, lp, thread, writer, ring),
        ):
            lp.go()
            if presenter is not None:

                def source() -> tuple[int, float, float, float, int] | None:
                    row = ring.newest()
                    if row is None:
                        return None
                    return (
                        int(row["timing/tick"]),
                        float(row["t"]),
                        float(row["ft"]),
                        float(row["y"]),
                        int(row["input/recv_ns"]),
                    )

                frame_log = presenter.run_frames(
                    source,
                    lambda: lp.finished() or thread.error is not None or writer.disk_full,
                )
                disk_stop = writer.disk_full and not lp.finished()
                if frame_log.aborted:
                    stop_word = frame_log.stop_word
                    lp.stop()
            while not lp.finished():
                if thread.error is not None or writer.disk_full:
                    disk_stop = disk_stop or writer.disk_full
                    lp.stop()
                time.sleep(0.02)
        lp.join()
        thread.stop()
        if thread.error is not None:
            exc = thread.error
            _abandon(writer)
            writer = None
            if is_disk_full(exc):
                raise _disk_full(final) from None
            raise exc
        if lp.error:
            rec.drain()
            last = rec.last_tick
            t_fail = float(last["t"]) + 1.0 / lab.loop.rate_hz if last is not None else math.nan
            rec.add_faults([t_fail], ["loop_failed"], [lp.error])
        if disk_stop:
            stop_word = "disk full"
        aborted = bool(caught) or bool(stop_word) or bool(lp.error)
        result = _finish(
            plan,
            writer,
            rec,
            spec.n_ticks,
            1_000_000_000 // lab.loop.rate_hz,
            aborted,
            stop_word or ",".join(caught),
            frame_log,
            lp.realtime_report,
            t0,
            {
                "overruns": int(lp.summary.get("overruns", 0)),
                "disk_reserve_used": writer.reserve_used,
            },
        )
        reserve_used, writer = writer.reserve_used, None
        _disk_outcome(result, reserve_used)
        if presenter is not None:
            presenter.show_score(result.rmse_deg, lab.screen.score_hold_s, opts.auto)
        return result
    finally:
        if lp.proc.is_alive():
            lp.stop()
            lp.join()
        if writer is not None:
            _abandon(writer)
        ring.close(unlink=True)
