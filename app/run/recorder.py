"""Moves the loop's rows and events from the ring into the run's record, in blocks.

Runs outside the loop's tick: in a thread of the main process in real time, in
the loop's idle slot in ``--fast``. Keeps the running sums for the score so
that finishing a run needs no second pass over the data.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Sequence

import numpy as np

from app.config.lab import StallLimits
from app.loop.ring import EV_FAULT, EV_PRESS, EV_RELEASE, RingOverrun, StateRing
from app.loop.scheduler import TimingStats, timing_stats
from app.markers.sink import RunMarkers
from app.record.hdf5 import RecordWriter
from app.record.layout import Col, EventCol

__all__ = ["Recorder"]

#: event kind -> its datasets (time, receive time, device timestamp)
_EDGE_DATASETS = {
    EV_PRESS: (EventCol.PRESS_T, EventCol.PRESS_RECV_NS, EventCol.PRESS_DEVICE_TS),
    EV_RELEASE: (EventCol.RELEASE_T, EventCol.RELEASE_RECV_NS, EventCol.RELEASE_DEVICE_TS),
}


class Recorder:
    """Drains a :class:`StateRing` into a :class:`RecordWriter`.

    Parameters
    ----------
    writer : RecordWriter
    ring : StateRing
    measurement_s : float
        The score (RMSE of e) is taken over ``0 <= t < measurement_s``.
    flush_interval_s : float
        The file is flushed at least this often (a crash loses at most this much).
    on_fault : callable, optional
        Called with ``(t, kind, detail)`` for every fault as it is drained, so the
        experimenter sees it during the run.
    """

    def __init__(
        self,
        writer: RecordWriter,
        ring: StateRing,
        measurement_s: float,
        flush_interval_s: float = 0.5,
        steady_state_s: float = 30.0,
        on_fault: Callable[[float, str, str], None] | None = None,
        markers: RunMarkers | None = None,
        stall: StallLimits | None = None,
        rate_hz: float = 100.0,
    ) -> None:
        self.on_fault = on_fault
        self.rate_hz = rate_hz
        #: set once the recorder fell a whole ring behind: nothing more is recorded, the
        #: run must stop (its record ends at the last tick read whole)
        self.overrun = False
        #: sees every drained block (LSL markers, stamped from the rows' own times)
        self.markers = markers
        self.stall = stall
        self._stalls_seen: set[str] = set()
        self._prev_wake_ns: int | None = None
        self.writer = writer
        self.ring = ring
        self.measurement_s = measurement_s
        self.steady_state_s = steady_state_s
        self.flush_interval_s = flush_interval_s
        self._last_flush = time.monotonic()
        self.ticks = 0
        self.missed = 0
        self._sq = 0.0
        self._n = 0
        self._sq_ss = 0.0
        self._n_ss = 0
        self.presses: list[float] = []
        self.faults: list[tuple[float, str, str]] = []
        self.last_tick: np.void | None = None
        self._lock = threading.Lock()

    def drain(self) -> int:
        """Write everything new in the ring; returns the number of new ticks."""
        with self._lock:
            if self.overrun:
                return 0
            try:
                rows = self.ring.read_new_ticks()
                events = self.ring.read_new_events()
            except RingOverrun as exc:
                self._overrun(str(exc))
                return 0
            if len(rows):
                self.writer.append_ticks(rows)
                self.ticks += len(rows)
                self.missed += int(np.count_nonzero(rows[Col.MISSED]))
                t = rows[Col.T]
                e = rows[Col.E]
                m = (t >= 0) & (t < self.measurement_s)
                self._sq += float(np.dot(e[m], e[m]))
                self._n += int(np.count_nonzero(m))
                ss = (t >= 0) & (t < self.steady_state_s)
                self._sq_ss += float(np.dot(e[ss], e[ss]))
                self._n_ss += int(np.count_nonzero(ss))
                self.last_tick = rows[-1]
                if self.stall is not None:
                    self._check_stall(rows)
            if len(events):
                self._write_events(events)
            if self.markers is not None and (len(rows) or len(events)):
                self.markers.on_drain(rows, events)
            now = time.monotonic()
            if now - self._last_flush >= self.flush_interval_s:
                self.writer.flush()
                self._last_flush = now
            return len(rows)

    def _overrun(self, detail: str) -> None:
        """The ring lapped this reader: a fault at the first lost tick, recording ends."""
        self.overrun = True
        last = self.last_tick
        t = float(last[Col.T]) + 1.0 / self.rate_hz if last is not None else math.nan
        self.add_faults([t], ["recorder_overrun"], [detail + "; the record ends here"])
        self.writer.flush()

    def _check_stall(self, rows: np.ndarray) -> None:
        """A fault at the first tick beyond each stall limit (each kind once per run)."""
        lim = self.stall
        assert lim is not None
        t = rows[Col.T]
        found: list[tuple[float, str, str]] = []
        if "stall_missed_ticks" not in self._stalls_seen and self.missed > lim.max_missed_ticks:
            # the tick at which the count passed the limit
            before = self.missed - int(np.count_nonzero(rows[Col.MISSED]))
            idx = np.flatnonzero(rows[Col.MISSED])[lim.max_missed_ticks - before]
            found.append(
                (
                    float(t[idx]),
                    "stall_missed_ticks",
                    f"more than {lim.max_missed_ticks} ticks not served in real time",
                )
            )
        wake = rows[Col.WAKE_NS].astype(np.int64)
        prev = self._prev_wake_ns
        self._prev_wake_ns = int(wake[-1])
        if "stall_gap" not in self._stalls_seen:
            gaps = np.diff(wake, prepend=wake[0] if prev is None else prev) * 1e-9
            over = np.flatnonzero(gaps > lim.max_gap_s)
            if over.size:
                i = int(over[0])
                found.append(
                    (
                        float(t[i]),
                        "stall_gap",
                        f"no tick for {gaps[i]:.3f} s (limit {lim.max_gap_s:g} s)",
                    )
                )
        if "stall_input_age" not in self._stalls_seen:
            age = rows[Col.AGE_S]
            bad = np.flatnonzero((rows[Col.VALID] != 0) & (age > lim.max_input_age_s))
            if bad.size:
                i = int(bad[0])
                found.append(
                    (
                        float(t[i]),
                        "stall_input_age",
                        f"stick sample {age[i]:.3f} s old (limit {lim.max_input_age_s:g} s)",
                    )
                )
        if found:
            found.sort()
            self._stalls_seen.update(k for _t, k, _d in found)
            self.add_faults([f[0] for f in found], [f[1] for f in found], [f[2] for f in found])

    def _write_events(self, ev: np.ndarray) -> None:
        w = self.writer
        for kind, (t_name, recv_name, ts_name) in _EDGE_DATASETS.items():
            sel = ev[ev["kind"] == kind]
            if len(sel):
                w.append(t_name, sel["t"])
                w.append(recv_name, sel["recv_ns"])
                w.append(ts_name, sel["device_ts"])
                if kind == EV_PRESS:
                    self.presses.extend(float(x) for x in sel["t"])
        faults = ev[ev["kind"] == EV_FAULT]
        if len(faults):
            kinds = [k.decode("utf-8", "replace") for k in faults["fault"]]
            details = [d.decode("utf-8", "replace") for d in faults["detail"]]
            self.add_faults(list(faults["t"]), kinds, details)

    def add_faults(self, t: Sequence[float], kinds: Sequence[str], details: Sequence[str]) -> None:
        """Faults found outside the loop (recorder, display) go in the same list."""
        self.writer.append(EventCol.FAULT_T, np.asarray(t, dtype=float))
        self.writer.append(EventCol.FAULT_KIND, list(kinds))
        self.writer.append(EventCol.FAULT_DETAIL, list(details))
        new = list(zip((float(x) for x in t), kinds, details, strict=True))
        self.faults.extend(new)
        if self.on_fault is not None:
            for fault in new:
                self.on_fault(*fault)

    def add_frames(
        self, flip_ns: np.ndarray | Sequence[int], tick: np.ndarray | Sequence[int]
    ) -> None:
        with self._lock:
            self.writer.append(EventCol.FLIP_NS, np.asarray(flip_ns, dtype=np.int64))
            self.writer.append(EventCol.FRAME_TICK, np.asarray(tick, dtype=np.int64))

    def timing_stats(self, period_ns: int) -> TimingStats:
        """Lateness and work statistics of everything recorded so far.

        Read back from the record rather than kept here, so that a long run
        does not grow this process.
        """
        with self._lock:
            self.writer.flush()
            cols = {
                k: self.writer.read(k)
                for k in (Col.DEADLINE_NS, Col.WAKE_NS, Col.WORK_NS, Col.MISSED)
            }
        return timing_stats(
            cols[Col.DEADLINE_NS], cols[Col.WAKE_NS], cols[Col.WORK_NS], cols[Col.MISSED], period_ns
        )

    @property
    def rmse_deg(self) -> float:
        """RMSE of e over the measurement window so far (the participant's score)."""
        return math.sqrt(self._sq / self._n) if self._n else math.nan

    @property
    def rmse_ss_deg(self) -> float:
        """RMSE of e over the DYN1 steady state ``0 <= t < steady_state_s``."""
        return math.sqrt(self._sq_ss / self._n_ss) if self._n_ss else math.nan


class RecorderThread:
    """Calls :meth:`Recorder.drain` every ``period_s`` until stopped (real-time mode).

    With ``after_flip`` (an event the display sets after each flip), each drain waits for
    the next flip, up to ``flip_wait_s``, and starts right after it. Why: the drain runs in
    the display's process and holds the GIL through its h5py calls; on a busy machine a
    drain that overlapped a frame deadline delayed that flip by milliseconds (a dropped
    frame), while right after a flip the display has most of a refresh period free.
    Without flips (headless) the drain goes ahead after ``flip_wait_s``.
    """

    def __init__(
        self,
        recorder: Recorder,
        period_s: float = 0.1,
        after_flip: threading.Event | None = None,
        flip_wait_s: float = 0.05,
    ) -> None:
        self.recorder = recorder
        self.period_s = period_s
        self.after_flip = after_flip
        self.flip_wait_s = flip_wait_s
        self.error: BaseException | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="trackexp-recorder", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def _run(self) -> None:
        try:
            while not self._stop.wait(self.period_s):
                if self.after_flip is not None:
                    self.after_flip.clear()
                    self.after_flip.wait(self.flip_wait_s)
                self.recorder.drain()
        except BaseException as exc:  # handed to the main thread, which stops the run
            self.error = exc

    def stop(self) -> None:
        self._stop.set()
        self._thread.join()
