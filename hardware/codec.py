"""Pure CAN codec: frames to stick / button readings and back, through a cantools database.

No byte layout is written here: every bit position, length, sign and scale comes from the
DBC file; this module only adds what a DBC cannot say (which signal is the stick, what its
error codes mean, how J1939 tells the side of a magnitude) and dispatches frames on
``(PGN, source address)`` because cantools matches frame ids exactly.

Everything is immutable and free of I/O, like cantools itself: a bus is never created here.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Literal, NamedTuple

import cantools.database.can as cdb
from cantools.database.errors import DecodeError, EncodeError

__all__ = [
    "J1939_ID_MASK",
    "ButtonBinding",
    "ButtonReading",
    "Frame",
    "Profile",
    "Reading",
    "StickBinding",
    "StickReading",
    "j1939_pgn",
]

#: bits of a 29-bit id that carry PGN and source address (the 3 priority bits are ignored)
J1939_ID_MASK = 0x03FFFFFF

ReadingStatus = Literal["ok", "error_value", "not_available"]

# J1939 2-bit status values (SAE J1939-71 discrete parameters)
_J1939_OFF, _J1939_ON, _J1939_ERROR, _J1939_NA = 0, 1, 2, 3


def j1939_pgn(arbitration_id: int) -> int:
    """Parameter group number of a 29-bit J1939 id.

    For PDU1 formats (PF < 240) the PS byte is a destination address, not part of the PGN.
    """
    pgn = (arbitration_id >> 8) & 0x3FFFF
    if (pgn >> 8) & 0xFF < 240:
        pgn &= 0x3FF00
    return pgn


class Frame(NamedTuple):
    """One CAN frame to send: ``can.Message(arbitration_id=..., is_extended_id=..., data=...)``."""

    arbitration_id: int
    is_extended: bool
    data: bytes


@dataclass(frozen=True, slots=True)
class StickReading:
    """A decoded stick frame.

    Attributes
    ----------
    angle_deg : float
        Deflection in degrees, positive to the right; 0.0 when ``status`` is not ``"ok"``.
    status : {"ok", "error_value", "not_available"}
        What the device said about the value.
    detail : str
        Why the value is not ok (empty when ok).
    """

    angle_deg: float
    status: ReadingStatus = "ok"
    detail: str = ""

    @property
    def valid(self) -> bool:
        return self.status == "ok"


@dataclass(frozen=True, slots=True)
class ButtonReading:
    """A decoded button frame; ``pressed`` is False when ``status`` is not ``"ok"``."""

    pressed: bool
    status: ReadingStatus = "ok"
    detail: str = ""

    @property
    def valid(self) -> bool:
        return self.status == "ok"


Reading = StickReading | ButtonReading


def _all_ones(signal: cdb.Signal) -> int:
    return int((1 << signal.length) - 1)


def _raw_range(signal: cdb.Signal) -> tuple[int, int]:
    if signal.is_signed:
        return -(1 << (signal.length - 1)), (1 << (signal.length - 1)) - 1
    return 0, _all_ones(signal)


def _to_raw(signal: cdb.Signal, physical: float) -> int:
    """Physical value to raw through the DBC's conversion, clipped to what the bits can hold."""
    lo, hi = _raw_range(signal)
    raw = int(signal.scaled_to_raw(physical))
    return min(max(raw, lo), hi)


def _first_not_in(values: frozenset[int], signal: cdb.Signal) -> int:
    lo, hi = _raw_range(signal)
    for candidate in (0, hi, *range(lo, hi + 1)):
        if candidate not in values:
            return int(candidate)
    raise ValueError(f"signal {signal.name} has no raw value outside {sorted(values)}")


@dataclass(frozen=True, slots=True)
class StickBinding:
    """Which signal of which message is the stick, and how to read it.

    Attributes
    ----------
    message : cantools Message
        The DBC message carrying the stick.
    signal : str
        Signal with the deflection (``linear``) or its magnitude (``j1939_magnitude``).
    deg_per_unit : float
        Degrees per physical unit of ``signal`` (after the DBC's own scaling); the sign of the
        mapping is folded in, so ``angle_deg = deg_per_unit * physical``.
    source_address : int or None
        J1939 source address; None: the frame id must match the DBC exactly.
    encoding : {"linear", "j1939_magnitude"}
        ``linear``: signed value. ``j1939_magnitude``: unsigned magnitude whose side comes
        from ``negative_signal`` / ``positive_signal`` (J1939 lever status bits).
    valid_signal, valid_values
        Optional validity flag signal and the raw values meaning "valid".
    error_values, not_available_values
        Raw values of ``signal`` meaning error / not available.
    max_valid : float or None
        Largest physical magnitude accepted as a measurement (J1939: 100 %); above is an error.
    negative_signal, positive_signal, neutral_signal
        J1939 lever status signals (``j1939_magnitude`` only; ``neutral_signal`` only encoded).
    """

    message: cdb.Message
    signal: str
    deg_per_unit: float
    source_address: int | None = None
    encoding: Literal["linear", "j1939_magnitude"] = "linear"
    valid_signal: str | None = None
    valid_values: frozenset[int] = frozenset({1})
    error_values: frozenset[int] = frozenset()
    not_available_values: frozenset[int] = frozenset()
    max_valid: float | None = None
    negative_signal: str | None = None
    positive_signal: str | None = None
    neutral_signal: str | None = None

    @property
    def resolution_deg(self) -> float:
        """Smallest angle step the wire format can carry."""
        return abs(self.message.get_signal_by_name(self.signal).scale * self.deg_per_unit)

    def decode(self, raw: Mapping[str, int | float]) -> StickReading:
        """Reading from the raw (unscaled) signal values of one frame."""
        if self.valid_signal is not None and int(raw[self.valid_signal]) not in self.valid_values:
            return StickReading(
                0.0, "error_value", f"{self.valid_signal}={int(raw[self.valid_signal])}"
            )
        value = raw[self.signal]
        if value in self.not_available_values:
            return StickReading(0.0, "not_available", f"{self.signal}={value}")
        if value in self.error_values:
            return StickReading(0.0, "error_value", f"{self.signal}={value}")
        sig = self.message.get_signal_by_name(self.signal)
        scaled = sig.raw_to_scaled(value, decode_choices=False)
        assert isinstance(scaled, int | float)  # decode_choices=False: never a choice name
        physical = float(scaled)
        if self.max_valid is not None and abs(physical) > self.max_valid:
            return StickReading(
                0.0, "error_value", f"{self.signal}={physical:g} beyond {self.max_valid:g}"
            )
        if self.encoding == "j1939_magnitude":
            assert self.negative_signal is not None and self.positive_signal is not None
            neg, pos = int(raw[self.negative_signal]), int(raw[self.positive_signal])
            for name, status in ((self.negative_signal, neg), (self.positive_signal, pos)):
                if status == _J1939_NA:
                    return StickReading(0.0, "not_available", f"{name}=11")
                if status == _J1939_ERROR:
                    return StickReading(0.0, "error_value", f"{name}=10")
            if neg == _J1939_ON and pos == _J1939_ON:
                return StickReading(0.0, "error_value", "both lever sides reported")
            if neg == _J1939_ON:
                physical = -physical
            elif pos != _J1939_ON and physical != 0.0:
                return StickReading(0.0, "error_value", "magnitude without a lever side")
        # + 0.0 turns -0.0 (a sign flip of neutral) into 0.0
        return StickReading(self.deg_per_unit * physical + 0.0)

    def encode_values(self, angle_deg: float, valid: bool) -> dict[str, int]:
        """Raw signal values that say ``angle_deg`` (or an error value when not ``valid``)."""
        sig = self.message.get_signal_by_name(self.signal)
        values: dict[str, int] = {}
        if self.valid_signal is not None:
            vsig = self.message.get_signal_by_name(self.valid_signal)
            values[self.valid_signal] = (
                min(self.valid_values) if valid else _first_not_in(self.valid_values, vsig)
            )
        if not valid and self.valid_signal is None:
            if not self.error_values:
                raise ValueError(
                    f"stick signal {self.signal} has no error value and no valid_signal: "
                    "an invalid stick cannot be encoded"
                )
            values[self.signal] = min(self.error_values)
            if self.encoding == "j1939_magnitude":
                for name in (self.negative_signal, self.positive_signal, self.neutral_signal):
                    if name is not None:
                        values[name] = _J1939_ERROR
            return values
        physical = angle_deg / self.deg_per_unit
        if self.encoding == "j1939_magnitude":
            raw = _to_raw(sig, abs(physical))
            side_neg = raw != 0 and physical < 0
            side_pos = raw != 0 and physical > 0
            assert self.negative_signal is not None and self.positive_signal is not None
            values[self.signal] = raw
            values[self.negative_signal] = _J1939_ON if side_neg else _J1939_OFF
            values[self.positive_signal] = _J1939_ON if side_pos else _J1939_OFF
            if self.neutral_signal is not None:
                values[self.neutral_signal] = _J1939_ON if raw == 0 else _J1939_OFF
        else:
            values[self.signal] = _to_raw(sig, physical)
        return values


@dataclass(frozen=True, slots=True)
class ButtonBinding:
    """Which signal of which message is the detection button.

    ``encoding="j1939_status"``: 2-bit J1939 status (00 released, 01 pressed, 10 error,
    11 not available). ``encoding="bit"``: raw values in ``pressed_values`` /
    ``released_values``; anything else is an error value.
    """

    message: cdb.Message
    signal: str
    source_address: int | None = None
    encoding: Literal["bit", "j1939_status"] = "bit"
    pressed_values: frozenset[int] = frozenset({1})
    released_values: frozenset[int] = frozenset({0})
    valid_signal: str | None = None
    valid_values: frozenset[int] = frozenset({1})

    def decode(self, raw: Mapping[str, int | float]) -> ButtonReading:
        """Reading from the raw (unscaled) signal values of one frame."""
        if self.valid_signal is not None and int(raw[self.valid_signal]) not in self.valid_values:
            return ButtonReading(
                False, "error_value", f"{self.valid_signal}={int(raw[self.valid_signal])}"
            )
        value = int(raw[self.signal])
        if self.encoding == "j1939_status":
            if value == _J1939_NA:
                return ButtonReading(False, "not_available", f"{self.signal}=11")
            if value == _J1939_ERROR:
                return ButtonReading(False, "error_value", f"{self.signal}=10")
            return ButtonReading(value == _J1939_ON)
        if value in self.pressed_values:
            return ButtonReading(True)
        if value in self.released_values:
            return ButtonReading(False)
        return ButtonReading(False, "error_value", f"{self.signal}={value}")

    def encode_values(self, pressed: bool) -> dict[str, int]:
        """Raw signal values that say ``pressed``."""
        values: dict[str, int] = {}
        if self.valid_signal is not None:
            values[self.valid_signal] = min(self.valid_values)
        if self.encoding == "j1939_status":
            values[self.signal] = _J1939_ON if pressed else _J1939_OFF
        else:
            values[self.signal] = min(self.pressed_values if pressed else self.released_values)
        return values


_DispatchKey = tuple[bool, int, int]  # (is_extended, id or PGN, source address or -1)


def _key(message: cdb.Message, source_address: int | None) -> _DispatchKey:
    if source_address is None:
        return (message.is_extended_frame, message.frame_id, -1)
    return (True, j1939_pgn(message.frame_id), source_address)


def _frame_id(message: cdb.Message, source_address: int | None) -> int:
    if source_address is None:
        return message.frame_id
    return (message.frame_id & ~0xFF) | source_address


@dataclass(frozen=True, slots=True)
class _Route:
    message: cdb.Message
    stick: StickBinding | None
    button: ButtonBinding | None


def _bad_frame(route: _Route, detail: str) -> tuple[Reading, ...]:
    """Error readings for every binding a frame carries (a fault, never an exception)."""
    bad: list[Reading] = []
    if route.stick is not None:
        bad.append(StickReading(0.0, "error_value", detail))
    if route.button is not None:
        bad.append(ButtonReading(False, "error_value", detail))
    return tuple(bad)


@dataclass(frozen=True)
class Profile:
    """A wire format for the stick and the button; build it with ``hardware.profiles``.

    Attributes
    ----------
    name : str
        Built-in name or the mapping file's path.
    database : cantools Database
        The DBC the bindings point into.
    stick, button : StickBinding, ButtonBinding
    max_deflection_deg : float
        Stick limit; encoding clips to it (the real stick cannot go further).
    """

    name: str
    database: cdb.Database
    stick: StickBinding
    button: ButtonBinding
    max_deflection_deg: float = 15.0

    def __post_init__(self) -> None:
        routes: dict[_DispatchKey, _Route] = {}
        skey = _key(self.stick.message, self.stick.source_address)
        bkey = _key(self.button.message, self.button.source_address)
        if skey == bkey and self.stick.message is not self.button.message:
            raise ValueError(
                f"stick message {self.stick.message.name} and button message "
                f"{self.button.message.name} share a frame id: cannot tell them apart"
            )
        routes[skey] = _Route(self.stick.message, self.stick, None)
        shared = routes.get(bkey)
        routes[bkey] = _Route(self.button.message, shared.stick if shared else None, self.button)
        object.__setattr__(self, "_routes", MappingProxyType(routes))

    # -- decoding ------------------------------------------------------------------------
    def decode(
        self, arbitration_id: int, data: bytes, is_extended: bool | None = None
    ) -> tuple[Reading, ...]:
        """Readings in one frame: empty for a frame this profile does not use.

        One frame can carry both the stick and the button (a J1939 joystick used for both),
        hence a tuple rather than a single reading. A frame whose length (DLC) is not its message's
        yields error readings rather than an exception.

        Parameters
        ----------
        arbitration_id : int
            The frame id as received.
        data : bytes
            The payload.
        is_extended : bool, optional
            Whether the id is 29-bit; guessed from its value when None.
        """
        if is_extended is None:
            is_extended = arbitration_id > 0x7FF
        routes: Mapping[_DispatchKey, _Route] = self._routes  # type: ignore[attr-defined]
        route = routes.get((is_extended, arbitration_id, -1))
        if route is None and is_extended:
            route = routes.get(
                (True, j1939_pgn(arbitration_id & J1939_ID_MASK), arbitration_id & 0xFF)
            )
        if route is None:
            return ()
        if len(data) != route.message.length:
            # why a fault and not a decode: a frame of another length is another device or a
            # wrong DBC; cantools would ignore the excess bytes and report plausible values
            detail = (
                f"{route.message.name}: frame of {len(data)} bytes (DLC), "
                f"expected {route.message.length} as in the DBC"
            )
            return _bad_frame(route, detail)
        try:
            raw = route.message.decode(bytes(data), decode_choices=False, scaling=False)
        except (DecodeError, ValueError) as exc:
            detail = f"{route.message.name}: undecodable frame ({exc})"
            return _bad_frame(route, detail)
        out: list[Reading] = []
        if route.stick is not None:
            out.append(route.stick.decode(raw))  # type: ignore[arg-type]
        if route.button is not None:
            out.append(route.button.decode(raw))  # type: ignore[arg-type]
        return tuple(out)

    # -- encoding ------------------------------------------------------------------------
    @property
    def shared_frame(self) -> bool:
        """Stick and button travel in the same frame (same message and source address)."""
        return _key(self.stick.message, self.stick.source_address) == _key(
            self.button.message, self.button.source_address
        )

    @property
    def stick_resolution_deg(self) -> float:
        """Smallest stick step the wire format can carry."""
        return self.stick.resolution_deg

    def _encode(
        self, message: cdb.Message, source_address: int | None, values: dict[str, int]
    ) -> Frame:
        # What the device would not fill: J1939 says "not available" (all ones) for unused
        # signals and sets undefined bits to 1.
        j1939 = source_address is not None
        full = {s.name: values.get(s.name, _all_ones(s) if j1939 else 0) for s in message.signals}
        try:
            data = message.encode(full, scaling=False, padding=j1939, strict=False)
        except EncodeError as exc:  # pragma: no cover - values are clipped above
            raise ValueError(f"{message.name}: {exc}") from exc
        return Frame(_frame_id(message, source_address), message.is_extended_frame, data)

    def clip(self, angle_deg: float) -> float:
        """The angle limited to the stick's deflection range."""
        return min(max(angle_deg, -self.max_deflection_deg), self.max_deflection_deg)

    def encode_stick(self, angle_deg: float, valid: bool = True) -> Frame:
        """Frame saying the stick is at ``angle_deg`` (clipped to the stick's range)."""
        values = self.stick.encode_values(self.clip(angle_deg), valid)
        return self._encode(self.stick.message, self.stick.source_address, values)

    def encode_button(self, pressed: bool) -> Frame:
        """Frame saying the button is ``pressed`` or released."""
        values = self.button.encode_values(pressed)
        return self._encode(self.button.message, self.button.source_address, values)

    def encode(self, angle_deg: float, pressed: bool, valid: bool = True) -> tuple[Frame, ...]:
        """Frames for one sample of both inputs: one when they share a frame, else two."""
        if self.shared_frame:
            values = self.stick.encode_values(self.clip(angle_deg), valid)
            values.update(self.button.encode_values(pressed))
            return (self._encode(self.stick.message, self.stick.source_address, values),)
        return (self.encode_stick(angle_deg, valid), self.encode_button(pressed))

    # -- bus configuration ---------------------------------------------------------------
    @property
    def filters(self) -> list[dict[str, int | bool]]:
        """python-can ``can_filters`` that pass exactly the frames this profile decodes."""
        out: list[dict[str, int | bool]] = []
        for binding in (self.stick, self.button):
            message, sa = binding.message, binding.source_address
            if sa is not None:
                flt: dict[str, int | bool] = {
                    "can_id": _frame_id(message, sa) & J1939_ID_MASK,
                    "can_mask": J1939_ID_MASK,
                    "extended": True,
                }
            else:
                flt = {
                    "can_id": message.frame_id,
                    "can_mask": 0x1FFFFFFF if message.is_extended_frame else 0x7FF,
                    "extended": message.is_extended_frame,
                }
            if flt not in out:
                out.append(flt)
        return out

    def describe(self) -> str:
        """One line per input: message, frame id, signal, source address."""
        lines = []
        for what, binding in (("stick", self.stick), ("button", self.button)):
            fid = _frame_id(binding.message, binding.source_address)
            width = 8 if binding.message.is_extended_frame else 3
            sa = (
                f", source address 0x{binding.source_address:02X}"
                if binding.source_address is not None
                else ""
            )
            lines.append(
                f"{what}: {binding.message.name} id 0x{fid:0{width}X} signal {binding.signal}{sa}"
            )
        return "\n".join(lines)
