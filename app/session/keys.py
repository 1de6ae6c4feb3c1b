"""The experimenter's keys on the terminal, read without blocking the display loop.

A daemon thread reads standard input and queues words (the vocabulary of
:meth:`app.display.screen.Screen.poll`). On a terminal (a TTY) it switches the terminal to
cbreak mode, so a single key press counts without Enter (Ctrl-C still interrupts), and puts
the terminal back on :meth:`TerminalKeys.stop`. On a pipe or a file it reads lines (the
scripted form: one answer per line, an empty line is Enter).

Why a thread: pygame's event loop must keep running in the main thread (the ready screen,
the frames of a run), so reading the terminal there would freeze the participant's display.
"""

from __future__ import annotations

import os
import queue
import select
import sys
import threading
from collections.abc import Callable
from types import TracebackType
from typing import Any, TextIO

__all__ = ["CHAR_WORDS", "EOF", "LINE_WORDS", "UNKNOWN", "TerminalKeys"]

#: one key in cbreak mode -> word
CHAR_WORDS: dict[str, str] = {
    " ": "start",
    "\n": "start",
    "\r": "start",
    "r": "repeat",
    "s": "skip",
    "q": "quit",
    "\x1b": "abort",
}
#: one line of scripted input -> word
LINE_WORDS: dict[str, str] = {
    "": "start",
    "start": "start",
    "r": "repeat",
    "repeat": "repeat",
    "s": "skip",
    "skip": "skip",
    "q": "quit",
    "quit": "quit",
}
#: queued when the input ended (a pipe closed): the session treats it as quit
EOF = "eof"
#: prefix of a queued unknown answer: ``"?what"``
UNKNOWN = "?"


class TerminalKeys:
    """Queue of words typed on the terminal (see the module docstring).

    Parameters
    ----------
    stream : text stream, optional
        Default ``sys.stdin``.
    """

    def __init__(self, stream: TextIO | None = None) -> None:
        self._stream = stream if stream is not None else sys.stdin
        self._queue: queue.Queue[str] = queue.Queue()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._saved: list[Any] | None = None  # termios attributes to restore
        self.is_tty = False

    def start(self) -> TerminalKeys:
        """Start reading (idempotent)."""
        if self._thread is not None:
            return self
        try:
            fd = self._stream.fileno()
            self.is_tty = os.isatty(fd)
        except (AttributeError, OSError, ValueError):
            fd, self.is_tty = -1, False
        target: Callable[[int], None]
        if self.is_tty:
            import termios
            import tty

            self._saved = termios.tcgetattr(fd)
            tty.setcbreak(fd)
            target = self._read_keys
        else:
            target = self._read_lines
        self._thread = threading.Thread(
            target=target, args=(fd,), name="trackexp-keys", daemon=True
        )
        self._thread.start()
        return self

    def _read_keys(self, fd: int) -> None:
        while not self._stop.is_set():
            ready, _, _ = select.select([fd], [], [], 0.1)
            if not ready:
                continue
            try:
                data = os.read(fd, 32)
            except OSError:
                data = b""
            if not data:
                self._queue.put(EOF)
                return
            for ch in data.decode("utf-8", "replace").lower():
                word = CHAR_WORDS.get(ch)
                if word is not None:
                    self._queue.put(word)

    def _read_lines(self, _fd: int) -> None:
        while not self._stop.is_set():
            try:
                line = self._stream.readline()
            except (OSError, ValueError):  # closed, or not readable at all
                line = ""
            if not line:
                self._queue.put(EOF)
                return
            text = line.strip().lower()
            word = LINE_WORDS.get(text)
            self._queue.put(word if word is not None else UNKNOWN + line.strip())

    def words(self) -> list[str]:
        """Everything typed since the last call (never blocks); unknown answers dropped."""
        out: list[str] = []
        while True:
            try:
                w = self._queue.get_nowait()
            except queue.Empty:
                return out
            if w == EOF:
                # keep the end of input for the decision that comes next
                self._queue.put(w)
                return out
            if not w.startswith(UNKNOWN):
                out.append(w)

    def get(self, timeout_s: float | None = None) -> str | None:
        """The next word (``EOF``, or ``"?text"`` for an unknown answer); None on timeout."""
        try:
            w = self._queue.get(timeout=timeout_s)
        except queue.Empty:
            return None
        if w == EOF:
            self._queue.put(w)  # every later call sees the end of input too
        return w

    def stop(self) -> None:
        """Stop reading and put the terminal back as it was (idempotent)."""
        self._stop.set()
        if self._saved is not None:
            import termios

            try:
                termios.tcsetattr(self._stream.fileno(), termios.TCSADRAIN, self._saved)
            except (OSError, ValueError):
                pass
            self._saved = None

    def __enter__(self) -> TerminalKeys:
        return self.start()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.stop()
