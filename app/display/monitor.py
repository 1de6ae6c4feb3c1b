"""The experimenter's monitor: live traces of f_t, y, e, u and the button (``--monitor-window``).

What DUECA shows its experimenters: the last few seconds of the run as strip charts, one
strip per signal, drawn on any ``pygame.Surface`` (the second window's, or an off-screen
one in tests). Never touches ``pygame.display``: the window itself is
:class:`app.display.screen.MonitorWindow`.

Samples come from the loop's newest state, taken once per participant frame (so the traces
are at the display's refresh rate, not the loop rate: enough to see what the participant
does, and it never reads more of the shared ring than the display does).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import pygame

__all__ = ["CHANNELS", "Strip", "TraceMonitor"]


@dataclass(frozen=True)
class Strip:
    """One strip chart: a signal, its label and its fixed full scale (+/- ``scale``)."""

    name: str
    label: str
    scale: float
    color: tuple[int, int, int]


#: top to bottom; scales in degrees (u: the stick's +/-15 deg), the button 0..1
CHANNELS: tuple[Strip, ...] = (
    Strip("ft", "f_t [deg]", 2.0, (255, 255, 255)),
    Strip("y", "y [deg]", 2.0, (0, 200, 0)),
    Strip("e", "e [deg]", 2.0, (255, 160, 0)),
    Strip("u", "u [deg]", 15.0, (80, 160, 255)),
    Strip("button", "button", 1.0, (255, 60, 60)),
)
_BG = (15, 15, 15)
_GRID = (60, 60, 60)
_MARGIN = 90  # px left of the traces, for the labels


class TraceMonitor:
    """The last ``seconds`` of every channel, and how to draw them.

    Parameters
    ----------
    seconds : float
        Width of the time window.
    capacity : int
        Most samples kept (a ring; older ones drop out).
    """

    def __init__(self, seconds: float = 10.0, capacity: int = 4096) -> None:
        if not seconds > 0:
            raise ValueError(f"seconds = {seconds!r}: expected > 0")
        self.seconds = float(seconds)
        self._t = np.full(capacity, np.nan)
        self._v = {c.name: np.full(capacity, np.nan) for c in CHANNELS}
        self._n = 0
        self._font: pygame.font.Font | None = None

    def add(self, t: float, **values: float) -> None:
        """One sample at measurement time ``t``; ``values`` by channel name."""
        i = self._n % self._t.size
        self._t[i] = t
        for name, arr in self._v.items():
            arr[i] = float(values.get(name, math.nan))
        self._n += 1

    def add_row(self, row: Any) -> None:
        """One sample from a ring row (``t``, ``ft``, ``y``, ``e``, ``u``, ``button``)."""
        self.add(float(row["t"]), **{c.name: float(row[c.name]) for c in CHANNELS})

    def window(self) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """The samples of the last ``seconds``, oldest first."""
        n = min(self._n, self._t.size)
        start = self._n - n
        idx = (np.arange(start, self._n)) % self._t.size
        t = self._t[idx]
        if t.size:
            keep = t >= t[-1] - self.seconds
            idx, t = idx[keep], t[keep]
        return t, {name: arr[idx] for name, arr in self._v.items()}

    def points(self, size: tuple[int, int]) -> dict[str, list[tuple[int, int]]]:
        """Pixel polyline of each channel on a surface of ``size`` (pure geometry)."""
        w, h = size
        t, values = self.window()
        strip_h = h / len(CHANNELS)
        plot_w = max(1, w - _MARGIN - 4)
        out: dict[str, list[tuple[int, int]]] = {}
        t_end = t[-1] if t.size else 0.0
        for k, ch in enumerate(CHANNELS):
            mid = (k + 0.5) * strip_h
            half = 0.45 * strip_h
            if ch.name == "button":  # 0 at the strip's bottom, 1 near its top
                mid, half = (k + 0.9) * strip_h, -0.8 * strip_h
            v = values[ch.name]
            ok = np.isfinite(v) & np.isfinite(t)
            x = _MARGIN + (1.0 - (t_end - t[ok]) / self.seconds) * plot_w
            if ch.name == "button":
                y = mid + half * v[ok]
            else:
                y = mid - half * np.clip(v[ok] / ch.scale, -1.0, 1.0)
            out[ch.name] = [(round(a), round(b)) for a, b in zip(x, y, strict=True)]
        return out

    def draw(self, surface: pygame.Surface) -> None:
        """Background, strip labels and axes, then every trace."""
        if self._font is None:
            if not pygame.font.get_init():
                pygame.font.init()
            self._font = pygame.font.Font(None, 20)
        w, h = surface.get_size()
        surface.fill(_BG)
        strip_h = h / len(CHANNELS)
        for k, ch in enumerate(CHANNELS):
            zero = round((k + 0.9) * strip_h) if ch.name == "button" else round((k + 0.5) * strip_h)
            pygame.draw.line(surface, _GRID, (_MARGIN, zero), (w - 4, zero))
            label = f"{ch.label}" if ch.name == "button" else f"{ch.label} +/-{ch.scale:g}"
            surface.blit(self._font.render(label, True, ch.color), (4, round(k * strip_h) + 4))
        lines = self.points((w, h))
        for ch in CHANNELS:
            pts = lines[ch.name]
            if len(pts) >= 2:
                pygame.draw.lines(surface, ch.color, False, pts)
