"""The participant sees only "Ready" / "Rest" and the score; the experimenter sees the rest.

Real pygame (SDL dummy driver) for the participant's screen, real fast sessions for the
terminal view (rich's ``Console(record=True)``), the real manifest on disk.
"""

from __future__ import annotations

import io
import json
import math
import subprocess
import sys
from pathlib import Path

import pygame
import pytest
from rich.console import Console
from test_session import ROOT, _configs, _tiny_experiment

from app.display.geometry import DisplayGeometry
from app.display.presenter import Presenter
from app.display.renderer import Renderer
from app.display.screen import Screen
from app.run.execute import RunOptions
from app.session import manifest as mf
from app.session.keys import EOF, UNKNOWN, TerminalKeys
from app.session.opening import open_session
from app.session.progress import SessionProgress
from app.session.prompts import Prompt, screen_decide
from app.session.runner import run_session
from app.session.runtable import load_experiment
from app.session.view import ExperimenterView, live_status, text_bar

SETS = [
    "experiment.measurement_s=1.5",
    "experiment.M_s=1",
    "experiment.steady_state_s=1",
    "experiment.run_in_choices_s=[0.5]",
    "experiment.forcing.fade_in_s=0.25",
]
GEOM = DisplayGeometry(screen_w=480, screen_h=270, px_per_deg=10.0)


def _pixels(surface: pygame.Surface) -> bytes:
    return pygame.image.tobytes(surface, "RGB")


def _expected(text: str, score: float | None) -> bytes:
    """The picture of ``text`` alone (and the score), drawn by the same renderer."""
    surf = pygame.Surface((GEOM.screen_w, GEOM.screen_h))
    r = Renderer(GEOM)
    r.draw_ready(surf, text)
    if score is not None:
        r.draw_score(surf, score, clear=False)
    return _pixels(surf)


def _decide_on_screen(prompt: Prompt, presenter: Presenter) -> tuple[str, bytes]:
    pygame.event.post(pygame.event.Event(pygame.KEYDOWN, key=pygame.K_RETURN))
    word = screen_decide(prompt, presenter)
    return word, _pixels(presenter.screen.surface)


def test_ready_screen_shows_nothing_of_the_design() -> None:
    nxt = mf.RunEntry(7, 7, "compensatory", "C12F2", 100.0, 3, 10.0, 1)
    last = mf.RunEntry(6, 6, "compensatory", "C1", 0.0, 2, 5.0, 1)
    note = "last run invalid: input fault at t=-10.097 s: stale (no frame for 0.21 s)"
    prompt = Prompt(nxt, last, 40, note, last_result="run 6 ...", trend="trend ...")
    with Screen.open("offscreen", GEOM, nominal_hz=100.0) as screen:
        presenter = Presenter(screen, Renderer(GEOM), "compensatory")
        # before any run: "Ready" alone, pixel for pixel
        word, shown = _decide_on_screen(prompt, presenter)
        assert word == "start" and shown == _expected("Ready", None)
        # the check can fail: the old screen (the prompt's lines) looks different
        assert shown != _expected("\n".join(prompt.lines()), None)
        for leak in ("C12F2", "run 7 of 40", "r: repeat run 6 (C1)", note):
            assert shown != _expected(f"Ready\n{leak}", None)
        # after a run: "Ready" and the score top left, still nothing else
        presenter.show_score(0.8123, 0.0, True)
        word, shown = _decide_on_screen(prompt, presenter)
        assert shown == _expected("Ready", 0.8123)
        # end of the display's block: a neutral rest screen, no score
        end = Prompt(None, last, 40, note, invalid_runs=(last,))
        assert end.participant_text() == "Rest"
        word, shown = _decide_on_screen(end, presenter)
        assert word == "start" and shown == _expected("Rest", None)
        # training: the case is for the experimenter only
        train = Prompt(None, None, 0, "training run 3 on compensatory: C12S1", True)
        _, shown = _decide_on_screen(train, presenter)
        assert shown == _expected("Ready", 0.8123)
    # the experimenter's lines do carry all of it
    assert "next: run 7 of 40, compensatory C12F2 r3" in prompt.lines()
    assert note in prompt.lines() and "r: repeat run 6 (C1)" in prompt.lines()


def _session(tmp_path: Path):
    table = _tiny_experiment(tmp_path / "tiny", measurement_s=1.5, M_s=1.0)
    exp, lab = _configs(table, SETS)
    folder, m, created = open_session(tmp_path / "s", load_experiment(table), 1, exp, seed=3)
    assert created
    return folder, m, exp, lab


class _null:
    def __enter__(self) -> None:
        return None

    def __exit__(self, *exc: object) -> None:
        return None


def test_terminal_view_of_a_real_session(tmp_path: Path) -> None:
    folder, m, exp, lab = _session(tmp_path)
    console = Console(record=True, width=120, force_terminal=False, color_system=None)
    view = ExperimenterView(console=console)
    opts = RunOptions(fast=True, watch=view.watch)
    prompts: list[Prompt] = []
    inner = view.decide(auto=True, wait_on_screen=False)

    def decide(prompt: Prompt, presenter: object) -> str:
        prompts.append(prompt)
        return inner(prompt, presenter)

    out = run_session(folder, m, exp, lab, opts, decide, lambda d: _null(), echo=view.say)
    assert out.state == "finished" and out.attempts == 4
    text = console.export_text()
    # between runs: next condition, counters, keys; after the first: the last run's result
    assert "next   pursuit P1 r1 (G 0, run-in 0.5 s)" in text
    assert "run 1 of 2 on this display, 1 of 4 overall" in text
    assert "run 1 of 2 on this display, 3 of 4 overall" in text  # compensatory, 2nd block
    assert "space / Enter: start  |  s: skip run 1  |  q: quit (resume later)" in text
    assert "last   run 1 pursuit P1 r1: complete, RMSE" in text
    assert "steady-state RMSE trend of P1" in text
    assert "warning: no training on the pursuit display in this session" in text
    assert "participant sees 'Ready'" in text and "participant sees 'Rest'" in text
    # during a run: the live line, with the run's real end state (1.5 s measured)
    live = [ln for ln in text.splitlines() if ln.startswith("t = ")]
    assert len(live) == 4
    rmse = [a.rmse_deg for r in m.runs for a in r.attempts]
    for ln in live:
        assert "missed ticks 0" in ln and "| faults 0 |" in ln and "| presses " in ln
    assert {f"{v:.3f}" for v in rmse} == {ln.split("RMSE so far ")[1][:5] for ln in live}
    # the progress bar counts done runs
    assert f"{text_bar(2, 4)} 2/4 done" in text
    # the end-of-block prompt of pursuit says what the participant sees
    ends = [p for p in prompts if p.next_run is None]
    assert len(ends) == 2 and all(p.participant_text() == "Rest" for p in ends)


def test_eta_counts_run_time_not_waiting(tmp_path: Path) -> None:
    folder, m, exp, lab = _session(tmp_path)
    now = [0.0]

    def clock() -> float:
        # every look at the clock is an hour later: the experimenter waits a lot
        now[0] += 3600.0
        return now[0]

    seen: list[SessionProgress] = []

    def decide(prompt: Prompt, presenter: object) -> str:
        assert prompt.progress is not None
        seen.append(prompt.progress)
        return "start"

    run_session(folder, m, exp, lab, RunOptions(fast=True), decide, lambda d: _null(),
                clock=clock, echo=lambda s: None)  # fmt: skip
    first, second = seen[0], seen[1]
    assert math.isnan(first.eta_s)  # nothing timed yet
    assert second.runs_timed == 1 and second.pending == 3
    assert 0 < second.busy_s < 60  # a 2 s fast run, not the hour of waiting
    assert second.eta_s == pytest.approx(second.busy_s * 3)
    assert second.counter() == "run 2 of 2 on this display, 2 of 4 overall"


def test_invalid_runs_are_offered_at_the_end_of_the_block(tmp_path: Path) -> None:
    folder, m, exp, lab = _session(tmp_path)
    answers = iter(["start", "start", "repeat", "start", "quit"])
    prompts: list[Prompt] = []

    def decide(prompt: Prompt, presenter: object) -> str:
        prompts.append(prompt)
        if len(prompts) == 2:
            # the first run of the block was made invalid by an input fault (as its
            # record would say); the manifest is what the block end looks at
            m.runs[0].attempts[-1].status = mf.INVALID
            m.runs[0].refresh()
        return next(answers)

    run_session(folder, m, exp, lab, RunOptions(fast=True), decide, lambda d: _null(),
                echo=lambda s: None)  # fmt: skip
    end = prompts[2]
    assert end.next_run is None and end.invalid_runs == (m.runs[0],)
    assert "r: repeat the invalid runs (1)" in end.keys()
    assert "invalid: run 1 (P1)" in end.lines()
    # "repeat" at the block end: the invalid run is done again (its record stays)
    assert prompts[3].next_run is m.runs[0]
    assert [a.status for a in m.runs[0].attempts] == [mf.REPEATED, mf.COMPLETE]
    assert m.runs[0].files == ["purs_001_P1_r1.h5", "purs_001_P1_r1_try2.h5"]
    saved = json.loads((folder / "session.json").read_text())
    assert any("invalid runs 1 repeated at the end of the block" in n for n in saved["notes"])


def test_trend_is_steady_state_rmse_per_condition(tmp_path: Path) -> None:
    from app.session.runner import _trend
    from app.session.training import lsq_slope

    def entry(i: int, case: str, ss: float, whole: float) -> mf.RunEntry:
        e = mf.RunEntry(i, i, "pursuit", case, 0.0, 1, 5.0, 1)
        e.attempts.append(mf.Attempt("f", mf.COMPLETE, 5.0, 1, "", "", whole, ss))
        return e

    runs = [entry(1, "P1", 1.0, 1.0), entry(2, "P12F2", 0.9, 3.0), entry(3, "P1", 0.8, 0.8),
            entry(4, "P12F2", 0.7, 2.9), entry(5, "P1", 0.7, 0.7)]  # fmt: skip
    assert _trend(runs, "P1") == pytest.approx(lsq_slope([1.0, 0.8, 0.7]))
    assert _trend(runs, "P12F2") == pytest.approx(-0.2)  # steady state, not 3.0 -> 2.9


def test_info_and_notes_go_into_session_json(tmp_path: Path) -> None:
    table = _tiny_experiment(tmp_path / "tiny", measurement_s=1.5, M_s=1.0)
    args = [sys.executable, "-m", "app", "session", "--experiment", str(table), "--participant",
            "1", "--out", str(tmp_path), "--fast", "--screen", "none", "--rate", "50", "--auto",
            "--max-runs", "1", "--info", "age=31", "--info", "handedness=left", "--note",
            "glasses on"]  # fmt: skip
    for s in SETS:
        args += ["--set", s]
    p = subprocess.run(args, capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert p.returncode == 0, p.stderr
    assert "new session" in p.stdout and "participant information: age=31, handedness=left" in (
        p.stdout
    )
    saved = json.loads((tmp_path / "P01" / "session.json").read_text())
    assert saved["participant_info"] == {"age": "31", "handedness": "left"}
    assert len(saved["experimenter_notes"]) == 1
    assert saved["experimenter_notes"][0].endswith(" glasses on")
    # resumed: "resuming", the information kept; a bad --info is one clear line, status 2
    bad = [a if a != "handedness=left" else "oops" for a in args]
    p2 = subprocess.run(bad, capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert p2.returncode == 2 and "--info 'oops': expected KEY=VALUE" in p2.stderr
    m = mf.read_manifest(tmp_path / "P01")
    assert m.participant_info == {"age": "31", "handedness": "left"}


def test_a_session_after_training_alone_is_a_new_session(tmp_path: Path) -> None:
    table = _tiny_experiment(tmp_path / "tiny", measurement_s=1.5, M_s=1.0)
    common = ["--experiment", str(table), "--participant", "1", "--out", str(tmp_path),
              "--fast", "--screen", "none", "--rate", "50", "--auto"]  # fmt: skip
    for s in SETS:
        common += ["--set", s]
    run = [sys.executable, "-m", "app"]
    t = subprocess.run([*run, "train", *common, "--display", "pursuit", "--runs", "1"],
                       capture_output=True, text=True, cwd=ROOT, timeout=120)  # fmt: skip
    assert t.returncode == 0, t.stderr
    s = subprocess.run([*run, "session", *common, "--max-runs", "3"], capture_output=True,
                       text=True, cwd=ROOT, timeout=120)  # fmt: skip
    assert s.returncode == 0, s.stderr
    assert "new session tiny-P01-" in s.stdout and ", 1 training runs" in s.stdout
    # pursuit was trained, compensatory was not: one warning, for compensatory
    assert "warning: no training on the compensatory display" in s.stdout
    assert "warning: no training on the pursuit display" not in s.stdout


def test_terminal_keys_from_a_pipe_and_the_live_line() -> None:
    keys = TerminalKeys(io.StringIO("\nr\nwhat?\ns\n")).start()
    got = [keys.get(5.0) for _ in range(5)]
    assert got == ["start", "repeat", UNKNOWN + "what?", "skip", EOF]
    assert keys.get(5.0) == EOF  # stays at the end
    keys.stop()

    class Rec:  # the recorder's running totals, as a live line reads them
        def __init__(self) -> None:
            self.last_tick = {"t": 31.25}
            self.rmse_deg = 0.5
            self.presses = [12.0]
            self.faults = [(1.0, "stale", "x"), (2.0, "recovered", "y")]
            self.missed = 2
            self.steady_state_s = 30.0
            self.measurement_s = 50.0

    line = live_status(Rec())
    assert line == ("t =   31.25 s | measurement  | RMSE so far 0.500 deg | presses 1 | "
                    "faults 1 | missed ticks 2 | dropped frames 0")  # fmt: skip
