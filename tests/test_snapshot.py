"""``trackexp snapshot``: a recorded tick rendered exactly as the run showed it."""

from __future__ import annotations

import os

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")

import numpy as np
import pygame
import pytest

from app.cli.main import main
from app.display.geometry import DisplayGeometry
from app.display.presenter import Presenter
from app.display.renderer import Renderer
from app.display.screen import Screen
from app.record.hdf5 import write_record
from app.record.layout import REQUIRED_ATTRS

GEOM = DisplayGeometry(
    screen_w=800,
    screen_h=600,
    px_per_deg=45.5,
    target_size_px=36,
    follower_size_px=14,
    target_color=(240, 240, 255),
    follower_color=(20, 210, 40),
    background=(8, 8, 8),
    sign=-1,
)


def base_attrs(display: str) -> dict:
    values = {
        "schema_version": 1,
        "participant": "P01",
        "display": display,
        "case": "P12F2" if display == "pursuit" else "C12F2",
        "G": 100.0,
        "realization": 2,
        "run_in_s": 5.0,
        "M_s": 35.0,
        "rate_hz": 100.0,
        "run_index": 0,
        "session": "",
        "training": False,
        "complete": True,
        "valid": True,
        "rmse_deg": 0.7,
        "config_yaml": "{}\n",
        "software_version": "0.1.0",
        "start_time_utc": "2024-01-01T00:00:00Z",
    }
    assert set(REQUIRED_ATTRS) <= set(values)
    return values


def make_record(tmp_path, display="pursuit", geom=GEOM, n=50, name="run.h5", **extra):
    t = np.arange(n) / 100.0 - 0.1
    ft = 3.0 * np.sin(2 * np.pi * 0.4 * t)
    y = 0.8 * ft - 0.3
    data = {"t": t, "ft": ft, "y": y, "e": ft - y, "timing/tick": np.arange(n)}
    attrs = {**base_attrs(display), **geom.to_attrs(), **extra}
    return write_record(tmp_path / name, attrs, data), ft, y


def load_px(path) -> np.ndarray:
    img = pygame.image.load(str(path))
    return pygame.surfarray.array3d(img)


@pytest.mark.parametrize("display", ["compensatory", "pursuit"])
def test_snapshot_equals_direct_render(tmp_path, capsys, display):
    rec, ft, y = make_record(tmp_path, display)
    out = tmp_path / "tick17.png"
    assert (
        main(["snapshot", "--record", str(rec), "--tick", "17", "--out", str(out), "--bare"]) == 0
    )
    assert capsys.readouterr().out.strip().endswith("tick17.png")
    direct = pygame.Surface((800, 600))
    _target, follower = Renderer(GEOM).draw_run(direct, display, float(ft[17]), float(y[17]))
    snap = load_px(out)
    assert snap.shape == (800, 600, 3)
    assert np.array_equal(snap, pygame.surfarray.array3d(direct))
    # and it is the recorded geometry, not the default one: the follower is 14 px wide
    green = np.all(snap == np.array(GEOM.follower_color, dtype=snap.dtype), axis=2)
    xs = np.flatnonzero(green.any(axis=1))
    assert (xs[0], xs[-1] + 1) == (follower.x, follower.right)
    assert follower.w == 14


def test_snapshot_equals_what_the_run_showed(tmp_path):
    """Run the presenter on a recorded trajectory; the last frame equals the snapshot."""
    n = 12
    t = np.arange(n) / 100.0
    ft = np.linspace(-2.0, 3.0, n)
    y = np.linspace(0.5, 1.0, n)
    screen = Screen.open("offscreen", GEOM, nominal_hz=1000.0)
    try:
        p = Presenter(screen, Renderer(GEOM), "compensatory", paced=False)
        k = {"i": 0}

        def source():
            i = k["i"]
            k["i"] += 1
            return (i, float(t[i]), float(ft[i]), float(y[i]), 0)

        log = p.run_frames(source, done=lambda: k["i"] == n)
        shown = pygame.surfarray.array3d(screen.surface)
    finally:
        screen.close()
    data = {"t": t, "ft": ft, "y": y, "timing/tick": np.arange(n), **log.record_data()}
    rec = write_record(tmp_path / "run.h5", {**base_attrs("compensatory"), **GEOM.to_attrs()}, data)
    last = int(log.tick[-1])
    assert last == n - 1
    out = tmp_path / "last.png"
    assert (
        main(["snapshot", "--record", str(rec), "--tick", str(last), "--out", str(out), "--bare"])
        == 0
    )
    assert np.array_equal(load_px(out), shown)


def test_tick_out_of_range(tmp_path, capsys):
    rec, _, _ = make_record(tmp_path, n=20)
    out = tmp_path / "x.png"
    assert main(["snapshot", "--record", str(rec), "--tick", "20", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "run.h5" in err and "tick 20" in err and "0..19" in err
    assert not out.exists()
    assert main(["snapshot", "--record", str(rec), "--tick", "-1", "--out", str(out)]) == 2


def test_record_without_geometry(tmp_path, capsys):
    attrs = base_attrs("pursuit")
    rec = write_record(tmp_path / "old.h5", attrs, {"ft": [0.0], "y": [0.0]})
    out = tmp_path / "x.png"
    assert main(["snapshot", "--record", str(rec), "--tick", "0", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "old.h5" in err and "px_per_deg" in err and "missing" in err


def test_not_a_record_and_bad_output(tmp_path, capsys):
    junk = tmp_path / "junk.h5"
    junk.write_bytes(b"not hdf5")
    out = tmp_path / "x.png"
    assert main(["snapshot", "--record", str(junk), "--tick", "0", "--out", str(out)]) == 2
    assert "junk.h5" in capsys.readouterr().err
    rec, _, _ = make_record(tmp_path)
    bad = tmp_path / "x.txt"
    assert main(["snapshot", "--record", str(rec), "--tick", "0", "--out", str(bad)]) == 2
    assert "x.txt" in capsys.readouterr().err
    nodir = tmp_path / "nope" / "x.png"
    assert main(["snapshot", "--record", str(rec), "--tick", "0", "--out", str(nodir)]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_bad_display_attribute(tmp_path, capsys):
    rec, _, _ = make_record(tmp_path, display="preview")
    out = tmp_path / "x.png"
    assert main(["snapshot", "--record", str(rec), "--tick", "0", "--out", str(out)]) == 2
    assert "preview" in capsys.readouterr().err


def test_snapshot_caption_and_scale_bar(tmp_path):
    from app.cli.snapshot import CAPTION_PX, scale_bar_deg

    rec, ft, y = make_record(tmp_path, "pursuit")
    out = tmp_path / "cap.png"
    assert main(["snapshot", "--record", str(rec), "--tick", "17", "--out", str(out)]) == 0
    snap = load_px(out)
    assert snap.shape == (800, 600 + CAPTION_PX, 3)
    direct = pygame.Surface((800, 600))
    Renderer(GEOM).draw_run(direct, "pursuit", float(ft[17]), float(y[17]))
    # the frame above the caption is the frame, pixel for pixel
    assert np.array_equal(snap[:, :600], pygame.surfarray.array3d(direct))
    strip = snap[:, 600:]
    dark = np.all(strip < 80, axis=2)
    assert dark[:, : CAPTION_PX - 30].sum() > 500  # two lines of text
    # the scale bar: a solid black run whose length is the bar's degrees times px_per_deg
    bar_row = dark[:, CAPTION_PX - 13]
    xs = np.flatnonzero(bar_row)
    run = xs[: np.argmax(np.diff(np.append(xs, xs[-1] + 10)) > 1) + 1]
    deg = scale_bar_deg(GEOM.px_per_deg, 800)
    assert (run[0], run[-1] + 1 - run[0]) == (8, round(deg * GEOM.px_per_deg))
