"""What a run tells an event sink, and the adapter that turns recorded rows into markers.

Every marker is stamped with a monotonic instant that the record itself stores
(a tick's ``timing/deadline_ns``, an edge's ``events/button_*_recv_ns``, a
fault's receive time), never with the time the marker happened to be sent:
the recorder drains the loop's ring in blocks, up to a tenth of a second late.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Protocol

import numpy as np

__all__ = ["MARKER_KINDS", "EventSink", "RunMarkers", "condition_text"]

#: the markers a run (and a session) sends, in the order they can happen
MARKER_KINDS = (
    "session_start",
    "run_start",
    "measurement_start",
    "press",
    "release",
    "fault",
    "run_end",
)


class EventSink(Protocol):
    """Where markers and (optionally) the loop's state go.

    Times are integer nanoseconds of ``time.monotonic_ns`` (the record's clock);
    the sink converts them to its own clock.
    """

    def marker(self, kind: str, mono_ns: int, text: str) -> None:
        """Send one marker stamped at ``mono_ns``."""
        ...

    def state(self, rows: np.ndarray) -> None:
        """Send a block of the loop's per-tick rows (a no-op unless state streaming is on)."""
        ...

    def attrs(self) -> dict[str, Any]:
        """Attributes for the run's record (stream names, clock offset)."""
        ...


def condition_text(plan: Any) -> str:
    """The run's condition as ``key=value`` words: ``case=P12S1 display=pursuit G=0.5 ...``."""
    parts = {
        "case": plan.case,
        "display": plan.display,
        "G": f"{float(plan.G):g}",
        "realization": int(plan.realization),
        "run_in_s": f"{float(plan.run_in_s):g}",
        "run_index": int(plan.run_index),
        "participant": plan.participant or "-",
        "session": plan.session or "-",
        "training": int(bool(plan.training)),
    }
    return " ".join(f"{k}={v}" for k, v in parts.items())


class RunMarkers:
    """Turns what the recorder drains from the ring into one run's markers.

    Parameters
    ----------
    sink : EventSink
    plan : RunPlan
        The run's condition goes into every marker's text.
    event_kinds : mapping
        The ring's event codes -> ``"press"``, ``"release"``, ``"fault"`` (given by the run,
        so that this module, below the loop in the layers, needs none of the loop's names).
    """

    def __init__(self, sink: EventSink, plan: Any, event_kinds: Mapping[int, str]) -> None:
        self.sink = sink
        self.event_kinds = dict(event_kinds)
        self.condition = condition_text(plan)
        self.started = False
        self.measuring = False
        self.last_deadline_ns: int | None = None
        self.count = 0

    def _send(self, kind: str, mono_ns: int, extra: str = "") -> None:
        text = f"{kind} {self.condition}" + (f" {extra}" if extra else "")
        self.sink.marker(kind, int(mono_ns), text)
        self.count += 1

    def on_drain(self, rows: np.ndarray, events: np.ndarray) -> None:
        """Markers for a block of rows and events, in time order within the block."""
        out: list[tuple[int, str, str]] = []
        if len(rows):
            deadline = rows["timing/deadline_ns"]
            if not self.started:
                self.started = True
                out.append((int(deadline[0]), "run_start", ""))
            if not self.measuring:
                idx = np.flatnonzero(rows["t"] >= 0.0)
                if len(idx):
                    self.measuring = True
                    out.append((int(deadline[idx[0]]), "measurement_start", ""))
            self.last_deadline_ns = int(deadline[-1])
        for ev in events:
            ev_kind = self.event_kinds.get(int(ev["kind"]), "")
            t = f"t={float(ev['t']):.6f}"
            if ev_kind in ("press", "release"):
                out.append((int(ev["recv_ns"]), ev_kind, t))
            elif ev_kind == "fault":
                fault = bytes(ev["fault"]).decode("utf-8", "replace")
                out.append((int(ev["recv_ns"]), "fault", f"{t} kind={fault}"))
        for mono_ns, name, extra in sorted(out, key=lambda x: x[0]):
            self._send(name, mono_ns, extra)
        if len(rows):
            self.sink.state(rows)

    def finish(self, status: Mapping[str, Any]) -> dict[str, Any]:
        """Send ``run_end`` (at the last recorded tick's deadline); the record's attributes."""
        if self.last_deadline_ns is not None:
            words = " ".join(f"{k}={v}" for k, v in status.items())
            self._send("run_end", self.last_deadline_ns, words)
        return {**self.sink.attrs(), "lsl_markers_sent": self.count}
