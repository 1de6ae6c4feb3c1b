"""Names of everything in a run record (SPEC section 5). The analysis and external tools rely on them."""

from __future__ import annotations

SCHEMA_VERSION = 1

#: file name suffixes: a run being written has PARTIAL_SUFFIX, a finished one FINAL_SUFFIX
FINAL_SUFFIX = ".h5"
PARTIAL_SUFFIX = ".h5.partial"

#: per-tick 1-D datasets and their dtypes
TICK_DATASETS: dict[str, str] = {
    "t": "f8",  # s, measurement clock (negative during run-in)
    "ft": "f8",  # deg
    "u": "f8",  # deg
    "y": "f8",  # deg
    "e": "f8",  # deg
    "Kc": "f8",
    "wb": "f8",
    "button": "u1",  # 0/1, state of the detection button after the tick's edges
    "timing/tick": "i8",  # tick index, 0-based, contiguous
    "timing/deadline_ns": "i8",  # absolute deadline, monotonic ns
    "timing/wake_ns": "i8",  # when the loop woke for it
    "timing/work_ns": "i8",  # time spent in the tick's work
    "timing/missed": "u1",  # 1: tick not served in real time (input held, not shown)
    "input/age_s": "f8",  # age of the stick sample used
    "input/seq": "i8",  # its sequence number
    "input/valid": "u1",
    "input/recv_ns": "i8",  # monotonic receive time of the sample used
}


class Col:
    """The per-tick dataset names (the keys of :data:`TICK_DATASETS`) for code that indexes
    rows or columns by them, so that no name is typed twice."""

    T = "t"
    FT = "ft"
    U = "u"
    Y = "y"
    E = "e"
    KC = "Kc"
    WB = "wb"
    BUTTON = "button"
    TICK = "timing/tick"
    DEADLINE_NS = "timing/deadline_ns"
    WAKE_NS = "timing/wake_ns"
    WORK_NS = "timing/work_ns"
    MISSED = "timing/missed"
    AGE_S = "input/age_s"
    SEQ = "input/seq"
    VALID = "input/valid"
    RECV_NS = "input/recv_ns"


#: event datasets (variable length, measurement clock unless stated)
EVENT_DATASETS: dict[str, str] = {
    "events/button_press_t": "f8",
    "events/button_release_t": "f8",
    "events/button_press_recv_ns": "i8",
    "events/button_release_recv_ns": "i8",
    "events/button_press_device_ts": "f8",
    "events/button_release_device_ts": "f8",
    "frames/flip_ns": "i8",
    "frames/tick": "i8",
    "faults/t": "f8",
}
#: variable-length string datasets
STRING_DATASETS = ("faults/kind", "faults/detail")

#: attributes on "/" every record has
REQUIRED_ATTRS = (
    "schema_version",
    "participant",
    "display",
    "case",
    "G",
    "realization",
    "run_in_s",
    "M_s",
    "rate_hz",
    "run_index",
    "session",
    "training",
    "complete",
    "valid",
    "rmse_deg",
    "config_yaml",
    "software_version",
    "start_time_utc",
)
