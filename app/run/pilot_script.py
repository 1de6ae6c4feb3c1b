"""The simulated pilot as a stick script for ``trackexp simstick --script pilot``."""

from __future__ import annotations

import numpy as np

from app.config import ExperimentConfig
from app.loop.clock import VirtualClock
from app.loop.ring import StateRing
from app.loop.runner import run_ticks
from app.loop.scheduler import Scheduler
from app.loop.task import TaskSpec, TrackingTask
from app.record.layout import Col
from app.run.build import build_ce, build_forcing
from app.stick.simulated import SimulatedStick, build_pilot

__all__ = ["PilotScript"]


class PilotScript:
    """The simulated pilot flying its own copy of a run, played back as stick angles.

    A stand-in for the hardware in another process cannot see that process's
    screen, so it flies its own copy of the run (same forcing function,
    controlled element and pilot, same seed) at the sender's rate and plays
    the stick angles and button of that copy; ``value(t)`` takes the time since
    the sender started, which is the run's ``t + run_in``. The copy is flown by
    the run's own tick code (:class:`~app.loop.task.TrackingTask` on a virtual
    clock), so the script and a ``--fast`` run cannot drift apart.
    """

    def __init__(
        self,
        exp: ExperimentConfig,
        *,
        display: str,
        G: float,
        realization: int,
        run_in_s: float,
        rate_hz: float,
        seed: int,
    ) -> None:
        rate = round(rate_hz)
        if rate <= 0 or abs(rate - rate_hz) > 1e-9:
            raise ValueError(f"rate_hz {rate_hz}: expected a positive whole number of Hz")
        spec = TaskSpec(rate, run_in_s, exp.measurement_s, exp.max_deflection_deg)
        # the stick samples every tick: the script is the device, its rate is the sender's
        stick = SimulatedStick(build_pilot(exp, G, realization, rate_hz, seed, display), rate_hz)
        ring = StateRing.local(spec.n_ticks + 1, 64)
        task = TrackingTask(
            spec, build_forcing(exp, realization, run_in_s), build_ce(exp, G), stick, ring
        )
        run_ticks(task, Scheduler(VirtualClock(0), rate), 0, lambda: 0)
        n = spec.n_ticks
        self.rate_hz = rate_hz
        self.angles: np.ndarray = ring.cols[Col.U][:n].copy()
        self.pressed: np.ndarray = ring.cols[Col.BUTTON][:n].astype(bool)

    def value(self, t: float) -> tuple[float, bool]:
        k = int(t * self.rate_hz)
        if k < 0 or k >= len(self.angles):
            return 0.0, False  # before and after the run the stick rests
        return float(self.angles[k]), bool(self.pressed[k])
