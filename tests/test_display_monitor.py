"""The experimenter's trace monitor: strip geometry (known answers) and the real drawing."""

from __future__ import annotations

import math

import pygame
import pytest

from app.display.geometry import DisplayGeometry
from app.display.monitor import CHANNELS, TraceMonitor
from app.display.screen import MonitorWindow, Screen

SIZE = (590, 500)  # 5 strips of 100 px; traces from x = 90 to 90 + 496


def test_strip_geometry_known_points() -> None:
    m = TraceMonitor(seconds=10.0)
    m.add(-12.0, ft=1.0, y=1.0, e=1.0, u=1.0, button=1.0)  # older than the window: dropped
    m.add(-5.0, ft=0.0, y=-2.0, e=4.0, u=0.0, button=0.0)
    m.add(5.0, ft=2.0, y=1.0, e=-1.0, u=15.0, button=1.0)
    pts = m.points(SIZE)
    plot_w = 590 - 90 - 4
    # t = 5 is the newest: the right end; t = -5 is 10 s back: the left end
    assert pts["ft"] == [(90, 50), (90 + plot_w, 5)]  # 0 at mid, +2 (full scale) at the top
    assert pts["y"] == [(90, 195), (90 + plot_w, round(150 - 22.5))]  # -2 at the bottom
    assert pts["e"][0] == (90, 205)  # beyond full scale: clipped at the strip's edge
    assert pts["u"] == [(90, 350), (90 + plot_w, 305)]  # the stick's +/-15 deg
    assert pts["button"] == [(90, 490), (90 + plot_w, 410)]  # released low, pressed high


def test_monitor_window_draws_the_traces() -> None:
    geom = DisplayGeometry(screen_w=320, screen_h=200, px_per_deg=10.0)
    with Screen.open("offscreen", geom, nominal_hz=60.0):
        win = MonitorWindow.open((590, 500))
        try:
            m = TraceMonitor(seconds=10.0)
            for k in range(601):
                t = k / 60.0
                m.add(t, ft=math.sin(t), y=0.0, e=math.sin(t), u=-7.5, button=float(t > 5))
            m.draw(win.surface)
            win.flip()
            surf = win.surface
            colours = {c.name: c.color for c in CHANNELS}
            for name, pts in m.points(surf.get_size()).items():
                for x, y in pts[:: len(pts) // 7]:
                    assert tuple(surf.get_at((x, y)))[:3] == colours[name], (name, x, y)
            # u = -7.5 deg is half way down its strip: row 350 + 22.5
            assert m.points(surf.get_size())["u"][0][1] == round(350 + 22.5)
        finally:
            win.close()


def test_monitor_window_needs_the_screen_first() -> None:
    from app.errors import UserError

    if pygame.display.get_init():
        pygame.display.quit()
    with pytest.raises(UserError, match="participant's screen must be open first"):
        MonitorWindow.open()
