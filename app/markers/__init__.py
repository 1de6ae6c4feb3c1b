"""Event markers for other recorders (EEG, eye tracking): a small sink interface and LSL.

The run talks to :class:`~app.markers.sink.EventSink` only (through
:class:`~app.markers.sink.RunMarkers`, which the recorder feeds with what it
drains); :mod:`app.markers.lsl` is the one module that imports pylsl.
"""

from app.markers.sink import MARKER_KINDS, EventSink, RunMarkers

__all__ = ["MARKER_KINDS", "EventSink", "RunMarkers"]
