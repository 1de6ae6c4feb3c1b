"""A real-time run with the off-screen display: frames recorded, Esc aborts and keeps the record."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import numpy as np
import pygame

from app.config import ExperimentConfig, LabConfig, load_config
from app.display.presenter import Presenter
from app.display.renderer import Renderer
from app.display.screen import Screen
from app.record.hdf5 import read_record
from app.run.build import geometry_from_lab
from app.run.execute import RunOptions, execute_run
from app.run.plan import RunPlan
from tests.conftest import wait_for_file


def _configs(measurement_s: float) -> tuple[ExperimentConfig, LabConfig]:
    exp = load_config(
        ExperimentConfig,
        None,
        {"measurement_s": measurement_s, "M_s": 1.0, "steady_state_s": 1.0},
    )
    return exp, load_config(LabConfig, None, {"screen.mode": "offscreen"})


def _run(tmp_path: Path, measurement_s: float, esc_after_s: float | None):
    exp, lab = _configs(measurement_s)
    geom = geometry_from_lab(lab)
    with Screen.open("offscreen", geom, nominal_hz=60.0) as screen:
        presenter = Presenter(screen, Renderer(geom), "pursuit")
        if esc_after_s is not None:

            def press_esc() -> None:
                # measured from when recording starts, not from process start-up
                wait_for_file(tmp_path, "*.h5.partial")
                time.sleep(esc_after_s)
                pygame.event.post(pygame.event.Event(pygame.KEYDOWN, key=pygame.K_ESCAPE))

            threading.Thread(target=press_esc, daemon=True).start()
        return execute_run(
            RunPlan("pursuit", 0.0, 2, 5.0), exp, lab, tmp_path, RunOptions(auto=True), presenter
        )


def test_frames_are_recorded_with_the_ticks_they_showed(tmp_path: Path) -> None:
    res = _run(tmp_path, 2.0, None)
    rec = read_record(res.path)
    flips, ticks = rec["frames/flip_ns"], rec["frames/tick"]
    assert res.complete and rec.attrs["screen_mode"] == "offscreen"
    # about 60 frames a second for the 7 s run, each showing a tick at most a frame old
    assert 0.6 * 7 * 60 <= len(flips) <= 1.1 * 7 * 60
    assert np.all(np.diff(flips) > 0) and np.all(np.diff(ticks[ticks >= 0]) >= 0)
    shown = ticks >= 0
    wake = dict(zip(rec["timing/tick"], rec["timing/wake_ns"], strict=True))
    age_ms = (flips[shown] - np.array([wake[k] for k in ticks[shown]])) / 1e6
    assert np.median(age_ms) < 20.0 and age_ms.min() >= 0.0
    assert rec.attrs["frames_dropped"] >= 0 and "frames_refresh_hz" in rec.attrs


def test_escape_aborts_and_keeps_the_record_incomplete(tmp_path: Path) -> None:
    res = _run(tmp_path, 30.0, 2.0)  # 2 s into the recording
    assert res.aborted and res.stop_word == "abort" and not res.complete
    rec = read_record(res.path)
    assert rec.attrs["complete"] is False and rec.attrs["stop_reason"] == "abort"
    n = rec["t"].shape[0]
    assert 100 <= n < 35 * 100  # stopped early, everything up to then kept
    assert not list(tmp_path.glob("*.partial"))


def test_fast_run_with_a_screen_goes_through_run_frames_and_records_frame_stats(
    tmp_path: Path,
) -> None:
    exp, lab = _configs(3.0)
    geom = geometry_from_lab(lab)
    with Screen.open("offscreen", geom, nominal_hz=60.0) as screen:
        presenter = Presenter(screen, Renderer(geom), "pursuit")
        res = execute_run(
            RunPlan("pursuit", 0.0, 2, 5.0),
            exp,
            lab,
            tmp_path,
            RunOptions(fast=True, fast_frame_hz=10.0),
            presenter,
        )
    rec = read_record(res.path)
    flips, ticks = rec["frames/flip_ns"], rec["frames/tick"]
    # 8 simulated seconds at 10 frames per simulated second, each 10 ticks apart (100 Hz)
    assert res.complete and len(flips) == 80
    np.testing.assert_array_equal(ticks, np.arange(9, 800, 10))
    # logged on the loop's virtual clock: each flip at the wake time of the tick it showed
    wake = dict(zip(rec["timing/tick"], rec["timing/wake_ns"], strict=True))
    np.testing.assert_array_equal(flips, [wake[k] for k in ticks])
    assert rec.attrs["frames_dropped"] == 0 and res.dropped_frames == 0
    assert res.frame_summary
