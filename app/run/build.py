"""Builds the loop's parts for one run from the configuration (pure wiring, no I/O)."""

from __future__ import annotations

from typing import Any

from app.config import ExperimentConfig, LabConfig
from app.display.geometry import DisplayGeometry
from app.dynamics.controlled_element import ControlledElement
from app.dynamics.forcing import ForcingFunction
from app.loop.process import LoopBuilder, LoopParts
from app.loop.ring import StateRing
from app.loop.task import TaskSpec, TrackingTask
from app.run.plan import RunPlan
from app.stick.registry import device_factory
from hardware.device import InputDevice

__all__ = [
    "build_ce",
    "build_device",
    "build_forcing",
    "build_task",
    "geometry_from_lab",
    "loop_builder",
    "loop_parts",
    "task_spec",
]


def build_forcing(exp: ExperimentConfig, realization: int, run_in_s: float) -> ForcingFunction:
    """The run's forcing function on the measurement clock, faded in from its first sample."""
    fc = exp.forcing
    return ForcingFunction.for_realization(
        realization,
        run_in_s,
        fade_s=fc.fade_in_s,
        n=fc.n_t,
        amp_rad=fc.A_t_rad,
        phases=fc.realizations,
        base_period_s=fc.base_period_s,
    )


def build_ce(exp: ExperimentConfig, G: float) -> ControlledElement:
    return ControlledElement(
        dyn1=(exp.dyn1.Kc, exp.dyn1.wb),
        dyn2=(exp.dyn2.Kc, exp.dyn2.wb),
        G=G,
        M=exp.M_s,
        gain_on=exp.gain_on,
    )


def task_spec(exp: ExperimentConfig, lab: LabConfig, plan: RunPlan) -> TaskSpec:
    return TaskSpec(
        rate_hz=lab.loop.rate_hz,
        run_in_s=plan.run_in_s,
        measurement_s=exp.measurement_s,
        max_deflection_deg=exp.max_deflection_deg,
        invalid_input="hold" if lab.stick.stale_value == "hold" else "neutral",
        max_input_age_s=lab.stall_limits.max_input_age_s,
        debounce_ms=lab.button.debounce_ms,
    )


def build_device(
    exp: ExperimentConfig, lab: LabConfig, plan: RunPlan, stick: str, fast: bool = False
) -> InputDevice:
    factory = device_factory(stick)
    return factory(
        exp,
        lab,
        G=plan.G,
        realization=plan.realization,
        display=plan.display,
        rate_hz=lab.loop.rate_hz,
        seed=plan.seed,
        fast=fast,
        participant=plan.participant,
    )


def build_task(
    exp: ExperimentConfig,
    lab: LabConfig,
    plan: RunPlan,
    device: InputDevice,
    ring: StateRing,
) -> TrackingTask:
    return TrackingTask(
        task_spec(exp, lab, plan),
        build_forcing(exp, plan.realization, plan.run_in_s),
        build_ce(exp, plan.G),
        device,
        ring,
    )


def loop_parts(
    ring: StateRing, exp: ExperimentConfig, lab: LabConfig, plan: RunPlan, stick: str
) -> LoopParts:
    """The loop's parts for one run, built in the loop process (see :func:`loop_builder`)."""
    device = build_device(exp, lab, plan, stick)
    task = build_task(exp, lab, plan, device, ring)
    lc = lab.loop
    return LoopParts(
        device,
        task,
        lc.rate_hz,
        lc.max_catchup_ticks,
        float(lc.spin_margin_us),
        lab.realtime,
        lc.switch_interval_us * 1e-6,
        float(lc.prepare_lead_us),
        lc.spin_whole_period,
        lc.spin_rehearsal,
        float(lc.nap_us),
    )


def loop_builder(exp: ExperimentConfig, lab: LabConfig, plan: RunPlan, stick: str) -> LoopBuilder:
    """The picklable recipe :class:`~app.loop.process.LoopProcess` builds the run from."""
    return LoopBuilder(f"{__name__}:loop_parts", (exp, lab, plan, stick))


def geometry_from_lab(lab: LabConfig) -> DisplayGeometry:
    """The display geometry the lab file describes (stored on every record)."""
    sc = lab.screen
    common: dict[str, Any] = {
        "screen_h": sc.height_px,
        "target_size_px": sc.target_size_px,
        "follower_size_px": sc.follower_size_px,
        "target_color": tuple(sc.target_color),
        "follower_color": tuple(sc.follower_color),
        "background": tuple(sc.background),
        "sign": sc.sign,
    }
    if sc.width_mm is not None and sc.mm_per_deg is not None:
        return DisplayGeometry.from_screen(sc.width_px, sc.width_mm, sc.mm_per_deg, **common)
    if sc.px_per_deg is not None:
        common["px_per_deg"] = sc.px_per_deg
    return DisplayGeometry(screen_w=sc.width_px, **common)
