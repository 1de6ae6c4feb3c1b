"""Scripted stick profiles for a stand-in device: constant, sine, step, or a CSV file.

Evaluation is pure: ``script.value(t) -> (angle_deg, pressed)``. Only
:func:`load_csv_waveform` reads a file.

Spec strings (as ``trackexp simstick --script`` takes them)::

    constant:3           3 deg
    sine:5,0.5           5 deg amplitude, 0.5 Hz
    step:10,4            0 deg until t = 10 s, then 4 deg
    path/to/file.csv     columns t, angle[, button]; angle linearly interpolated,
                         button (0/1) held from its row on
"""

from __future__ import annotations

import bisect
import csv
import io
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

__all__ = [
    "Constant",
    "CsvWaveform",
    "Presses",
    "Script",
    "Sine",
    "Step",
    "Waveform",
    "load_csv_waveform",
    "parse_waveform",
]


@dataclass(frozen=True, slots=True)
class Constant:
    """A constant deflection."""

    angle_deg: float

    def angle(self, t: float) -> float:
        return self.angle_deg

    def button(self, t: float) -> bool | None:
        return None


@dataclass(frozen=True, slots=True)
class Sine:
    """``amplitude_deg * sin(2 pi freq_hz t)``."""

    amplitude_deg: float
    freq_hz: float

    def angle(self, t: float) -> float:
        return self.amplitude_deg * math.sin(2.0 * math.pi * self.freq_hz * t)

    def button(self, t: float) -> bool | None:
        return None


@dataclass(frozen=True, slots=True)
class Step:
    """``before_deg`` until ``time_s``, ``value_deg`` from then on."""

    time_s: float
    value_deg: float
    before_deg: float = 0.0

    def angle(self, t: float) -> float:
        return self.value_deg if t >= self.time_s else self.before_deg

    def button(self, t: float) -> bool | None:
        return None


@dataclass(frozen=True, slots=True)
class CsvWaveform:
    """Samples ``(t, angle[, button])``: angle interpolated linearly, held outside the range;
    button held from its sample on (None where the file has no button column)."""

    t: tuple[float, ...]
    angle_deg: tuple[float, ...]
    pressed: tuple[bool, ...] | None = None

    def __post_init__(self) -> None:
        if not self.t:
            raise ValueError("a CSV script needs at least one row")
        if len(self.angle_deg) != len(self.t) or (
            self.pressed is not None and len(self.pressed) != len(self.t)
        ):
            raise ValueError("CSV script columns differ in length")
        if any(b <= a for a, b in zip(self.t, self.t[1:], strict=False)):
            raise ValueError("CSV script times must increase strictly")

    def angle(self, t: float) -> float:
        i = bisect.bisect_right(self.t, t)
        if i == 0:
            return self.angle_deg[0]
        if i == len(self.t):
            return self.angle_deg[-1]
        t0, t1 = self.t[i - 1], self.t[i]
        a0, a1 = self.angle_deg[i - 1], self.angle_deg[i]
        return a0 + (a1 - a0) * (t - t0) / (t1 - t0)

    def button(self, t: float) -> bool | None:
        if self.pressed is None:
            return None
        i = bisect.bisect_right(self.t, t)
        return self.pressed[i - 1] if i > 0 else False


Waveform = Constant | Sine | Step | CsvWaveform


@dataclass(frozen=True, slots=True)
class Presses:
    """Button held down for ``duration_s`` from each of ``times_s``."""

    times_s: tuple[float, ...] = ()
    duration_s: float = 0.3

    def __post_init__(self) -> None:
        if not self.duration_s > 0:
            raise ValueError(f"press duration must be > 0 s, got {self.duration_s}")

    def pressed(self, t: float) -> bool:
        return any(start <= t < start + self.duration_s for start in self.times_s)


@dataclass(frozen=True, slots=True)
class Script:
    """A waveform plus button presses: ``value(t) -> (angle_deg, pressed)``.

    The button is pressed when a scheduled press is on or the waveform's own button
    column (CSV) says so.
    """

    waveform: Waveform
    presses: Presses = field(default_factory=Presses)

    def value(self, t: float) -> tuple[float, bool]:
        own = self.waveform.button(t)
        return self.waveform.angle(t), bool(own) or self.presses.pressed(t)

    script_value = value
    __call__ = value


def _numbers(spec: str, text: str, count: int) -> list[float]:
    parts = [p.strip() for p in text.split(",")] if text else []
    if len(parts) != count:
        raise ValueError(f"script {spec!r}: expected {count} comma-separated number(s)")
    try:
        values = [float(p) for p in parts]
    except ValueError:
        raise ValueError(f"script {spec!r}: expected numbers, got {text!r}") from None
    if not all(math.isfinite(v) for v in values):
        raise ValueError(f"script {spec!r}: numbers must be finite")
    return values


def parse_waveform(spec: str) -> Waveform:
    """``constant:A``, ``sine:A,F``, ``step:T,A`` or a CSV path -> waveform.

    Raises
    ------
    ValueError
        Naming the spec and what was expected.
    """
    kind, sep, rest = spec.partition(":")
    kind = kind.strip().lower()
    if sep and kind == "constant":
        return Constant(*_numbers(spec, rest, 1))
    if sep and kind == "sine":
        amplitude, freq = _numbers(spec, rest, 2)
        return Sine(amplitude, freq)
    if sep and kind == "step":
        time_s, value = _numbers(spec, rest, 2)
        return Step(time_s, value)
    if spec.lower().endswith(".csv"):
        return load_csv_waveform(Path(spec))
    raise ValueError(f"script {spec!r}: expected constant:A, sine:A,F, step:T,A or a .csv file")


def _parse_rows(rows: Sequence[Sequence[str]], source: str) -> CsvWaveform:
    t: list[float] = []
    angle: list[float] = []
    button: list[bool] = []
    has_button: bool | None = None
    for lineno, row in enumerate(rows, start=1):
        cells = [c.strip() for c in row]
        if not cells or not cells[0] or cells[0].startswith("#"):
            continue
        try:
            values = [float(c) for c in cells if c != ""]
        except ValueError:
            if not t:  # a header line
                continue
            raise ValueError(
                f"{source}: line {lineno}: expected numbers t, angle[, button]"
            ) from None
        if len(values) not in (2, 3):
            raise ValueError(f"{source}: line {lineno}: expected 2 or 3 columns t, angle[, button]")
        if has_button is None:
            has_button = len(values) == 3
        elif has_button != (len(values) == 3):
            raise ValueError(f"{source}: line {lineno}: every row needs the same columns")
        t.append(values[0])
        angle.append(values[1])
        if has_button:
            button.append(values[2] != 0.0)
    try:
        return CsvWaveform(tuple(t), tuple(angle), tuple(button) if has_button else None)
    except ValueError as exc:
        raise ValueError(f"{source}: {exc}") from None


def load_csv_waveform(path: Path) -> CsvWaveform:
    """Read a CSV script: rows ``t, angle_deg[, button]``; a header line is allowed."""
    from hardware.yamlio import read_text_utf8

    # a YamlFileError is a ValueError naming the file: missing, unreadable or not UTF-8
    text = read_text_utf8(path, "a CSV script (t, angle[, button])")
    rows = list(csv.reader(io.StringIO(text, newline="")))
    return _parse_rows(rows, str(path))
