"""Shared test helpers: running the CLI in a subprocess."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any
from uuid import uuid4

import can
import pytest

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")
os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
os.environ.setdefault("MPLBACKEND", "Agg")

ROOT = Path(__file__).resolve().parents[1]


def cli(*args: str, timeout: float = 120, check: bool = True) -> subprocess.CompletedProcess[str]:
    """Run ``python -m app ARGS`` and return the finished process."""
    p = subprocess.run(
        [sys.executable, "-m", "app", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=ROOT,
    )
    if check and p.returncode != 0:
        raise AssertionError(f"trackexp {' '.join(args)} -> {p.returncode}\n{p.stdout}\n{p.stderr}")
    return p


@pytest.fixture
def run_cli():
    return cli


def run_args(
    out: Path | str,
    *,
    display: str = "compensatory",
    G: str = "0",
    realization: str = "1",
    run_in: str = "5",
    screen: str = "none",
    fast: bool = False,
    extra: tuple[str, ...] | list[str] = (),
) -> list[str]:
    """Arguments of ``trackexp run`` with the simulated stick (flags given later win)."""
    args = [
        "run",
        "--display",
        display,
        "--G",
        G,
        "--realization",
        realization,
        "--run-in",
        run_in,
        "--stick",
        "sim",
        "--screen",
        screen,
        "--out",
        str(out),
    ]
    return [*args, *(["--fast"] if fast else []), *extra]


def start(*args: str) -> subprocess.Popen[bytes]:
    """Start ``python -m app ARGS`` in its own process group (to kill it and its children)."""
    return subprocess.Popen(
        [sys.executable, "-m", "app", *args],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        start_new_session=True,
    )


def wait_for_file(folder: Path, pattern: str, timeout: float = 60.0) -> Path:
    """The first file matching ``pattern`` in ``folder``, waiting for it to appear."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        found = sorted(folder.glob(pattern)) if folder.exists() else []
        if found:
            return found[0]
        time.sleep(0.02)
    raise AssertionError(f"no {pattern} appeared in {folder} within {timeout:g} s")


def wait_group_gone(pgid: int, timeout: float = 5.0) -> bool:
    """True once no process of the group is left; kills the group and says False otherwise."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        try:
            os.killpg(pgid, 0)
        except ProcessLookupError:
            return True
        time.sleep(0.05)
    os.killpg(pgid, signal.SIGKILL)
    return False


def wait_for(predicate: Callable[[], Any], timeout_s: float = 5.0) -> Any:
    """Poll until ``predicate()`` is truthy: a guard against hanging, not a timing check."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.001)
    raise AssertionError("condition not reached within the guard timeout")


@pytest.fixture
def channel() -> str:
    """A virtual CAN channel no other test uses."""
    return f"test-{uuid4()}"


@pytest.fixture
def buses() -> Iterator[Callable[..., can.BusABC]]:
    """Opens virtual buses and shuts every one of them down after the test."""
    opened: list[can.BusABC] = []

    def make(channel: str, **kwargs: Any) -> can.BusABC:
        bus = can.Bus(interface="virtual", channel=channel, **kwargs)
        opened.append(bus)
        return bus

    yield make
    for bus in opened:
        bus.shutdown()


# --------------------------------------------------------------------------- a real X server


class XServer:
    """A running Xvfb (and window manager): ``env`` runs a client on it."""

    def __init__(self, display: str, width: int, height: int, wm: str) -> None:
        self.display = display
        self.width = width
        self.height = height
        self.wm = wm

    @property
    def env(self) -> dict[str, str]:
        """The environment of a client of this server (SDL on its X11 driver)."""
        env = dict(os.environ)
        env.update(DISPLAY=self.display, SDL_VIDEODRIVER="x11")
        return env

    def run(self, *args: str, timeout: float = 30, check: bool = True) -> str:
        """Run an X client (xdotool, xwininfo, xwd ...) on this server; its stdout."""
        p = subprocess.run(
            list(args), env=self.env, capture_output=True, timeout=timeout, check=False
        )
        if check and p.returncode != 0:
            raise AssertionError(f"{' '.join(args)} -> {p.returncode}: {p.stderr!r}")
        return p.stdout.decode("latin-1")


#: window managers tried in order (the first one on PATH runs)
WINDOW_MANAGERS = ("openbox", "fluxbox")


def _start_xvfb(width: int, height: int) -> tuple[subprocess.Popen[bytes], str]:
    """Xvfb on a free display number: Xvfb picks it itself (-displayfd) and says which."""
    r, w = os.pipe()
    args = ["Xvfb", "-displayfd", str(w), "-screen", "0", f"{width}x{height}x24"]
    proc = subprocess.Popen(
        [*args, "-nolisten", "tcp", "-noreset"],
        pass_fds=(w,),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    os.close(w)
    data = b""
    with os.fdopen(r, "rb") as f:
        while not data.endswith(b"\n"):
            chunk = f.read(1)
            if not chunk:
                break
            data += chunk
    if not data.strip():
        proc.kill()
        proc.wait()
        raise AssertionError("Xvfb did not start (no display number on -displayfd)")
    return proc, f":{int(data)}"


def _stop(proc: subprocess.Popen[bytes]) -> None:
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


@pytest.fixture
def xserver(request: pytest.FixtureRequest) -> Iterator[XServer]:
    """Xvfb on a free display with a window manager; both stopped after the test.

    The size is 800x600 unless the test is marked ``@pytest.mark.xsize(w, h)``. Skips
    (saying why) when Xvfb is not installed: ``.ci/run`` installs it.
    """
    import shutil

    if shutil.which("Xvfb") is None:
        pytest.skip("Xvfb not on PATH (apt-get install xvfb xdotool openbox x11-utils)")
    for tool in ("xdotool", "xwininfo", "xwd"):
        if shutil.which(tool) is None:
            pytest.skip(f"{tool} not on PATH (apt-get install xdotool x11-utils x11-apps)")
    marker = request.node.get_closest_marker("xsize")
    width, height = marker.args if marker else (800, 600)
    xvfb, display = _start_xvfb(width, height)
    wm_name = next((w for w in WINDOW_MANAGERS if shutil.which(w)), "")
    server = XServer(display, width, height, wm_name)
    wm = None
    try:
        if wm_name:
            wm = subprocess.Popen(
                [wm_name], env=server.env, stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL, start_new_session=True,
            )  # fmt: skip
            # the window manager is up once it has announced itself on the root window
            end = time.monotonic() + 30.0
            while "_NET_SUPPORTING_WM_CHECK(WINDOW)" not in server.run(
                "xprop", "-root", "_NET_SUPPORTING_WM_CHECK", check=False
            ):
                if time.monotonic() > end or wm.poll() is not None:
                    raise AssertionError(f"{wm_name} did not come up on {display}")
                time.sleep(0.1)
        yield server
    finally:
        if wm is not None:
            _stop(wm)
        _stop(xvfb)
