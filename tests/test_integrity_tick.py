"""Any exception inside a tick ends the run with a kept, incomplete record and no reserve."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from app.config import ExperimentConfig, LabConfig, load_config
from app.loop.process import LoopBuilder, LoopParts
from app.loop.ring import StateRing
from app.loop.scheduler import Tick
from app.loop.task import TrackingTask
from app.record.hdf5 import read_record
from app.run import drivers as drivers_mod
from app.run import execute as execute_mod
from app.run.build import loop_parts
from app.run.execute import RunOptions, execute_run
from app.run.plan import RunPlan

FAIL_AT = 333


class _Failing(TrackingTask):
    """The real task, whose tick FAIL_AT raises as a bug in the tick's code would."""

    def tick(self, tick: Tick, now_ns: int | None = None) -> None:
        if tick.index == FAIL_AT:
            raise ZeroDivisionError("float division by zero")
        super().tick(tick, now_ns)


def failing_parts(ring: StateRing, *args: Any) -> LoopParts:
    """A LoopBuilder target (imported in the loop process): the run's parts, failing task."""
    parts = loop_parts(ring, *args)
    parts.task.__class__ = _Failing
    return parts


def _configs() -> tuple[ExperimentConfig, LabConfig]:
    exp = load_config(
        ExperimentConfig, None, {"measurement_s": 6.0, "M_s": 3.0, "steady_state_s": 3.0}
    )
    return exp, load_config(LabConfig, None, {"screen.mode": "none"})


def _check(tmp_path: Path, res: execute_mod.RunResult) -> None:
    assert res.path is not None and not res.complete and not res.valid
    rec = read_record(res.path)
    a = rec.attrs
    assert a["complete"] is False and a["valid"] is False
    assert a["invalid_reason"].startswith("loop failure at t=")
    assert "ZeroDivisionError: float division by zero" in a["invalid_reason"]
    # every tick before the failing one is kept, on the grid
    assert rec["t"].shape[0] == FAIL_AT
    np.testing.assert_allclose(np.diff(rec["t"]), 0.01, atol=1e-9)
    assert sorted(p.name for p in tmp_path.iterdir()) == [res.path.name]  # no reserve, partial


def test_exception_in_a_fast_tick(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    real = drivers_mod.build_task

    def build(*args: Any, **kwargs: Any) -> TrackingTask:
        task = real(*args, **kwargs)
        task.__class__ = _Failing
        return task

    monkeypatch.setattr(drivers_mod, "build_task", build)
    exp, lab = _configs()
    res = execute_run(
        RunPlan("compensatory", 0.0, 1, 5.0), exp, lab, tmp_path, RunOptions(fast=True)
    )
    _check(tmp_path, res)
    assert res.stops == (execute_mod.StopWord.ERROR,)
    rec = read_record(res.path)
    assert list(rec["faults/kind"]) == ["loop_failed"]
    assert rec["faults/t"][0] == pytest.approx((FAIL_AT - 500) / 100)


def test_exception_in_a_realtime_tick(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    def builder(*args: Any) -> LoopBuilder:
        return LoopBuilder(f"{__name__}:failing_parts", args)

    monkeypatch.setattr(drivers_mod, "loop_builder", builder)
    exp, lab = _configs()
    res = execute_run(RunPlan("compensatory", 0.0, 1, 5.0), exp, lab, tmp_path, RunOptions())
    _check(tmp_path, res)
    assert "loop_failed" in read_record(res.path)["faults/kind"]
