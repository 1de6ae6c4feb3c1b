"""Run phases on screen and the frame loop: ready, countdown 3-2-1-go, run, score.

Runs in the main thread of the main process (pygame's requirement). During a run it reads
the loop's newest state through ``source()`` (the real-time architecture's shared memory, or
anything else), draws it and flips at the monitor's refresh rate, independent of the loop
rate. When the screen is not vsync-paced (offscreen, or a driver that refused vsync) frames
are paced here on absolute deadlines ``start + k * period`` on the monotonic clock, so the
frame rate does not drift; a frame that misses its deadline is not made up for, the next
one goes to the next future deadline (and the gap shows as a dropped frame).
"""

from __future__ import annotations

import math
import time
from array import array
from collections.abc import Callable, Collection, Sequence
from dataclasses import dataclass

import numpy as np

from app.display.frames import FrameStats, frame_stats
from app.display.geometry import DISPLAYS
from app.display.renderer import Renderer
from app.display.screen import Screen

__all__ = ["DEFAULT_READY_TEXT", "FrameLog", "Presenter", "StateSource"]

#: ``source()`` returns the newest ``(tick, t, ft_deg, y_deg, input_recv_ns)`` or None
StateSource = Callable[[], tuple[int, float, float, float, int] | None]

#: the participant's ready screen: neutral, no keys, no condition (the experimenter's
#: terminal says those)
DEFAULT_READY_TEXT = "Ready"
_STOP_WORDS = frozenset({"abort", "quit"})
_NS = 1_000_000_000


@dataclass(frozen=True)
class FrameLog:
    """Every flip of a run and what it showed.

    Attributes
    ----------
    flip_ns : numpy.ndarray
        int64, monotonic ns right after each flip (the record's ``frames/flip_ns``).
    tick : numpy.ndarray
        int64, the loop tick each frame showed, -1 before the first state arrived
        (the record's ``frames/tick``).
    input_recv_ns : numpy.ndarray
        int64, receive time of the stick sample behind each frame's state (0: none).
    aborted : bool
        True when Esc (or quit / window close) ended the run.
    stop_word : str
        ``"abort"`` or ``"quit"`` when aborted, else ``""``.
    refresh_hz : float
        Refresh rate the frames were paced at.
    """

    flip_ns: np.ndarray
    tick: np.ndarray
    input_recv_ns: np.ndarray
    aborted: bool
    stop_word: str = ""
    refresh_hz: float = math.nan

    def __len__(self) -> int:
        return int(self.flip_ns.size)

    def stats(self, drop_factor: float = 1.2) -> FrameStats:
        """Frame intervals, dropped frames and input-to-flip age (see :mod:`frames`)."""
        return frame_stats(self.flip_ns, self.refresh_hz, self.input_recv_ns, drop_factor)

    def record_data(self) -> dict[str, np.ndarray]:
        """The record's frame datasets: ``frames/flip_ns`` and ``frames/tick``."""
        return {"frames/flip_ns": self.flip_ns, "frames/tick": self.tick}


class Presenter:
    """Shows the phases of a run on one screen for one display type.

    Parameters
    ----------
    screen : Screen
    renderer : Renderer
    display : {"compensatory", "pursuit"}
    paced : bool, optional
        Pace frames here at ``screen.refresh_hz``; default: whenever the screen is not
        vsync-paced. False renders as fast as the source allows (``--fast`` runs).
    clock_ns : callable
        Monotonic clock in ns (injected in tests).
    sleep_s : callable
        Sleep for a number of seconds (injected in tests).
    poll_extra : callable, optional
        More words to act on besides the keyboard's (for example terminal keys of a
        session), called once per frame; same vocabulary as :meth:`Screen.poll`.
    render_lead_ns : int
        When pacing, read the state and render this long before the frame's deadline
        (capped at half a period), then flip at the deadline. Keeps the input-to-flip age
        near this lead instead of a whole period. With vsync the state is read right
        after the previous flip returns.
    """

    def __init__(
        self,
        screen: Screen,
        renderer: Renderer,
        display: str,
        paced: bool | None = None,
        clock_ns: Callable[[], int] = time.monotonic_ns,
        sleep_s: Callable[[float], None] = time.sleep,
        poll_extra: Callable[[], Sequence[str]] | None = None,
        render_lead_ns: int = 3_000_000,
    ) -> None:
        if display not in DISPLAYS:
            raise ValueError(f"display {display!r}: expected one of {', '.join(DISPLAYS)}")
        self.screen = screen
        self.renderer = renderer
        self.display = display
        self.paced = (not screen.vsync_paced) if paced is None else paced
        self._clock_ns = clock_ns
        self._sleep_s = sleep_s
        #: more words per frame (terminal keys); settable between runs
        self.poll_extra = poll_extra
        #: dropped frames of the current run so far (the experimenter's live status)
        self.live_dropped = 0
        self._period_ns = round(_NS / screen.refresh_hz)
        self._lead_ns = min(render_lead_ns, self._period_ns // 2)
        self._last_score: tuple[float, tuple[str, ...]] | None = None

    # -- helpers ---------------------------------------------------------------------

    def _poll(self) -> list[str]:
        words = self.screen.poll()
        if self.poll_extra is not None:
            words.extend(self.poll_extra())
        return words

    def _wait_until(self, deadline_ns: int) -> None:
        remaining = deadline_ns - self._clock_ns()
        if remaining > 0:
            self._sleep_s(remaining / _NS)

    def _next_deadline(self, deadline_ns: int) -> int:
        """The next frame deadline after ``deadline_ns`` that is still in the future."""
        nxt = deadline_ns + self._period_ns
        now = self._clock_ns()
        if nxt <= now:
            # Behind: skip to the next future slot instead of bursting frames to catch up.
            nxt += ((now - nxt) // self._period_ns + 1) * self._period_ns
        return nxt

    def _hold(self, seconds: float, accept: Collection[str]) -> str:
        """Keep the current picture for ``seconds`` (polling); returns an accepted word or ""."""
        end = self._clock_ns() + round(seconds * _NS)
        while True:
            for w in self._poll():
                if w in accept:
                    return w
            now = self._clock_ns()
            if now >= end:
                return ""
            self._sleep_s(min(self._period_ns, end - now) / _NS)

    # -- phases ------------------------------------------------------------------------

    def wait_ready(
        self,
        auto: bool,
        text: str = DEFAULT_READY_TEXT,
        accept: Collection[str] = ("start", "abort", "quit", "repeat", "skip"),
        show_last_score: bool = True,
        timeout_s: float | None = None,
    ) -> str:
        """Show the ready screen and wait for the experimenter.

        Parameters
        ----------
        auto : bool
            Return ``"start"`` at once (``--auto``).
        text : str
            Centred text, ``\\n`` between lines.
        accept : collection of str
            Words that end the wait.
        show_last_score : bool
            Keep the previous run's score top left on the ready screen.
        timeout_s : float, optional
            Give up after this long and return ``"timeout"``.

        Returns
        -------
        str
            The accepted word, ``"start"`` when ``auto``, or ``"timeout"``.
        """
        if auto:
            return "start"
        surface = self.screen.surface
        self.renderer.draw_ready(surface, text)
        if show_last_score and self._last_score is not None:
            rmse, extra = self._last_score
            self.renderer.draw_score(surface, rmse, extra, clear=False)
        self.screen.flip()
        if timeout_s is None:
            while True:
                word = self._hold(3600.0, accept)
                if word:
                    return word
        word = self._hold(timeout_s, accept)
        return word or "timeout"

    def countdown(self, seconds: int = 3, auto_fast: bool = False) -> str:
        """Count down ``seconds`` ... ``1`` then ``go``, one second each.

        Parameters
        ----------
        seconds : int
            Where to start counting.
        auto_fast : bool
            Draw each step once without waiting (headless ``--fast``).

        Returns
        -------
        str
            ``"go"`` when it ran to the end, ``"abort"`` / ``"quit"`` when interrupted.
        """
        labels: list[int | str] = [*range(seconds, 0, -1), "go"]
        surface = self.screen.surface
        for label in labels:
            self.renderer.draw_countdown(surface, label)
            self.screen.flip()
            if auto_fast:
                continue
            word = self._hold(1.0, _STOP_WORDS)
            if word:
                return word
        return "go"

    def run_frames(
        self,
        source: StateSource,
        done: Callable[[], bool],
        *,
        paced: bool | None = None,
        clock_ns: Callable[[], int] | None = None,
        refresh_hz: float | None = None,
        after_flip: Callable[[], None] | None = None,
    ) -> FrameLog:
        """Render the loop's newest state at the refresh rate until ``done()`` or Esc.

        Parameters
        ----------
        source : callable
            Returns the newest ``(tick, t, ft_deg, y_deg, input_recv_ns)`` or None when
            nothing new (the previous state is shown again; before any state the squares
            rest at the centre and the frame's tick is -1). A state with a non-finite
            ``ft`` or ``y`` is treated like None.
        done : callable
            True once the run is over; checked before every frame.
        paced : bool, optional
            Overrides the presenter's pacing for this run (``--fast`` renders unpaced).
        clock_ns : callable, optional
            The clock each flip is logged on (default the screen's): ``--fast`` logs
            its frames on the loop's virtual clock, so that their times and the ticks'
            agree.
        refresh_hz : float, optional
            The frame rate the log states (default the screen's refresh rate).
        after_flip : callable, optional
            Called right after each flip, when the display has most of a refresh period
            free (the recorder drains then, see ``RecorderThread``).

        Returns
        -------
        FrameLog
            One entry per flip.
        """
        # int64 arrays, not lists of ints: a long run keeps 24 bytes a frame, not 120
        flips = array("q")
        ticks = array("q")
        recvs = array("q")
        tick, ft, y, recv = -1, 0.0, 0.0, 0
        stop = ""
        surface = self.screen.surface
        pace = self.paced if paced is None else paced
        deadline = self._clock_ns()
        self.live_dropped = 0
        period_ns = self._period_ns if refresh_hz is None else round(_NS / refresh_hz)
        late_ns = round(1.2 * period_ns)  # frames.frame_stats' default drop factor
        while True:
            words = self._poll()
            hit = [w for w in words if w in _STOP_WORDS]
            if hit:
                stop = "abort" if "abort" in hit else hit[0]
                break
            if done():
                break
            if pace:
                # Read the state as late as the render allows, so that it is fresh at the flip.
                self._wait_until(deadline - self._lead_ns)
            state = source()
            # A non-finite state (a fault upstream) must not take the display down mid-run:
            # the last good picture stays up and the frame is logged with that state's tick.
            if state is not None and math.isfinite(state[2]) and math.isfinite(state[3]):
                tick, _t, ft, y, recv = state
            self.renderer.draw_run(surface, self.display, ft, y)
            if pace:
                self._wait_until(deadline)
            flipped = self.screen.flip()
            flips.append(flipped if clock_ns is None else clock_ns())
            if len(flips) > 1 and flips[-1] - flips[-2] > late_ns:
                self.live_dropped += 1
            if after_flip is not None:
                after_flip()
            ticks.append(int(tick))
            recvs.append(int(recv))
            if pace:
                deadline = self._next_deadline(deadline)
        return FrameLog(
            flip_ns=np.frombuffer(flips, dtype=np.int64).copy(),
            tick=np.frombuffer(ticks, dtype=np.int64).copy(),
            input_recv_ns=np.frombuffer(recvs, dtype=np.int64).copy(),
            aborted=bool(stop),
            stop_word=stop,
            refresh_hz=float(self.screen.refresh_hz if refresh_hz is None else refresh_hz),
        )

    def show_score(
        self,
        rmse_deg: float,
        hold_s: float,
        auto: bool,
        extra_lines: Sequence[str] = (),
    ) -> str:
        """Show the run's RMSE top left for ``hold_s`` seconds (once and return if ``auto``).

        Returns
        -------
        str
            A word pressed meanwhile (``"start"``, ``"abort"``, ``"quit"``, ``"repeat"``,
            ``"skip"``) that ended the hold early, else ``""``.
        """
        self._last_score = (float(rmse_deg), tuple(extra_lines))
        self.renderer.draw_score(self.screen.surface, rmse_deg, extra_lines)
        self.screen.flip()
        if auto or hold_s <= 0:
            return ""
        return self._hold(hold_s, ("start", "abort", "quit", "repeat", "skip"))
