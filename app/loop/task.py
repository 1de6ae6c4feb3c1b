"""The work of one tick: stick -> controlled element -> state row.

Runs unchanged in the real-time loop process and in ``--fast`` mode; all it
knows of the outside is the input seam and the ring it writes to.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from app.dynamics.controlled_element import ControlledElement, StepCoefficients
from app.dynamics.forcing import ForcingFunction
from app.loop.button import ButtonDebouncer
from app.loop.ring import EV_FAULT, EV_PRESS, EV_RELEASE, StateRing
from app.loop.scheduler import Tick
from app.record.layout import Col
from hardware.device import NO_SAMPLE, InputDevice, StickSample

__all__ = ["TaskSpec", "TrackingTask"]


@dataclass(frozen=True)
class TaskSpec:
    """What one run computes, in ticks of the loop clock."""

    rate_hz: int
    run_in_s: float
    measurement_s: float
    max_deflection_deg: float = 15.0
    #: while the stick is invalid (stale, error): "neutral" holds 0, "hold" the last valid value
    invalid_input: str = "neutral"
    #: the newest stick sample older than this on the loop's own clock is a ``stick_stale``
    #: fault (whoever stopped delivering it: device, bus, receiver or sender)
    max_input_age_s: float = math.inf
    #: button edges within this long of each other are one press (see app.loop.button)
    debounce_ms: float = 0.0

    @property
    def run_in_ticks(self) -> int:
        return round(self.run_in_s * self.rate_hz)

    @property
    def n_ticks(self) -> int:
        return self.run_in_ticks + round(self.measurement_s * self.rate_hz)

    def t_of(self, k: int) -> float:
        """Measurement-clock time of tick ``k`` (exact grid; t = 0 starts the window)."""
        return (k - self.run_in_ticks) / self.rate_hz


#: a stick value this far beyond the range (relative) is out of it: the wire's rounding of a
#: full deflection is not
_RANGE_SLACK = 1.0 + 1e-6


def _invalid(s: StickSample) -> StickSample:
    return s if not s.valid else StickSample(s.angle_deg, False, s.device_ts, s.recv_ns, s.seq)


class TrackingTask:
    """Per-tick work of a tracking run.

    Parameters
    ----------
    spec : TaskSpec
    forcing : ForcingFunction
        Evaluated on the measurement clock (degrees).
    ce : ControlledElement
        Starts at rest; advanced with the current tick's parameters.
    device : InputDevice
        Read once per tick, never blocking.
    ring : StateRing
        Where every tick's row and every event go.
    """

    def __init__(
        self,
        spec: TaskSpec,
        forcing: ForcingFunction,
        ce: ControlledElement,
        device: InputDevice,
        ring: StateRing,
    ) -> None:
        self.spec = spec
        self.forcing = forcing
        self.ce = ce
        self.device = device
        self.ring = ring
        self.dt = 1.0 / spec.rate_hz
        self.start_ns = 0
        self.button = 0
        self.held: StickSample = NO_SAMPLE
        self.last_valid_u = 0.0
        age = spec.max_input_age_s
        self._age_limit_ns = round(age * 1e9) if math.isfinite(age) else 2**62
        #: the input is stale now (one fault per stretch)
        self.stale = False
        #: the stick beyond its range now (one fault per stretch)
        self.out_of_range = False
        self.debouncer = ButtonDebouncer(round(spec.debounce_ms * 1e6))
        c = ring.cols
        # the columns a tick writes before and after its deadline, looked up once
        self._before = tuple(
            c[name] for name in (Col.T, Col.FT, Col.KC, Col.WB, Col.TICK, Col.DEADLINE_NS)
        )
        self._after = tuple(
            c[name]
            for name in (Col.U, Col.Y, Col.E, Col.BUTTON, Col.WAKE_NS, Col.MISSED, Col.SEQ,
                         Col.VALID, Col.RECV_NS, Col.AGE_S, Col.ANGLE)
        )  # fmt: skip
        self._work = c[Col.WORK_NS]
        self._prepared: tuple[int, float, float, StepCoefficients] | None = None
        #: what the last tick showed, for :meth:`hand_over`: (t, f_t, y, now_ns)
        self._shown: tuple[float, float, float, int] | None = None

    def meas_time(self, mono_ns: int) -> float:
        """A monotonic time as measurement-clock seconds."""
        return (mono_ns - self.start_ns) * 1e-9 - self.spec.run_in_s

    def _events(self, now_ns: int) -> None:
        ring = self.ring
        edges, bounces = self.debouncer.feed(self.device.drain_edges(), now_ns)
        for b in bounces:
            ring.push_event(
                EV_FAULT,
                self.meas_time(b.recv_ns),
                b.recv_ns,
                fault="button_bounce",
                detail=f"the button changed {b.edges} times in {b.duration_ns * 1e-6:.0f} ms, "
                f"longer than its debounce time of {self.spec.debounce_ms:g} ms",
            )
        for edge in edges:
            self.button = 1 if edge.pressed else 0
            ring.push_event(
                EV_PRESS if edge.pressed else EV_RELEASE,
                self.meas_time(edge.recv_ns),
                edge.recv_ns,
                edge.device_ts,
            )
        for fault in self.device.drain_faults():
            ring.push_event(
                EV_FAULT,
                self.meas_time(fault.recv_ns),
                fault.recv_ns,
                fault=fault.kind,
                detail=fault.detail,
            )

    def prepare(self, k: int, deadline_ns: int) -> None:
        """The part of tick ``k`` that needs no input: done before its deadline.

        The forcing function, the CE's parameters and its step coefficients depend on the
        tick's time alone; in real time the clock runs this just before the deadline
        (:meth:`~app.loop.clock.MonotonicClock.sleep_until`), so after the deadline the
        tick only reads the input and advances. The row is not published until
        :meth:`finish_tick`. The stick is not read here: the sample a tick uses is the
        newest at its wake-up.
        """
        t = self.spec.t_of(k)
        ft = self.forcing.value(t)
        coeffs = self.ce.coefficients(t, self.dt)
        i = self.ring.slot(k)
        col_t, col_ft, col_kc, col_wb, col_tick, col_deadline = self._before
        col_t[i] = t
        col_ft[i] = ft
        col_kc[i] = coeffs.Kc
        col_wb[i] = coeffs.wb
        col_tick[i] = k
        col_deadline[i] = deadline_ns
        self._prepared = (k, t, ft, coeffs)
        self.device.warm()
        # edges and faults so far go into the event ring now rather than after the
        # deadline: their times are their own receive times either way, and the tick
        # takes whatever comes in between (this also warms that path for the tick)
        self._events(deadline_ns)

    def rehearse(self) -> None:
        """The prepared tick's work on the input it holds, kept nowhere.

        The clock calls this over and over while it spins for the deadline
        (:class:`~app.loop.clock.MonotonicClock`, ``rehearse_stop_ns``): what runs after a
        spin that ran Python code runs at about twice the speed of what runs after a
        plain clock-reading spin on a virtual machine, and the code and words the spin
        touched are in the caches for the tick. It reads the tick's state and the CE and
        changes neither. It writes the row's columns into the row's slot, which is not
        published until :meth:`finish_tick` and which the tick writes again. Of the input
        device it asks only :meth:`~hardware.device.InputDevice.rehearse`, which takes no
        input and sends nothing.
        """
        prepared = self._prepared
        if prepared is None:
            return
        self.device.rehearse()
        k, _, ft, coeffs = prepared
        sample = self.held
        u = sample.angle_deg if sample.valid else self.last_valid_u
        lim = self.spec.max_deflection_deg
        if u > lim or u < -lim:
            u = lim if u > lim else -lim
        # the row's slot is not published until finish_tick (prepare writes it too), so the
        # rehearsal may write it: the tick writes every one of these columns again
        self._write_after(self.ring.slot(k), u, self.ce.y, ft, sample.recv_ns, False, sample)
        _ = self.ce.peek(coeffs, u)  # computed, never kept

    def tick(self, tick: Tick, now_ns: int | None = None) -> None:
        """Do tick ``tick.index``: read input, compute, write the row (work time excluded).

        What the display showed goes to the input device in :meth:`hand_over`, after the
        row is published.
        """
        k = tick.index
        prepared = self._prepared
        if prepared is None or prepared[0] != k:  # no time before the deadline, or --fast
            self.prepare(k, tick.deadline_ns)
            prepared = self._prepared
            assert prepared is not None
        _, t, ft, coeffs = prepared
        spec = self.spec
        if tick.missed:
            # not served in real time: no fresh input, the last one is held
            sample = self.held
        else:
            sample = self.device.latest(tick.wake_ns)
            self.held = sample
            self._events(tick.wake_ns)
            # judged here, on the loop's clock: a receiver that stops cannot say it stopped
            since = sample.recv_ns if sample.seq else self.start_ns
            if tick.wake_ns - since > self._age_limit_ns:
                if not self.stale:
                    self._stale_fault(since, tick.wake_ns)
                sample = self.held = _invalid(sample)
            elif self.stale:
                self.stale = False
        if sample.valid:
            u = sample.angle_deg
            lim = spec.max_deflection_deg
            if u > lim or u < -lim:
                # the recorded u is clipped to the stick's range; input/angle_deg keeps the
                # value the device sent
                if u > lim * _RANGE_SLACK or u < -lim * _RANGE_SLACK:
                    if not self.out_of_range and not tick.missed:
                        self._range_fault(sample)
                u = lim if u > lim else -lim
            elif self.out_of_range:
                self.out_of_range = False
            self.last_valid_u = u
        else:
            u = self.last_valid_u if spec.invalid_input == "hold" else 0.0
        y = self.ce.y
        self._write_after(self.ring.slot(k), u, y, ft, tick.wake_ns, tick.missed, sample)
        self.ce.advance(coeffs, u)
        self._shown = (t, ft, y, tick.wake_ns if now_ns is None else now_ns)

    def hand_over(self) -> None:
        """Give the input device what the display showed at the last tick.

        Only a simulated participant uses it (:meth:`~hardware.device.InputDevice.observe`);
        it shapes the next ticks' input, not this tick's row. So the runner calls it after
        :meth:`finish_tick` has published the row, and a tick's work is the time from its
        wake-up to its row, with or without a simulated stick.
        """
        shown = self._shown
        if shown is not None:
            self._shown = None
            self.device.observe(*shown)

    def _write_after(
        self,
        i: int,
        u: float,
        y: float,
        ft: float,
        wake_ns: int,
        missed: bool,
        sample: StickSample,
    ) -> None:
        """The columns of slot ``i`` that a tick writes after its deadline."""
        (
            col_u,
            col_y,
            col_e,
            col_button,
            col_wake,
            col_missed,
            col_seq,
            col_valid,
            col_recv,
            col_age,
            col_angle,
        ) = self._after
        col_u[i] = u
        col_y[i] = y
        col_e[i] = ft - y
        col_button[i] = self.button
        col_wake[i] = wake_ns
        col_missed[i] = missed
        col_seq[i] = sample.seq
        col_valid[i] = sample.valid
        col_recv[i] = sample.recv_ns
        col_age[i] = (wake_ns - sample.recv_ns) * 1e-9 if sample.seq else math.nan
        col_angle[i] = sample.angle_deg

    def _range_fault(self, sample: StickSample) -> None:
        self.out_of_range = True
        lim = self.spec.max_deflection_deg
        self.ring.push_event(
            EV_FAULT,
            self.meas_time(sample.recv_ns),
            sample.recv_ns,
            fault="out_of_range",
            detail=f"stick at {sample.angle_deg:.3f} deg, beyond its range of +/-{lim:g} deg "
            "(u clipped; the device's value is in input/angle_deg)",
        )

    def _stale_fault(self, since_ns: int, now_ns: int) -> None:
        self.stale = True
        lim = self._age_limit_ns
        what = (
            f"no stick sample within {lim * 1e-9:g} s of the start"
            if self.held.seq == 0
            else f"the newest stick sample is older than {lim * 1e-9:g} s"
        )
        self.ring.push_event(
            EV_FAULT,
            self.meas_time(since_ns + lim),  # when it became too old
            now_ns,
            fault="stick_stale",
            detail=f"{what} on the loop's clock (device, bus, receiver or sender stopped)",
        )

    def finish_tick(self, k: int, work_ns: int) -> None:
        """Store the tick's work time and publish the row."""
        self._work[self.ring.slot(k)] = work_ns
        self.ring.publish(k)
