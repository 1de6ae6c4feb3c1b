"""The lab file: what differs between rigs (loop rate, screen, stick, real-time settings)."""

from __future__ import annotations

from dataclasses import field
from typing import Annotated, Literal

from pydantic import ConfigDict, Field, model_validator
from pydantic.dataclasses import dataclass

#: allow_inf_nan=False: .inf / .nan are refused everywhere; every number has a finite range
_STRICT = ConfigDict(extra="forbid", allow_inf_nan=False)
Positive = Annotated[float, Field(gt=0)]
Color = tuple[
    Annotated[int, Field(ge=0, le=255)],
    Annotated[int, Field(ge=0, le=255)],
    Annotated[int, Field(ge=0, le=255)],
]


@dataclass(frozen=True, config=_STRICT)
class LoopConfig:
    rate_hz: Annotated[int, Field(ge=10, le=1000)] = 100
    #: without SCHED_FIFO: sleep until this long before the deadline, then spin. Why short:
    #: a loop that runs longer than its slice (realtime.slice_us) on waking is preempted at
    #: the next scheduler tick and waits for another program's whole slice; with a timer
    #: slack of 1 ns the sleep ends within tens of microseconds (docs/realtime.md).
    #: At most a tenth of the period is used, and the prepare lead is cut to it
    spin_margin_us: Annotated[int, Field(ge=0, le=20_000)] = 50
    #: without SCHED_FIFO: a sleep longer than this ends in a second sleep this long, so
    #: the wake-up for the deadline follows a short sleep. Why: beside busy programs a
    #: loop woken from a whole period's sleep was often not let onto the CPU until the
    #: next scheduler tick, one woken from a 2 ms sleep seldom (docs/realtime.md); 0: one sleep
    nap_us: Annotated[int, Field(ge=0, le=20_000)] = 2000
    #: a tick later than this many periods is not caught up but counted as missed
    max_catchup_ticks: Annotated[int, Field(ge=1, le=1000)] = 3
    #: the recorder flushes at least this often (at most one second may be lost: docs/methods/experiment.md)
    flush_interval_s: Annotated[float, Field(gt=0, le=1.0)] = 0.5
    #: sys.setswitchinterval of the loop process: how long a thread may hold the GIL
    #: while the loop waits for it (matters only while the process has other threads)
    switch_interval_us: Annotated[float, Field(ge=10, le=100_000)] = 200.0
    #: the part of a tick that needs no input (forcing, CE coefficients) runs this long
    #: before the deadline, which also warms the caches for the tick; 0: after the wake-up
    prepare_lead_us: Annotated[int, Field(ge=0, le=5_000)] = 500
    #: while spinning for the deadline, run the tick's arithmetic on what it would read,
    #: written nowhere, until 20 us before it. Why: measured on a virtual machine, Python
    #: code that follows a plain clock-reading spin runs at half speed (a fixed piece of
    #: work: 34 us against 17 us when the spin ran Python work), so the tick after a plain
    #: spin takes about twice its time (docs/realtime.md)
    spin_rehearsal: bool = True
    #: spin through the whole period instead of sleeping first. Why: on a virtual machine
    #: a CPU that sleeps is given away, and waking it again can take milliseconds.
    #: "auto": when the loop has a CPU to itself and is not under SCHED_FIFO (where
    #: spinning would starve the kernel's own work on that CPU); since only a FIFO loop
    #: is held to a CPU of its own, "auto" does not spin (docs/realtime.md)
    spin_whole_period: Literal["auto", "always", "never"] = "auto"
    #: seconds of ticks the shared ring holds: how long the main process (display,
    #: recorder) may stall before the record loses ticks (then the run ends, invalid)
    ring_s: Annotated[float, Field(ge=1, le=600)] = 30.0


@dataclass(frozen=True, config=_STRICT)
class ScreenConfig:
    mode: Literal["offscreen", "window", "fullscreen", "none"] = "offscreen"
    monitor: Annotated[int, Field(ge=0, le=63)] = 0
    vsync: bool = True
    width_px: Annotated[int, Field(ge=64, le=16384)] = 1920
    height_px: Annotated[int, Field(ge=64, le=16384)] = 1080
    #: scale: either px_per_deg, or the screen's width in mm plus mm per degree;
    #: neither: 80 px/deg (the display's default, see app.display.geometry)
    px_per_deg: Annotated[float, Field(gt=0, le=1000)] | None = None
    width_mm: Annotated[float, Field(gt=0, le=10_000)] | None = None
    mm_per_deg: Annotated[float, Field(gt=0, le=1000)] | None = None
    target_size_px: Annotated[int, Field(ge=2, le=4096)] = 64
    follower_size_px: Annotated[int, Field(ge=1, le=4096)] = 40
    target_color: Color = (255, 255, 255)
    follower_color: Color = (0, 200, 0)
    background: Color = (20, 20, 20)
    #: +1: a stick deflection to the right moves the green square right (a decision: docs/methods/experiment.md)
    sign: Literal[1, -1] = 1
    #: nominal refresh when the driver does not report one (offscreen)
    refresh_hz: Annotated[float, Field(ge=10, le=500)] = 60.0
    #: seconds the score stays up after a run when nobody presses a key (auto mode)
    score_hold_s: Annotated[float, Field(ge=0, le=3600)] = 2.0

    @model_validator(mode="after")
    def _scale(self) -> ScreenConfig:
        if (self.width_mm is None) != (self.mm_per_deg is None):
            raise ValueError("width_mm and mm_per_deg go together: give both or neither")
        if self.px_per_deg is not None and self.width_mm is not None:
            raise ValueError("give either px_per_deg or width_mm + mm_per_deg, not both")
        if self.target_size_px <= self.follower_size_px:
            raise ValueError(
                f"target_size_px ({self.target_size_px}) must be larger than "
                f"follower_size_px ({self.follower_size_px}): the green square sits inside"
            )
        return self


@dataclass(frozen=True, config=_STRICT)
class CanConfig:
    profile: str = "j1939-bjm1"
    interface: str = "virtual"
    channel: str = "trackexp"
    bitrate: Annotated[int, Field(gt=0, le=10_000_000)] | None = None
    stick_sa: Annotated[int, Field(ge=0, le=253)] = 0x33
    button_sa: Annotated[int, Field(ge=0, le=253)] = 0x34


@dataclass(frozen=True, config=_STRICT)
class StickConfig:
    source: Literal["sim", "can"] = "sim"
    #: the simulated stick travels the CAN encode/decode path on a virtual bus
    sim_via_can: bool = True
    device_rate_hz: Annotated[float, Field(ge=1, le=2000)] = 100.0
    #: silent for more than this many device periods -> stale fault
    stale_periods: Annotated[int, Field(ge=1, le=1000)] = 5
    stale_value: Literal["neutral", "hold"] = "neutral"
    #: CAN input: "process" runs the receiver in a process of its own and the loop reads
    #: shared memory; "thread" runs a receive thread in the loop process; "poll" reads the
    #: bus inside the tick without blocking (no thread, but the decode joins the tick's
    #: work). scripts/bench_loop.py --part designs measures each (README: the loop's design)
    can_receive: Literal["poll", "thread", "process"] = "process"
    #: the simulated stick (pilot and CAN sender): a process of its own, as a real device
    #: is, or in the loop process (the pilot then steps inside the tick, the sender a thread)
    sim_sender: Literal["thread", "process"] = "process"
    can: CanConfig = field(default_factory=CanConfig)


@dataclass(frozen=True, config=_STRICT)
class ButtonConfig:
    """The detection button (whatever device it is on)."""

    #: edges within this long of each other are one press or release (switch bounce); a
    #: button still changing after it is a ``button_bounce`` fault. 0: no debouncing
    debounce_ms: Annotated[float, Field(ge=0, le=1000)] = 20.0


@dataclass(frozen=True, config=_STRICT)
class RealtimeConfig:
    """Real-time settings of the loop process; each reports whether it applied."""

    #: "auto": SCHED_FIFO for the loop process when this user may use it (root,
    #: CAP_SYS_NICE or an rtprio limit), plain scheduling otherwise (said on the terminal
    #: and in the record); true: ask for it and report when refused; false: never
    sched_fifo: bool | Literal["auto"] = "auto"
    fifo_priority: Annotated[int, Field(ge=1, le=99)] = 50
    #: under SCHED_FIFO the loop sleeps until this long before each deadline, then spins
    #: (the way cyclictest waits): a FIFO sleep wakes within tens of microseconds, and
    #: nothing of normal priority preempts the spin (loop.spin_margin_us without FIFO)
    fifo_spin_us: Annotated[int, Field(ge=0, le=5_000)] = 300
    #: under SCHED_FIFO the margin grows up to this (and a quarter of the period) after
    #: sleeps that woke late, as an idle virtual CPU does; 0: a fixed margin
    fifo_spin_max_us: Annotated[int, Field(ge=0, le=50_000)] = 2500
    #: under SCHED_FIFO the loop spins on its CPU for 150 ms before tick 0, finds where in
    #: each millisecond the CPU is interrupted (a virtual machine's host does so every
    #: 1 ms), and starts the deadlines' grid in the widest quiet stretch between
    #: (app.loop.interference); the grid stays exact, only its start is chosen
    deadline_phase: bool = True
    cpu_affinity: Annotated[
        tuple[Annotated[int, Field(ge=0, le=4095)], ...], Field(max_length=4096)
    ] = ()
    cpu_dma_latency: bool = False
    lock_memory: bool = False
    #: during a real-time run with SCHED_FIFO the loop process has a CPU to itself (the
    #: last one allowed, or ``cpu_affinity``) and trackexp's other processes keep off it.
    #: Without SCHED_FIFO nothing is kept off a CPU and the loop may run on any: measured
    #: better, idle and under load (docs/realtime.md)
    isolate_loop_cpu: bool = True
    #: nice value asked for the main process's display and recorder threads during a
    #: real-time run (best effort: lowering it needs root, CAP_SYS_NICE or RLIMIT_NICE)
    main_nice: Annotated[int, Field(ge=-20, le=0)] = -10
    #: without SCHED_FIFO: the time slice the loop asks of the fair scheduler (EEVDF,
    #: Linux >= 6.12; no privilege needed): a short one lets it preempt a CPU hog on
    #: waking; 0: the kernel's default
    slice_us: Annotated[int, Field(ge=0, le=100_000)] = 100
    #: the loop thread's timer slack (prctl PR_SET_TIMERSLACK; no privilege needed). Why:
    #: Linux lets a normal task's sleep end up to 50 us late by default, to batch
    #: wake-ups; 1 ns asks for none (SCHED_FIFO tasks get none anyway). 0: the default
    timerslack_ns: Annotated[int, Field(ge=0, le=10_000_000)] = 1
    #: without SCHED_FIFO: the loop process starts a session of its own (setsid; no
    #: privilege needed). Why: where Linux groups the fair scheduler's tasks by session
    #: (autogroup), the loop then competes as a group of its own instead of sharing its
    #: session's share with every program started from the same terminal
    own_autogroup: bool = True


@dataclass(frozen=True, config=_STRICT)
class TimingLimits:
    """Pass/fail limits of ``trackexp timing-check``."""

    p99_lateness_us: Annotated[float, Field(gt=0, le=1e6)] = 1000.0
    max_lateness_ms: Annotated[float, Field(gt=0, le=1e5)] = 20.0
    max_missed_ticks: Annotated[int, Field(ge=0, le=1_000_000_000)] = 0
    max_dropped_frames_pct: Annotated[float, Field(ge=0, le=100)] = 1.0


@dataclass(frozen=True, config=_STRICT)
class StallLimits:
    """Beyond any of these the loop stalled and the run is invalid (``invalid_reason``).

    Decision (the seed is silent): a freeze the participant can see -- half a second
    without a tick, half a second of ticks not served, or a stick sample half a second
    old -- makes the run no longer the experiment the seed describes.
    """

    #: ticks not served in real time (input held, not shown) over the whole run
    max_missed_ticks: Annotated[int, Field(ge=0, le=1_000_000)] = 50
    #: longest time between the wake-ups of two consecutive ticks
    max_gap_s: Annotated[float, Field(gt=0, le=3600)] = 0.5
    #: oldest stick sample a tick may use (valid samples; invalid ones are input faults)
    max_input_age_s: Annotated[float, Field(gt=0, le=3600)] = 0.5


@dataclass(frozen=True, config=_STRICT)
class MonitorRanges:
    """Full scale (+/-) of each strip of the experimenter's monitor window, deg."""

    #: the forcing function's amplitudes (Table 2) add up to 4.2 deg
    ft: Annotated[float, Field(gt=0, le=1000)] = 5.0
    #: y and e overshoot after a transition to DYN2: the participant screen's half-width at
    #: the default scale (1920 px at 80 px/deg)
    y: Annotated[float, Field(gt=0, le=1000)] = 12.0
    e: Annotated[float, Field(gt=0, le=1000)] = 12.0
    #: the stick's maximum deflection
    u: Annotated[float, Field(gt=0, le=1000)] = 15.0


@dataclass(frozen=True, config=_STRICT)
class MonitorConfig:
    """The experimenter's monitor window (``--monitor-window``)."""

    ranges: MonitorRanges = field(default_factory=MonitorRanges)
    #: width of the strip charts' time window, s
    seconds: Annotated[float, Field(gt=0, le=600)] = 10.0


@dataclass(frozen=True, config=_STRICT)
class LabConfig:
    name: str = "default"
    loop: LoopConfig = field(default_factory=LoopConfig)
    screen: ScreenConfig = field(default_factory=ScreenConfig)
    stick: StickConfig = field(default_factory=StickConfig)
    button: ButtonConfig = field(default_factory=ButtonConfig)
    realtime: RealtimeConfig = field(default_factory=RealtimeConfig)
    timing_limits: TimingLimits = field(default_factory=TimingLimits)
    stall_limits: StallLimits = field(default_factory=StallLimits)
    monitor: MonitorConfig = field(default_factory=MonitorConfig)
