"""CAN profiles: built-in ``j1939-bjm1`` and ``lab``, or a user DBC with a YAML mapping.

A profile is a DBC file (the wire format, decoded by cantools) plus a *mapping* saying
which message and signal is the stick and which the button. The built-in profiles use the
same mapping format as user files, written out below as data.

A user mapping file (YAML)::

    dbc: my_stick.dbc            # path relative to this file
    stick:
      message: STICK_STATUS      # message name in the DBC
      signal: RollAngle          # signal name in that message
      scale: 1.0                 # degrees per signal unit (after the DBC's own scaling)
      # full_scale: 100.0        # ... or: signal value at max deflection (then scale is
      #                          #     max_deflection_deg / full_scale)
      sign: 1                    # +1 or -1: -1 if the device counts right-hand deflection
                                 # negative
      source_address: null       # J1939 source address: match on (PGN, address)
      valid_signal: RollValid    # optional validity flag ...
      valid_values: [1]          # ... and its raw values meaning valid
      error_values: []           # raw values of `signal` meaning error
      not_available_values: []   # raw values of `signal` meaning not available
    button:
      message: BUTTONS
      signal: Trigger
      pressed_values: [1]
      released_values: [0]
      source_address: null

See ``hardware/profiles/example_mapping.yaml`` for a working example.
"""

from __future__ import annotations

from collections.abc import Mapping
from importlib import resources
from pathlib import Path
from typing import Any

import cantools
import cantools.database.can as cdb

from hardware.codec import ButtonBinding, Profile, StickBinding
from hardware.device import DeviceError

__all__ = [
    "BUILTIN_PROFILES",
    "ProfileError",
    "load_profile",
    "profile_from_mapping",
]


class ProfileError(DeviceError, ValueError):
    """A profile or mapping is wrong: names the file, the key and what was expected."""

    def __init__(self, source: str, key: str, expected: str) -> None:
        self.source = source
        self.key = key
        self.expected = expected
        where = f"{source}: {key}" if key else source
        super().__init__(f"{where}: {expected}")


# The built-in mappings. Layouts live in the DBC files; these only name signals and
# meanings. ``{stick_sa}`` etc. are filled in by load_profile.
_J1939_BJM1: dict[str, Any] = {
    "dbc": "j1939_bjm1.dbc",
    "stick": {
        "message": "BJM1",
        "signal": "Joystick1XAxisPos",
        "encoding": "j1939_magnitude",
        "full_scale": 100.0,  # % at full deflection (raw 1000)
        "sign": 1,
        "max_valid": 100.0,
        "error_values": [1022],
        "not_available_values": [1023],
        "negative_signal": "Jystck1XAxsLvrLftNgtvePosStatus",
        "positive_signal": "Jystck1XAxsLvrRghtPstvPosStatus",
        "neutral_signal": "Joystick1XAxisNeutralPosStatus",
    },
    "button": {
        "message": "BJM1",
        "signal": "Joystick1Button1PressedStatus",
        "encoding": "j1939_status",
    },
}

_LAB: dict[str, Any] = {
    "dbc": "lab.dbc",
    "stick": {
        "message": "LAB_STICK",
        "signal": "RollAngle",
        "scale": 1.0,
        "sign": 1,
        "valid_signal": "RollValid",
        "valid_values": [1],
    },
    "button": {
        "message": "LAB_BUTTON",
        "signal": "ButtonPressed",
        "pressed_values": [1],
        "released_values": [0],
        "valid_signal": "ButtonValid",
        "valid_values": [1],
    },
}

#: built-in profile names -> their mappings
BUILTIN_PROFILES: Mapping[str, Mapping[str, Any]] = {
    "j1939-bjm1": _J1939_BJM1,
    "lab": _LAB,
}

_STICK_KEYS = {
    "message",
    "signal",
    "encoding",
    "scale",
    "full_scale",
    "sign",
    "source_address",
    "valid_signal",
    "valid_values",
    "error_values",
    "not_available_values",
    "max_valid",
    "negative_signal",
    "positive_signal",
    "neutral_signal",
}
_BUTTON_KEYS = {
    "message",
    "signal",
    "encoding",
    "source_address",
    "pressed_values",
    "released_values",
    "valid_signal",
    "valid_values",
}


def _load_dbc(path: Path, source: str) -> cdb.Database:
    try:
        db = cantools.database.load_file(str(path), database_format="dbc", strict=True)
    except FileNotFoundError:
        raise ProfileError(source, "dbc", f"DBC file {path} does not exist") from None
    except Exception as exc:  # cantools raises many parser error types
        raise ProfileError(source, "dbc", f"a readable DBC file; {path}: {exc}") from exc
    assert isinstance(db, cdb.Database)
    return db


class _Section:
    """Typed access to one mapping section with file/key-named errors."""

    def __init__(self, source: str, prefix: str, data: Any, allowed: set[str]) -> None:
        if not isinstance(data, Mapping):
            raise ProfileError(source, prefix, "a mapping (key: value lines)")
        unknown = sorted(set(data) - allowed)
        if unknown:
            raise ProfileError(
                source, f"{prefix}.{unknown[0]}", f"one of {', '.join(sorted(allowed))}"
            )
        self.source, self.prefix, self.data = source, prefix, data

    def _err(self, key: str, expected: str) -> ProfileError:
        return ProfileError(self.source, f"{self.prefix}.{key}", expected)

    def str_(self, key: str, default: str | None = None, required: bool = False) -> str | None:
        value = self.data.get(key, default)
        if value is None:
            if required:
                raise self._err(key, "a name (required)")
            return None
        if not isinstance(value, str) or not value:
            raise self._err(key, f"a name, got {value!r}")
        return value

    def number(self, key: str, default: float | None = None) -> float | None:
        value = self.data.get(key, default)
        if value is None:
            return None
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise self._err(key, f"a number, got {value!r}")
        return float(value)

    def ints(self, key: str, default: list[int]) -> frozenset[int]:
        value = self.data.get(key, default)
        if value is None:
            value = []
        if isinstance(value, int) and not isinstance(value, bool):
            value = [value]
        if not isinstance(value, list) or not all(
            isinstance(v, int) and not isinstance(v, bool) for v in value
        ):
            raise self._err(key, f"a list of integer raw values, got {value!r}")
        return frozenset(value)

    def address(self, key: str, default: int | None) -> int | None:
        value = self.data.get(key, default)
        if value is None:
            return None
        if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= 0xFD:
            raise self._err(key, f"a J1939 source address 0..253 (0x00..0xFD), got {value!r}")
        return value

    def choice(self, key: str, default: str, options: tuple[str, ...]) -> str:
        value = self.data.get(key, default)
        if value not in options:
            raise self._err(key, f"one of {', '.join(options)}, got {value!r}")
        return str(value)


def _message(db: cdb.Database, sec: _Section, dbc_name: str) -> cdb.Message:
    name = sec.str_("message", required=True)
    assert name is not None  # required=True: a missing key has raised
    try:
        return db.get_message_by_name(name)
    except KeyError:
        names = ", ".join(m.name for m in db.messages) or "none"
        raise sec._err(
            "message", f"a message of {dbc_name}; it has no {name!r} (it has: {names})"
        ) from None


def _signal(message: cdb.Message, sec: _Section, key: str, dbc_name: str, required: bool) -> Any:
    name = sec.str_(key, required=required)
    if name is None:
        return None
    names = {s.name for s in message.signals}
    if name not in names:
        raise sec._err(
            key,
            f"a signal of message {message.name} in {dbc_name}; it has no {name!r} "
            f"(it has: {', '.join(sorted(names))})",
        )
    return name


def _check_address(sec: _Section, message: cdb.Message, sa: int | None) -> None:
    if sa is not None and not message.is_extended_frame:
        raise sec._err(
            "source_address",
            f"no source address: message {message.name} has an 11-bit id "
            f"0x{message.frame_id:03X} (source addresses are for 29-bit J1939 ids)",
        )


def profile_from_mapping(
    mapping: Any,
    source: str,
    base_dir: Path | None = None,
    stick_sa: int | None = None,
    button_sa: int | None = None,
    max_deflection_deg: float = 15.0,
    name: str | None = None,
) -> Profile:
    """Build a :class:`~hardware.codec.Profile` from a mapping (parsed YAML or built-in).

    Parameters
    ----------
    mapping : dict
        ``{"dbc": ..., "stick": {...}, "button": {...}}`` as described in the module doc.
    source : str
        Name used in error messages (the file path).
    base_dir : Path, optional
        Where a relative ``dbc`` path is resolved; the package's profile folder if None.
    stick_sa, button_sa : int, optional
        Source addresses overriding the mapping's (used by the J1939 built-in).
    max_deflection_deg : float
        Stick limit: the angle of ``full_scale`` and the clip for encoding.
    name : str, optional
        Profile name; ``source`` if None.

    Raises
    ------
    ProfileError
        Naming the file, the key and what was expected.
    """
    if not isinstance(mapping, Mapping):
        raise ProfileError(source, "", "a mapping with keys dbc, stick, button")
    unknown = sorted(set(mapping) - {"dbc", "stick", "button"})
    if unknown:
        raise ProfileError(source, unknown[0], "only the keys dbc, stick, button")
    if not max_deflection_deg > 0:
        raise ProfileError(source, "max_deflection_deg", f"> 0, got {max_deflection_deg}")
    dbc = mapping.get("dbc")
    if not isinstance(dbc, str) or not dbc:
        raise ProfileError(source, "dbc", "the path of a DBC file")
    if base_dir is None:
        dbc_path = Path(str(resources.files("hardware") / "profiles" / dbc))
    else:
        dbc_path = Path(dbc) if Path(dbc).is_absolute() else base_dir / dbc
    db = _load_dbc(dbc_path, source)
    dbc_name = dbc_path.name

    for key in ("stick", "button"):
        if key not in mapping:
            raise ProfileError(source, key, "a section (required)")
    st = _Section(source, "stick", mapping["stick"], _STICK_KEYS)
    bt = _Section(source, "button", mapping["button"], _BUTTON_KEYS)

    # -- stick
    smsg = _message(db, st, dbc_name)
    ssig = _signal(smsg, st, "signal", dbc_name, required=True)
    encoding = st.choice("encoding", "linear", ("linear", "j1939_magnitude"))
    scale, full_scale = st.number("scale"), st.number("full_scale")
    if (scale is None) == (full_scale is None):
        raise st._err("scale", "exactly one of scale (deg per unit) or full_scale")
    if full_scale is not None:
        if full_scale == 0:
            raise st._err("full_scale", "a non-zero signal value at full deflection")
        scale = max_deflection_deg / full_scale
    assert scale is not None
    if scale == 0:
        raise st._err("scale", "a non-zero number of degrees per signal unit")
    sign = st.number("sign", 1.0)
    if sign not in (1.0, -1.0):
        raise st._err("sign", f"1 or -1, got {sign:g}")
    s_sa = stick_sa if stick_sa is not None else st.address("source_address", None)
    _check_address(st, smsg, s_sa)
    neg = _signal(smsg, st, "negative_signal", dbc_name, encoding == "j1939_magnitude")
    pos = _signal(smsg, st, "positive_signal", dbc_name, encoding == "j1939_magnitude")
    stick = StickBinding(
        message=smsg,
        signal=ssig,
        deg_per_unit=scale * sign,
        source_address=s_sa,
        encoding=encoding,  # type: ignore[arg-type]
        valid_signal=_signal(smsg, st, "valid_signal", dbc_name, False),
        valid_values=st.ints("valid_values", [1]),
        error_values=st.ints("error_values", []),
        not_available_values=st.ints("not_available_values", []),
        max_valid=st.number("max_valid"),
        negative_signal=neg,
        positive_signal=pos,
        neutral_signal=_signal(smsg, st, "neutral_signal", dbc_name, False),
    )

    # -- button
    bmsg = _message(db, bt, dbc_name)
    b_sa = button_sa if button_sa is not None else bt.address("source_address", None)
    _check_address(bt, bmsg, b_sa)
    button = ButtonBinding(
        message=bmsg,
        signal=_signal(bmsg, bt, "signal", dbc_name, required=True),
        source_address=b_sa,
        encoding=bt.choice("encoding", "bit", ("bit", "j1939_status")),  # type: ignore[arg-type]
        pressed_values=bt.ints("pressed_values", [1]),
        released_values=bt.ints("released_values", [0]),
        valid_signal=_signal(bmsg, bt, "valid_signal", dbc_name, False),
        valid_values=bt.ints("valid_values", [1]),
    )
    if button.pressed_values & button.released_values:
        raise bt._err("pressed_values", "raw values distinct from released_values")
    try:
        return Profile(
            name=name or source,
            database=db,
            stick=stick,
            button=button,
            max_deflection_deg=max_deflection_deg,
        )
    except ValueError as exc:
        raise ProfileError(source, "button.message", str(exc)) from exc


def load_profile(
    name_or_path: str | Path,
    stick_sa: int = 0x33,
    button_sa: int = 0x34,
    max_deflection_deg: float = 15.0,
) -> Profile:
    """Load a built-in profile by name, or a user YAML mapping by path.

    Parameters
    ----------
    name_or_path : str or Path
        ``"j1939-bjm1"``, ``"lab"``, or the path of a ``.yaml`` / ``.yml`` mapping file.
    stick_sa, button_sa : int
        J1939 source addresses of the stick's and the button's BJM1 (``j1939-bjm1`` only;
        a user mapping gives its own ``source_address``).
    max_deflection_deg : float
        Full deflection of the stick in degrees (J1939: 100 % = this angle).

    Raises
    ------
    ProfileError
        Unknown name, unreadable file, or a mapping error naming file, key and expectation.
    """
    key = str(name_or_path)
    if key in BUILTIN_PROFILES:
        is_j1939 = key == "j1939-bjm1"
        for what, sa in (("stick_sa", stick_sa), ("button_sa", button_sa)):
            if is_j1939 and not 0 <= sa <= 0xFD:
                raise ProfileError(key, what, f"a J1939 source address 0..253, got {sa!r}")
        return profile_from_mapping(
            BUILTIN_PROFILES[key],
            source=f"built-in profile {key}",
            stick_sa=stick_sa if is_j1939 else None,
            button_sa=button_sa if is_j1939 else None,
            max_deflection_deg=max_deflection_deg,
            name=key,
        )
    path = Path(key)
    if path.suffix.lower() not in (".yaml", ".yml"):
        raise ProfileError(
            key, "", f"a built-in profile ({', '.join(BUILTIN_PROFILES)}) or a .yaml mapping file"
        )
    import yaml

    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ProfileError(key, "", f"a readable mapping file ({exc.strerror})") from exc
    try:
        mapping = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ProfileError(key, "", f"valid YAML ({exc})") from exc
    return profile_from_mapping(
        mapping,
        source=key,
        base_dir=path.parent,
        max_deflection_deg=max_deflection_deg,
        name=key,
    )
