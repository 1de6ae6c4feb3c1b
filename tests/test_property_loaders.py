"""Property-based: random YAML documents and random CAN frames never raise anything else.

Every loader of a configuration-like file either returns a valid value or raises the
project's user-error type (:class:`~app.errors.UserError`, or the hardware layer's
:class:`~hardware.device.DeviceError` for a CAN mapping) with a message naming the file.
The decoder turns any frame into readings (possibly error readings), never an exception.
Example counts are modest so that the file runs in seconds.
"""

from __future__ import annotations

import dataclasses
import math
import tempfile
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from app.analysis.definitions import Definitions, load_definitions
from app.config import ExperimentConfig, LabConfig, load_config
from app.errors import UserError
from app.session.runtable import load_definition
from hardware.codec import ButtonReading, StickReading
from hardware.device import DeviceError
from hardware.profiles import load_profile

SETTINGS = settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow])
LAB_DBC = Path(__file__).resolve().parents[1] / "hardware" / "profiles" / "lab.dbc"


def _keys(cls: type[Any]) -> list[str]:
    out: list[str] = []
    for f in dataclasses.fields(cls):
        out.append(f.name)
        default = f.default_factory() if f.default_factory is not dataclasses.MISSING else None
        if dataclasses.is_dataclass(default):
            out += [g.name for g in dataclasses.fields(default)]
    return out


# keys the loaders know (so that documents get past "unknown key" often), plus noise
KNOWN = sorted(
    set(_keys(ExperimentConfig))
    | set(_keys(LabConfig))
    | {f.name for f in dataclasses.fields(Definitions)}
    | {"dbc", "stick", "button", "message", "signal", "scale", "full_scale", "sign"}
    | {"format", "displays", "first_display", "realizations", "timing", "cases", "odd"}
)
scalars = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(min_value=-(2**80), max_value=2**80),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=12),
    st.sampled_from(["LAB_STICK", "RollAngle", "lab.dbc", str(LAB_DBC), "trackexp-experiment/1"]),
)
keys = st.one_of(st.sampled_from(KNOWN), st.text(max_size=8), st.integers(-3, 3))
documents = st.recursive(
    scalars,
    lambda inner: st.one_of(st.lists(inner, max_size=5), st.dictionaries(keys, inner, max_size=6)),
    max_leaves=25,
)
# broken text too: tabs, unclosed brackets, anchors, tags, duplicate keys, bad dates
fragments = st.sampled_from(
    [
        "a: 1\na: 2\n",
        "x: [1, 2\n",
        "\t- y\n",
        "d: 2020-02-30\n",
        "t: !!python/object:os.system ls\n",
        "<<: *nope\n",
        "k: &a [*a]\n",
        "- - - -\n",
        "s: '\\x\n",
        "measurement_s: .inf\n",
        "loop: {rate_hz: 1e999}\n",
        "stick: {scale: .nan}\n",
    ]
)
texts = st.one_of(
    documents.map(lambda d: yaml.safe_dump(d, allow_unicode=True)),
    st.text(max_size=80),
    st.lists(fragments, min_size=1, max_size=4).map("".join),
)


@contextmanager
def _file(name: str, content: str | bytes) -> Iterator[Path]:
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / name
        if isinstance(content, str):
            path.write_text(content, encoding="utf-8", errors="surrogatepass")
        else:
            path.write_bytes(content)
        yield path


def _clean_or_valid(load: Callable[[Path], Any], path: Path) -> None:
    try:
        load(path)
    except (UserError, DeviceError) as exc:
        message = str(exc)
        assert "\n" not in message.strip() or message.count("\n") <= 1, message
        assert str(path) in message or path.parent.name in message, message


@SETTINGS
@given(text=texts)
def test_random_yaml_to_every_configuration_loader(text: str) -> None:
    with _file("c.yaml", text) as path:
        _clean_or_valid(lambda p: load_config(ExperimentConfig, p), path)
        _clean_or_valid(lambda p: load_config(LabConfig, p), path)
        _clean_or_valid(load_definitions, path)
        _clean_or_valid(load_profile, path)


@SETTINGS
@given(text=texts)
def test_random_yaml_as_a_run_table_definition(text: str) -> None:
    with tempfile.TemporaryDirectory() as d:
        (Path(d) / "experiment.yaml").write_text(text, encoding="utf-8", errors="surrogatepass")
        try:
            load_definition(d)
        except UserError as exc:
            assert "experiment.yaml" in str(exc)


@SETTINGS
@given(data=st.binary(max_size=64))
def test_random_bytes_are_named_not_a_traceback(data: bytes) -> None:
    with _file("b.yaml", data) as path:
        _clean_or_valid(lambda p: load_config(LabConfig, p), path)
        _clean_or_valid(load_profile, path)


@SETTINGS
@given(
    stick=st.dictionaries(
        st.sampled_from(["scale", "full_scale", "sign", "valid_values", "source_address"]),
        scalars,
        max_size=3,
    )
)
def test_random_stick_section_of_a_real_mapping(stick: dict[str, Any]) -> None:
    doc = {
        "dbc": str(LAB_DBC),
        "stick": {"message": "LAB_STICK", "signal": "RollAngle", **stick},
        "button": {"message": "LAB_BUTTON", "signal": "ButtonPressed"},
    }
    with _file("m.yaml", yaml.safe_dump(doc)) as path:
        try:
            profile = load_profile(path)
        except DeviceError as exc:
            assert str(path) in str(exc)
            return
        # a mapping that loads decodes to finite angles (a NaN scale used to get through)
        frame = profile.encode_stick(3.0)
        for r in profile.decode(frame.arbitration_id, frame.data, frame.is_extended):
            assert isinstance(r, StickReading) and math.isfinite(r.angle_deg)


PROFILES = {name: load_profile(name) for name in ("j1939-bjm1", "lab")}


@settings(max_examples=400, deadline=None)
@given(
    name=st.sampled_from(sorted(PROFILES)),
    arbitration_id=st.one_of(
        st.sampled_from([0x120, 0x121, 0x18FDD633, 0x18FDD634, 0x0CFDD633]),
        st.integers(0, 0x1FFFFFFF),
    ),
    data=st.binary(max_size=8),
    extended=st.one_of(st.none(), st.booleans()),
)
def test_random_frames_decode_to_readings_never_an_exception(
    name: str, arbitration_id: int, data: bytes, extended: bool | None
) -> None:
    profile = PROFILES[name]
    readings = profile.decode(arbitration_id, data, extended)
    assert isinstance(readings, tuple)
    for r in readings:
        assert isinstance(r, StickReading | ButtonReading)
        if isinstance(r, StickReading):
            assert math.isfinite(r.angle_deg)
            if not r.valid:
                assert r.angle_deg == 0.0 and r.detail


def _manifest_dict() -> dict[str, Any]:
    from app.session.manifest import Attempt, Manifest, RunEntry

    attempt = Attempt("pursuit_run_001_P1_r1.h5", "complete", 5.0, 3, "2026-01-01T00:00:00+00:00")
    run = RunEntry(1, 1, "pursuit", "P1", 0.0, 1, 5.0, 3, attempts=[attempt])
    m = Manifest("s", 1, "d", "n", {}, "t", "c", [], 0, ["pursuit"], "v", "x", "y", runs=[run])
    return m.to_dict()


def _paths(doc: Any, prefix: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    out = [prefix]
    if isinstance(doc, dict):
        for k, v in doc.items():
            out += _paths(v, (*prefix, k))
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            out += _paths(v, (*prefix, i))
    return out


@SETTINGS
@given(data=st.data())
def test_tampered_manifest_is_a_clean_message_or_a_manifest(data: st.DataObject) -> None:
    from app.session.manifest import Manifest

    doc = _manifest_dict()
    path = data.draw(st.sampled_from(_paths(doc)[1:]))
    value = data.draw(documents)
    node = doc
    for part in path[:-1]:
        node = node[part]
    node[path[-1]] = value
    try:
        m = Manifest.from_dict(doc, "session.json")
    except UserError as exc:
        assert str(exc).startswith("session.json")
        return
    for run in m.runs:  # what resume relies on
        assert all(isinstance(a.file, str) and "/" not in a.file for a in run.attempts)
        assert isinstance(run.seed, int) and isinstance(run.G, float)
