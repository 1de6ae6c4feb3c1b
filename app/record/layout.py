"""Names of everything in a run record (docs/reference/data.md). The analysis and external tools rely on them."""

from __future__ import annotations

SCHEMA_VERSION = 1

#: file name suffixes: a run being written has PARTIAL_SUFFIX, a finished one FINAL_SUFFIX
FINAL_SUFFIX = ".h5"
PARTIAL_SUFFIX = ".h5.partial"

#: steady_state_s [s] of a record that stores neither the attribute nor a config_yaml with it
#: (the experiment configuration's default)
DEFAULT_STEADY_STATE_S = 30.0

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
    "input/angle_deg": "f8",  # the sample's angle as the device sent it (u: clipped)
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
    ANGLE = "input/angle_deg"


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


class EventCol:
    """The event and string dataset names (the keys of :data:`EVENT_DATASETS` and
    :data:`STRING_DATASETS`), the counterpart of :class:`Col`."""

    PRESS_T = "events/button_press_t"
    RELEASE_T = "events/button_release_t"
    PRESS_RECV_NS = "events/button_press_recv_ns"
    RELEASE_RECV_NS = "events/button_release_recv_ns"
    PRESS_DEVICE_TS = "events/button_press_device_ts"
    RELEASE_DEVICE_TS = "events/button_release_device_ts"
    FLIP_NS = "frames/flip_ns"
    FRAME_TICK = "frames/tick"
    FAULT_T = "faults/t"
    FAULT_KIND = "faults/kind"
    FAULT_DETAIL = "faults/detail"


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

#: dataset -> (units, description); written as each dataset's ``units`` and
#: ``description`` attributes and listed in DATA.md (``trackexp datadict``)
DATASET_INFO: dict[str, tuple[str, str]] = {
    "t": (
        "s",
        "measurement clock of the tick: 0 at the start of the measurement window, "
        "negative during the run-in",
    ),
    "ft": ("deg", "forcing function (target) f_t"),
    "u": (
        "deg",
        "control input: side-stick roll angle used in the tick, clipped to the "
        "stick's maximum deflection",
    ),
    "y": ("deg", "output of the controlled element"),
    "e": ("deg", "tracking error e = f_t - y"),
    "Kc": ("1/s^2", "gain K_c of the controlled element in the tick (deg/s^2 of y per deg of u)"),
    "wb": ("rad/s", "break frequency w_b of the controlled element in the tick"),
    "button": ("0/1", "detection button state after the tick's edges (1 = pressed)"),
    "timing/tick": ("1", "tick index, 0-based, contiguous"),
    "timing/deadline_ns": (
        "ns",
        "the tick's absolute deadline on the monotonic clock "
        "(CLOCK_MONOTONIC); t refers to this instant",
    ),
    "timing/wake_ns": (
        "ns",
        "when the loop woke for the tick, monotonic clock; lateness is wake_ns - deadline_ns",
    ),
    "timing/work_ns": ("ns", "time spent in the tick's work"),
    "timing/missed": ("0/1", "1: the tick was not served in real time (input held, not shown)"),
    "input/age_s": ("s", "age of the stick sample used by the tick (NaN before the first one)"),
    "input/seq": ("1", "sequence number of the stick sample used (0: none yet)"),
    "input/valid": ("0/1", "1: the stick sample used was valid"),
    "input/recv_ns": ("ns", "monotonic receive time of the stick sample used"),
    "input/angle_deg": (
        "deg",
        "the stick sample's angle as the device sent it, before u is clipped to the stick's "
        "range (beyond it: an out_of_range fault)",
    ),
    "events/button_press_t": (
        "s",
        "every button press, measurement clock (the first one is the detection)",
    ),
    "events/button_release_t": ("s", "every button release, measurement clock"),
    "events/button_press_recv_ns": (
        "ns",
        "monotonic receive time of every press edge (the LSL press marker's instant)",
    ),
    "events/button_release_recv_ns": ("ns", "monotonic receive time of every release edge"),
    "events/button_press_device_ts": (
        "s",
        "the input device's own timestamp of every press "
        "(CAN frame timestamp; NaN for the simulated stick)",
    ),
    "events/button_release_device_ts": ("s", "the input device's own timestamp of every release"),
    "frames/flip_ns": ("ns", "monotonic time of every display flip"),
    "frames/tick": ("1", "the tick each frame showed (-1: none yet)"),
    "faults/t": ("s", "when each fault was detected, measurement clock (NaN: outside the run)"),
    "faults/kind": (
        "",
        "kind of each fault (docs/processes.md): stale, error_value, not_available, bus_off, "
        "stick_stale, out_of_range, button_bounce, receiver_died, receiver_frozen, "
        "sender_died, sender_frozen, loop_failed, loop_died, recorder_overrun, stall_*, "
        "recovered ...",
    ),
    "faults/detail": ("", "human-readable detail of each fault"),
}

#: attribute of "/" -> (units, description); a name ending in "*" stands for a family
ATTR_INFO: dict[str, tuple[str, str]] = {
    "schema_version": ("1", "version of this layout"),
    "participant": ("", "participant id (empty outside a session)"),
    "display": ("", "compensatory or pursuit"),
    "case": ("", "condition name (Table 7): C1, C12S1 ... P12F2"),
    "G": ("1/s", "transition rate of the sigmoid; 0 = DYN1, no transition"),
    "realization": ("1", "forcing function realization (Table 6; 6 = training)"),
    "run_in_s": ("s", "run-in before the measurement window"),
    "M_s": ("s", "centre of the transition, measurement clock"),
    "measurement_s": ("s", "length of the measurement window"),
    "rate_hz": ("Hz", "loop rate"),
    "run_index": (
        "1",
        "1-based position in the participant's run table for the display; 0 outside a session",
    ),
    "session": ("", "session id (empty outside a session)"),
    "session_order": ("1", "1-based position of the run in the whole session (both displays)"),
    "attempt": ("1", "attempt number of this run in the session (>1: a repetition)"),
    "training_number": ("1", "number of the training run on its display"),
    "table_hash": ("", "hash of the session's run tables"),
    "training": ("bool", "a training run"),
    "complete": ("bool", "every planned tick was recorded"),
    "valid": ("bool", "no fault of the input, the loop or the run's processes during the run"),
    "invalid_reason": (
        "",
        "why valid is false: the first fault, or one that ended the record (loop failure, "
        "recorder_overrun)",
    ),
    "rmse_deg": ("deg", "RMSE of e over the measurement window (the participant's score)"),
    "rmse_ss_deg": ("deg", "RMSE of e over the DYN1 steady state 0 <= t < steady_state_s"),
    "steady_state_s": (
        "s",
        "end of the DYN1 steady-state window 0 <= t < steady_state_s (experiment setting); "
        "the analysis takes sigma over it",
    ),
    "seed": ("1", "seed of the simulated pilot"),
    "stick": ("", "input source: sim or can"),
    "mode": ("", "realtime or fast (virtual clock)"),
    "gain_on": ("", "where K_c acts: input (default) or output"),
    "config_yaml": ("", "the full resolved configuration (experiment and lab) as YAML"),
    "software_version": ("", "trackexp version"),
    "python_version": ("", "Python version"),
    "host": ("", "host name"),
    "start_time_utc": ("", "start time, UTC ISO 8601"),
    "end_time_utc": ("", "end time, UTC ISO 8601"),
    "ticks": ("1", "ticks recorded"),
    "ticks_planned": ("1", "ticks planned"),
    "missed_ticks": ("1", "ticks not served in real time"),
    "late_period_ticks": ("1", "ticks woken more than a period late"),
    "lateness_median_us": ("us", "median of wake_ns - deadline_ns"),
    "lateness_p99_us": ("us", "99th percentile of wake_ns - deadline_ns"),
    "lateness_max_us": ("us", "maximum of wake_ns - deadline_ns"),
    "work_p99_us": ("us", "99th percentile of the tick's work time"),
    "overruns": ("1", "ticks whose work ran past the next deadline"),
    "input_torn_reads": (
        "1",
        "reads of the stick's shared sample that found no consistent copy within the bounded "
        "tries (the sample held instead)",
    ),
    "steal_ms": (
        "ms",
        "CPU time the hypervisor took from this machine during the run, all CPUs (/proc/stat "
        "steal, 10 ms steps; 0 on a machine of its own, NaN where the kernel does not say)",
    ),
    "n_faults": ("1", "number of entries in faults/"),
    "content_sha256": (
        "",
        "sha256 over every dataset, written at finish (order: docs/integrity.md); verify "
        "reports any edit since",
    ),
    "attrs_sha256": (
        "",
        "sha256 of every other attribute as sorted JSON, written at finish; verify reports "
        "any edit since",
    ),
    "aborted": ("bool", "the run was stopped early"),
    "stop_reason": (
        "",
        "what stopped it (abort, quit, SIGINT, SIGTERM, SIGHUP, disk full, error, "
        "recorder_overrun)",
    ),
    "px_per_deg": ("px/deg", "display scale"),
    "sign": ("1", "+1: a stick deflection to the right moves the follower right"),
    "screen_w": ("px", "screen width"),
    "screen_h": ("px", "screen height"),
    "target_size_px": ("px", "side of the white target square"),
    "follower_size_px": ("px", "side of the green follower square"),
    "background": ("", "background colour"),
    "target_color": ("", "target colour"),
    "follower_color": ("", "follower colour"),
    "text_color": ("", "text colour"),
    "screen_*": ("", "the screen the run was shown on: mode, driver, monitor, refresh_hz, vsync"),
    "frames_*": ("", "display frame statistics (count, dropped, refresh, age of shown samples)"),
    "rt_*": (
        "",
        "real-time settings the loop process got (scheduler, priority, CPU placement, spin)",
    ),
    "sim_*": (
        "",
        "the simulated participant's own account (simulated stick only): sim_detected_s, when "
        "it noticed the change (NaN: never); sim_detect_cues, the cues beyond their thresholds "
        "while that detection's dwell lasted (e, de, rms, y, u, du; docs/realism.md); "
        "sim_reaction_time_s; sim_detection (perceived or scheduled)",
    ),
    "lsl_stream": ("", "name of the LSL marker outlet (present with --lsl)"),
    "lsl_state_stream": ("", "name of the LSL state outlet (present with --lsl-state)"),
    "lsl_source_id": ("", "LSL source_id of the outlets"),
    "lsl_clock_offset_s": (
        "s",
        "LSL clock minus the record's monotonic clock, at the run's end: "
        "lsl_time = ns * 1e-9 + offset",
    ),
    "lsl_clock_offset_open_s": (
        "s",
        "the same offset measured when the outlet opened (used for the stamps)",
    ),
    "lsl_clock_offset_uncertainty_s": ("s", "half the width of the reading bracket of the offset"),
    "lsl_library_version": ("1", "liblsl version (e.g. 116 = 1.16)"),
    "lsl_markers_sent": ("1", "markers this run sent"),
    "recovered": ("bool", "recovered from a .h5.partial after a crash"),
    "recovered_ticks": ("1", "ticks recovered"),
    "recovery_note": ("", "why the record was recovered"),
}


def dataset_info(name: str) -> tuple[str, str]:
    """``(units, description)`` of a dataset; a dataset not in the layout gets empty text."""
    return DATASET_INFO.get(name, ("", ""))
