"""The recorder thread drains right after a display flip, or on its own when none come."""

from __future__ import annotations

import threading
import time
from typing import cast

from app.run.recorder import Recorder, RecorderThread


class CountingRecorder:
    """Stands in for :class:`Recorder`: only the drain calls matter here."""

    def __init__(self) -> None:
        self.drains = 0
        self.drained = threading.Event()

    def drain(self) -> int:
        self.drains += 1
        self.drained.set()
        return 0


def _until(cond, timeout_s: float = 10.0) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.005)
    return cond()


def test_a_drain_waits_for_the_next_flip() -> None:
    rec = CountingRecorder()
    flipped = threading.Event()
    # a flip wait far longer than the test: any drain before the flip would be a bug
    th = RecorderThread(cast(Recorder, rec), 0.01, after_flip=flipped, flip_wait_s=60.0)
    th.start()
    try:
        time.sleep(0.2)
        assert rec.drains == 0  # many periods passed, but no flip
        flipped.set()
        assert rec.drained.wait(10.0)
        assert rec.drains >= 1
    finally:
        flipped.set()  # lets a waiting drain through so that stop() returns
        th.stop()


def test_without_flips_it_drains_after_the_flip_wait() -> None:
    rec = CountingRecorder()
    th = RecorderThread(cast(Recorder, rec), 0.01, after_flip=threading.Event(), flip_wait_s=0.02)
    th.start()
    try:
        assert _until(lambda: rec.drains >= 3)  # headless: no display ever flips
    finally:
        th.stop()
    assert th.error is None


def test_without_a_flip_event_it_drains_every_period() -> None:
    rec = CountingRecorder()
    th = RecorderThread(cast(Recorder, rec), 0.01)
    th.start()
    try:
        assert _until(lambda: rec.drains >= 3)
    finally:
        th.stop()
