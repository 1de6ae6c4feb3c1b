"""What a readable run record must hold: attribute types and dataset dtypes (no h5py here).

The reader checks every record against this before anybody computes with it (why:
a record written by another tool or edited by hand must give one line naming the
file and the field, never a ``ValueError`` deep inside the analysis).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from app.errors import RecordError
from app.record.layout import EVENT_DATASETS, REQUIRED_ATTRS, SCHEMA_VERSION, TICK_DATASETS

__all__ = ["check_attrs", "check_dataset", "check_schema_version", "unusable_reason"]

_INT = "an integer"
_REAL = "a number"
_TEXT = "a text"
_BOOL = "true or false"

#: the type every required attribute must have
_ATTR_KINDS: dict[str, str] = {
    "schema_version": _INT,
    "participant": _TEXT,
    "display": _TEXT,
    "case": _TEXT,
    "G": _REAL,
    "realization": _INT,
    "run_in_s": _REAL,
    "M_s": _REAL,
    "rate_hz": _REAL,
    "run_index": _INT,
    "session": _TEXT,
    "training": _BOOL,
    "complete": _BOOL,
    "valid": _BOOL,
    "rmse_deg": _REAL,
    "config_yaml": _TEXT,
    "software_version": _TEXT,
    "start_time_utc": _TEXT,
}
assert set(_ATTR_KINDS) == set(REQUIRED_ATTRS)


def _fits(value: Any, kind: str) -> bool:
    if kind == _BOOL:
        # MATLAB and some writers store logicals as 0/1 integers
        return isinstance(value, bool) or (isinstance(value, int) and value in (0, 1))
    if isinstance(value, bool):
        return False
    if kind == _INT:
        return isinstance(value, int)
    if kind == _REAL:
        return isinstance(value, int | float)
    return isinstance(value, str)


def check_schema_version(path: Path, attrs: Mapping[str, Any]) -> None:
    """A trackexp record this version reads, or RecordError naming the file."""
    if "schema_version" not in attrs:
        raise RecordError(f"{path}: not a trackexp run record (no schema_version attribute)")
    v = attrs["schema_version"]
    if not _fits(v, _INT) or v < 1:
        raise RecordError(f"{path}: attribute schema_version {v!r}: expected an integer >= 1")
    if v > SCHEMA_VERSION:
        raise RecordError(
            f"{path}: record schema_version {v} is newer than this trackexp reads "
            f"({SCHEMA_VERSION}); upgrade trackexp"
        )


def check_attrs(path: Path, attrs: Mapping[str, Any]) -> None:
    """Every required attribute present, of its type, and the few ranges the readers need.

    Raises
    ------
    RecordError
        Naming the file, the first wrong attribute and what was expected.
    """
    check_schema_version(path, attrs)
    missing = [k for k in REQUIRED_ATTRS if k not in attrs]
    if missing:
        raise RecordError(
            f"{path}: not a complete trackexp record (attribute{'s' if len(missing) > 1 else ''} "
            f"{', '.join(missing)} missing)"
        )
    for key, kind in _ATTR_KINDS.items():
        value = attrs[key]
        if not _fits(value, kind):
            raise RecordError(f"{path}: attribute {key} {value!r}: expected {kind}")
    rate = attrs["rate_hz"]
    if not (math.isfinite(rate) and rate > 0):
        raise RecordError(f"{path}: attribute rate_hz {rate!r}: expected a rate > 0")
    for key in ("G", "run_in_s", "M_s"):
        if not math.isfinite(attrs[key]):
            raise RecordError(f"{path}: attribute {key} {attrs[key]!r}: expected a finite number")


def check_dataset(path: Path, name: str, dtype: np.dtype, shape: tuple[int, ...]) -> None:
    """A layout dataset of the right kind (float, integer, text) and 1-D."""
    expected = {**TICK_DATASETS, **EVENT_DATASETS}.get(name)
    if expected is None:
        return  # datasets outside the layout are anybody's
    if len(shape) != 1:
        raise RecordError(f"{path}: dataset {name} has shape {shape}: expected 1-D")
    want = np.dtype(expected).kind
    ok = {"f": "fiu", "i": "iu", "u": "iub"}.get(want, want)
    if dtype.kind not in ok:
        what = {"f": "numbers", "i": "integers", "u": "integers"}.get(want, want)
        raise RecordError(f"{path}: dataset {name} holds {dtype}: expected {what} ({expected})")


def unusable_reason(attrs: Mapping[str, Any], data: Mapping[str, np.ndarray]) -> str:
    """Why a readable record cannot be analysed (empty string: it can).

    A record whose ``t`` has no finite sample or whose rate is not positive
    gives no statistic, only NaN and division by zero.
    """
    rate = attrs.get("rate_hz")
    if not isinstance(rate, int | float) or not rate > 0:
        return f"rate_hz {rate!r} is not a rate > 0"
    t = data.get("t")
    if t is not None and t.size and not np.isfinite(np.asarray(t, dtype=float)).any():
        return "t has no finite sample (all NaN)"
    return ""
