"""Presenter phases and frame loop (offscreen, injected clock), frame-timing statistics."""

from __future__ import annotations

import os

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")

import numpy as np
import pygame
import pytest

from app.display.frames import first_shown_ages_ns, frame_stats
from app.display.geometry import DisplayGeometry
from app.display.presenter import Presenter
from app.display.renderer import Renderer
from app.display.screen import Screen, describe_monitors
from app.errors import UserError

MS = 1_000_000
S = 1_000_000_000
T0 = 5 * S  # the fake clock's start
G = DisplayGeometry(screen_w=640, screen_h=360, px_per_deg=40.0)


class FakeClock:
    """Monotonic ns that only moves when slept on (or pushed)."""

    def __init__(self) -> None:
        self.now = T0
        self.slept: list[float] = []

    def ns(self) -> int:
        return self.now

    def sleep(self, seconds: float) -> None:
        self.slept.append(seconds)
        self.now += round(seconds * 1e9)


@pytest.fixture
def clock() -> FakeClock:
    return FakeClock()


@pytest.fixture
def screen(clock):
    s = Screen.open("offscreen", G, nominal_hz=100.0, clock_ns=clock.ns)
    yield s
    s.close()


def make(screen, clock, display="pursuit") -> Presenter:
    return Presenter(screen, Renderer(G), display, clock_ns=clock.ns, sleep_s=clock.sleep)


def post_key(key: int) -> None:
    pygame.event.post(pygame.event.Event(pygame.KEYDOWN, key=key))


def test_offscreen_screen(screen):
    assert screen.surface.get_size() == (640, 360)
    assert screen.refresh_hz == 100.0
    assert screen.vsync_paced is False
    assert screen.driver == "dummy"
    assert screen.attrs() == {
        "screen_mode": "offscreen",
        "screen_driver": "dummy",
        "screen_monitor": 0,
        "screen_refresh_hz": 100.0,
        "screen_vsync": 0,
    }


def test_poll_maps_keys_to_words(screen):
    screen.poll()  # drain
    for key in (pygame.K_SPACE, pygame.K_RETURN, pygame.K_ESCAPE, pygame.K_r, pygame.K_a,
                pygame.K_s, pygame.K_q):  # fmt: skip
        post_key(key)
    pygame.event.post(pygame.event.Event(pygame.QUIT))
    assert screen.poll() == ["start", "start", "abort", "repeat", "skip", "quit", "quit"]
    assert screen.poll() == []


@pytest.mark.filterwarnings("ignore:no fast renderer available")
def test_window_and_fullscreen_modes_on_the_dummy_driver(clock):
    # the dummy driver "grants" vsync without waiting: the screen must not claim it
    with Screen.open("window", G, clock_ns=clock.ns) as win:
        assert win.surface.get_size() == (640, 360)
        assert win.vsync_paced is False
        assert win.refresh_hz == 60.0  # what the dummy driver reports
        assert win.flip() == T0
    mon = describe_monitors()[0]
    desk = (int(mon["width_px"]), int(mon["height_px"]))
    assert desk != (640, 360)
    with pytest.raises(UserError, match=f"monitor 0 runs at {desk[0]}x{desk[1]} but the lab "):
        Screen.open("fullscreen", G)
    with Screen.open("fullscreen", DisplayGeometry(screen_w=desk[0], screen_h=desk[1])) as full:
        assert full.surface.get_size() == desk
        assert full.attrs()["screen_mode"] == "fullscreen"


def test_bad_mode_and_monitor():
    with pytest.raises(UserError, match="screen mode 'tv'"):
        Screen.open("tv", G)
    with pytest.raises(UserError, match="monitor 5"):
        Screen.open("window", G, monitor=5)


def states(n: int, tick0: int = 0):
    """tick, t, ft, y, recv_ns: a target moving right, the output lagging."""
    return [(tick0 + k, 0.01 * k, 0.1 * k, 0.05 * k, T0 + (10 * k - 4) * MS) for k in range(n)]


def test_run_frames_paced_records_every_flip(screen, clock):
    p = make(screen, clock)
    seq = states(10)
    it = iter(seq)
    served = []

    def source():
        s = next(it, None)
        if s is not None:
            served.append(s)
        return s

    log = p.run_frames(source, done=lambda: len(served) == len(seq))
    assert len(log) == 10
    assert log.tick.tolist() == list(range(10))
    # absolute deadlines at 100 Hz on the injected clock
    assert log.flip_ns.tolist() == [T0 + 10 * MS * k for k in range(10)]
    assert log.input_recv_ns.tolist() == [s[4] for s in seq]
    assert not log.aborted and log.stop_word == ""
    assert log.refresh_hz == 100.0
    st = log.stats()
    assert st.n_frames == 10 and st.dropped == 0
    assert st.interval_median_ms == 10.0 and st.interval_max_ms == 10.0
    # sample k received 4 ms before flip k, read 3 ms before it (the render lead)
    assert st.n_ages == 10 and st.age_median_ms == 4.0 and st.age_max_ms == 4.0
    assert clock.slept[:2] == [0.007, 0.003]  # sleep to the lead, render, sleep to the flip
    # the surface shows the last state
    target, _follower = Renderer(G).draw_run(pygame.Surface((640, 360)), "pursuit", 0.9, 0.45)
    px = pygame.surfarray.array2d(screen.surface)
    white = screen.surface.map_rgb(G.target_color)
    xs = np.flatnonzero((px == white).any(axis=1))
    assert (xs[0], xs[-1] + 1) == (target.x, target.right)


def test_run_frames_calls_after_flip_once_per_flip_after_it(screen, clock):
    p = make(screen, clock)
    seq = iter(states(6))
    flips_seen: list[int] = []
    calls: list[int] = []

    def source():
        return next(seq, None)

    def after_flip() -> None:
        calls.append(clock.now)  # the injected clock, right after the flip was logged

    log = p.run_frames(source, done=lambda: len(calls) == 6, after_flip=after_flip)
    flips_seen = log.flip_ns.tolist()
    assert len(log) == 6 and calls == flips_seen


def test_run_frames_holds_state_when_source_has_nothing_new(screen, clock):
    p = make(screen, clock, "compensatory")
    nan = float("nan")
    script = [
        None,
        (5, 0.0, 1.0, 0.5, T0 + 2 * MS),
        None,
        (7, 0.02, nan, 0.5, T0 + 5 * MS),  # a broken state is not shown
        (6, 0.01, 1.0, 0.6, T0 + 12 * MS),
    ]
    calls = iter(script)
    n = {"frames": 0}

    def source():
        n["frames"] += 1
        return next(calls)

    log = p.run_frames(source, done=lambda: n["frames"] == len(script))
    assert log.tick.tolist() == [-1, 5, 5, 5, 6]
    r1, r2 = T0 + 2 * MS, T0 + 12 * MS
    assert log.input_recv_ns.tolist() == [0, r1, r1, r1, r2]
    ages = first_shown_ages_ns(log.flip_ns, log.input_recv_ns)
    assert ages.tolist() == [10 * MS - 2 * MS, 40 * MS - 12 * MS]


def test_run_frames_late_frame_skips_to_next_deadline(screen, clock):
    p = make(screen, clock)
    n = {"k": 0}

    def source():
        n["k"] += 1
        if n["k"] == 2:
            clock.now += 25 * MS  # a 25 ms hiccup while producing frame 2
        return (n["k"], 0.0, 0.0, 0.0, T0)

    log = p.run_frames(source, done=lambda: n["k"] == 5)
    # frame 1 is due at 10 ms, read at 7 ms, ready only at 32 ms and flipped then; frame 2
    # goes to the next free slot (40 ms) instead of bursting to catch up
    assert (log.flip_ns - T0).tolist() == [0, 32 * MS, 40 * MS, 50 * MS, 60 * MS]
    st = log.stats()
    assert st.dropped == 1 and st.missed_refreshes == 2


def test_run_frames_escape_aborts(screen, clock):
    p = make(screen, clock)
    screen.poll()
    n = {"k": 0}

    def source():
        n["k"] += 1
        if n["k"] == 3:
            post_key(pygame.K_ESCAPE)
        return (n["k"], 0.0, 0.0, 0.0, 0)

    log = p.run_frames(source, done=lambda: False)
    assert log.aborted and log.stop_word == "abort"
    assert len(log) == 3  # the frame during which Esc came is still shown and logged


def test_unpaced_run_does_not_sleep(screen, clock):
    p = Presenter(screen, Renderer(G), "pursuit", paced=False, clock_ns=clock.ns,
                  sleep_s=clock.sleep)  # fmt: skip
    it = iter(states(50))
    left = {"n": 50}

    def source():
        left["n"] -= 1
        return next(it)

    log = p.run_frames(source, done=lambda: left["n"] == 0)
    assert len(log) == 50 and clock.slept == []


def test_wait_ready(screen, clock):
    p = make(screen, clock)
    assert p.wait_ready(auto=True) == "start"
    assert clock.now == T0
    screen.poll()
    post_key(pygame.K_a)
    post_key(pygame.K_r)
    assert p.wait_ready(auto=False) == "repeat"
    assert p.wait_ready(auto=False, timeout_s=0.5) == "timeout"
    assert clock.now == T0 + 500 * MS
    post_key(pygame.K_SPACE)
    assert p.wait_ready(auto=False, accept=("skip",), timeout_s=0.1) == "timeout"
    terminal = iter([[], ["skip"]])
    p2 = Presenter(screen, Renderer(G), "pursuit", clock_ns=clock.ns, sleep_s=clock.sleep,
                   poll_extra=lambda: next(terminal, []))  # fmt: skip
    assert p2.wait_ready(auto=False) == "skip"


def test_countdown(screen, clock):
    p = make(screen, clock)
    assert p.countdown(3, auto_fast=True) == "go"
    assert clock.now == T0
    assert p.countdown(3) == "go"
    assert clock.now == T0 + 4 * S  # 3, 2, 1, go: one second each
    post_key(pygame.K_ESCAPE)
    assert p.countdown(3) == "abort"


def test_show_score_and_ready_keeps_it(screen, clock):
    p = make(screen, clock)
    assert p.show_score(0.77, hold_s=2.0, auto=True) == ""
    assert clock.now == T0
    text = screen.surface.map_rgb(G.text_color)
    px = pygame.surfarray.array2d(screen.surface).T
    ys, xs = np.nonzero(px == text)
    assert ys.size > 100 and xs.max() < 320 and ys.max() < 100  # top left
    assert p.show_score(0.77, hold_s=2.0, auto=False) == ""
    assert clock.now == T0 + 2 * S
    p.wait_ready(auto=False, text="Ready", timeout_s=0.01)
    px = pygame.surfarray.array2d(screen.surface).T
    assert (px[:100, :320] == text).sum() == ys.size  # the score is still there


def test_frame_stats_dropped_frames():
    # 60 Hz, period 16.667 ms; intervals 16.7, 16.7, 33.3, 16.7, 50.0, 19.9, 20.5 ms
    iv = np.array([16.7, 16.7, 33.3, 16.7, 50.0, 19.9, 20.5]) * MS
    flips = np.concatenate([[0], np.cumsum(iv)]).astype(np.int64)
    st = frame_stats(flips, 60.0)
    assert st.n_frames == 8
    assert st.dropped == 3  # 33.3, 50.0, 20.5 > 1.2 periods (20.0 ms); 19.9 is not
    assert st.missed_refreshes == 1 + 2 + 1
    assert st.interval_max_ms == pytest.approx(50.0)
    assert st.interval_median_ms == pytest.approx(19.9)
    assert np.isnan(st.age_median_ms) and st.n_ages == 0
    assert frame_stats(flips, 60.0, drop_factor=2.5).dropped == 1


def test_frame_stats_input_to_flip_age():
    flips = np.array([0, 10, 20, 30, 40]) * MS
    recv = np.array([0, 5, 5, 27, 27]) * MS  # frame 0 showed no sample; two samples shown twice
    st = frame_stats(flips, 100.0, recv)
    assert st.n_ages == 2
    assert st.age_median_ms == pytest.approx(4.0)
    assert st.age_max_ms == pytest.approx(5.0)
    assert st.age_p99_ms == pytest.approx(3.0 + 0.99 * 2.0)
    assert "dropped 0" in st.summary()
    assert st.to_attrs()["frames_dropped"] == 0
    with pytest.raises(ValueError, match="shape"):
        frame_stats(flips, 100.0, recv[:3])
    empty = frame_stats(np.array([], dtype=np.int64), 60.0, np.array([], dtype=np.int64))
    assert empty.n_frames == 0 and np.isnan(empty.interval_median_ms)
