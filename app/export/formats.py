"""Run records as MATLAB structs, tidy CSV tables and Parquet tables.

Tidy tables (CSV and Parquet alike), one observation per row:

- ``runs``: one row per record: the file, then its attributes (not ``config_yaml``);
- ``ticks``: one row per loop tick of every record: the run's id columns, then every per-tick
  dataset (``timing/wake_ns`` becomes the column ``timing_wake_ns``);
- ``events``: one row per button edge and fault: id columns, ``event`` (press, release,
  fault), ``t`` (measurement clock, s), ``recv_ns``, ``kind`` and ``detail`` (faults).

MATLAB: one ``.mat`` file, one struct per run (the variable named after the record's file),
holding every dataset (groups as nested structs), ``attrs`` (the attributes) and ``units``.
"""

from __future__ import annotations

import csv
import math
import re
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from app.errors import UserError
from app.record.hdf5 import RunRecord, read_record
from app.record.layout import FINAL_SUFFIX, TICK_DATASETS, dataset_info

__all__ = [
    "FORMATS",
    "ID_COLUMNS",
    "events_table",
    "export",
    "mat_name",
    "run_struct",
    "runs_table",
    "ticks_table",
]

FORMATS = ("mat", "csv", "parquet")
#: attributes repeated on every row of the ticks and events tables
ID_COLUMNS = (
    "record",
    "participant",
    "session",
    "display",
    "case",
    "G",
    "realization",
    "run_index",
    "training",
)
#: attributes left out of the runs table (the full YAML is in the record and in the .mat)
_NOT_IN_RUNS = frozenset({"config_yaml"})


def column_name(dataset: str) -> str:
    """``timing/wake_ns`` -> ``timing_wake_ns`` (a name every tool takes)."""
    return dataset.replace("/", "_")


def mat_name(stem: str, taken: set[str]) -> str:
    """A MATLAB variable name for a record: letters, digits, ``_``, a letter first, <= 63."""
    name = re.sub(r"\W", "_", stem)
    if not name or not name[0].isalpha():
        name = f"run_{name}"
    name = name[:63]
    base, n = name, 2
    while name in taken:
        suffix = f"_{n}"
        name = base[: 63 - len(suffix)] + suffix
        n += 1
    taken.add(name)
    return name


def _ids(rec: RunRecord, root: Path | None) -> dict[str, Any]:
    a = rec.attrs
    out: dict[str, Any] = {"record": _relative(rec.path, root)}
    for key in ID_COLUMNS[1:]:
        out[key] = a.get(key, "")
    return out


def _relative(path: Path, root: Path | None) -> str:
    if root is not None:
        try:
            return str(path.resolve().relative_to(root.resolve()))
        except ValueError:
            pass
    return str(path)


def run_struct(rec: RunRecord) -> dict[str, Any]:
    """One run as a nested dict that `scipy.io.savemat` writes as a MATLAB struct."""
    out: dict[str, Any] = {}
    units: dict[str, Any] = {}
    for name, values in rec.data.items():
        node = out
        unode = units
        *groups, leaf = name.split("/")
        for g in groups:
            node = node.setdefault(g, {})
            unode = unode.setdefault(g, {})
        if values.dtype == object:  # strings -> a cell array (column)
            arr = np.empty((len(values), 1), dtype=object)
            for i, v in enumerate(values):
                arr[i, 0] = str(v)
            node[leaf] = arr
        else:
            node[leaf] = np.asarray(values).reshape(-1, 1)  # column vectors, as MATLAB users expect
        unode[leaf] = dataset_info(name)[0]
    out["attrs"] = {k: _mat_value(v) for k, v in rec.attrs.items()}
    out["units"] = units
    out["file"] = rec.path.name
    return out


def _mat_value(v: Any) -> Any:
    if isinstance(v, bool):
        return np.uint8(v)  # MATLAB reads it as a number; 1 = true
    return v


def runs_table(records: Sequence[RunRecord], root: Path | None = None) -> list[dict[str, Any]]:
    """One row per record: the file (relative to ``root``) and its attributes."""
    keys: list[str] = []
    for rec in records:
        keys.extend(k for k in rec.attrs if k not in keys and k not in _NOT_IN_RUNS)
    rows = []
    for rec in records:
        row: dict[str, Any] = {"record": _relative(rec.path, root)}
        for k in keys:
            row[k] = rec.attrs.get(k, None)
        rows.append(row)
    return rows


def ticks_table(rec: RunRecord, root: Path | None = None) -> dict[str, np.ndarray]:
    """Column arrays: the id columns, repeated, then every per-tick dataset."""
    n = len(rec.data.get("t", ()))
    cols: dict[str, np.ndarray] = {}
    for k, v in _ids(rec, root).items():
        cols[k] = np.full(n, v, dtype=object if isinstance(v, str) else None)
    for name in TICK_DATASETS:
        values = np.asarray(rec.data.get(name, ()))[:n]
        if len(values) < n:  # a dataset a tool left empty: empty cells, never shifted rows
            values = np.concatenate([values.astype(float), np.full(n - len(values), np.nan)])
        cols[column_name(name)] = values
    return cols


def events_table(rec: RunRecord, root: Path | None = None) -> list[dict[str, Any]]:
    """One row per press, release and fault, in time order."""
    ids = _ids(rec, root)
    rows: list[dict[str, Any]] = []
    d = rec.data
    for edge in ("press", "release"):
        t = d.get(f"events/button_{edge}_t", np.empty(0))
        recv = d.get(f"events/button_{edge}_recv_ns", np.zeros(len(t), dtype=np.int64))
        for ti, ri in zip(t, recv, strict=False):
            rows.append(
                {**ids, "event": edge, "t": float(ti), "recv_ns": int(ri), "kind": "", "detail": ""}
            )
    ft = d.get("faults/t", np.empty(0))
    kinds = d.get("faults/kind", np.empty(0, dtype=object))
    details = d.get("faults/detail", np.empty(0, dtype=object))
    for ti, k, det in zip(ft, kinds, details, strict=False):
        rows.append(
            {**ids, "event": "fault", "t": float(ti), "recv_ns": None, "kind": str(k),
             "detail": str(det)}
        )  # fmt: skip
    rows.sort(key=lambda r: math.inf if math.isnan(r["t"]) else r["t"])
    return rows


EVENT_COLUMNS = (*ID_COLUMNS, "event", "t", "recv_ns", "kind", "detail")


def _cell(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, bool | np.bool_):
        return "true" if v else "false"
    if isinstance(v, float | np.floating):
        return "" if not math.isfinite(v) else repr(float(v))
    return str(v)


def _write_csv_rows(path: Path, columns: Sequence[str], rows: Iterator[Sequence[Any]]) -> None:
    with path.open("w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(columns)
        for row in rows:
            w.writerow([_cell(v) for v in row])


def _tick_rows(cols: dict[str, np.ndarray]) -> Iterator[list[Any]]:
    names = list(cols)
    arrays = [cols[c].tolist() for c in names]
    yield from (list(r) for r in zip(*arrays, strict=True))


def _export_csv(records: Sequence[RunRecord], out: Path, root: Path | None) -> list[Path]:
    runs = runs_table(records, root)
    p_runs = out / "runs.csv"
    cols = list(runs[0]) if runs else ["record"]
    _write_csv_rows(p_runs, cols, ([r[c] for c in cols] for r in runs))
    p_ticks = out / "ticks.csv"
    tick_cols = [*ID_COLUMNS, *(column_name(n) for n in TICK_DATASETS)]
    with p_ticks.open("w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(tick_cols)
        for rec in records:
            t = ticks_table(rec, root)
            for row in _tick_rows(
                {c: t.get(c, np.full(len(t["record"]), None)) for c in tick_cols}
            ):
                w.writerow([_cell(v) for v in row])
    p_events = out / "events.csv"
    ev = [r for rec in records for r in events_table(rec, root)]
    _write_csv_rows(p_events, EVENT_COLUMNS, ([r[c] for c in EVENT_COLUMNS] for r in ev))
    return [p_runs, p_ticks, p_events]


def _export_parquet(records: Sequence[RunRecord], out: Path, root: Path | None) -> list[Path]:
    import pyarrow as pa
    import pyarrow.parquet as pq

    def table(columns: dict[str, Any], units: dict[str, str]) -> pa.Table:
        fields = []
        arrays = []
        for name, values in columns.items():
            arr = pa.array(values)
            meta = {b"units": units.get(name, "").encode()} if name in units else None
            fields.append(pa.field(name, arr.type, metadata=meta))
            arrays.append(arr)
        return pa.Table.from_arrays(arrays, schema=pa.schema(fields))

    runs = runs_table(records, root)
    run_cols = {c: [r[c] for r in runs] for c in (runs[0] if runs else {"record": []})}
    p_runs = out / "runs.parquet"
    pq.write_table(table(run_cols, {}), p_runs)
    units = {column_name(n): dataset_info(n)[0] for n in TICK_DATASETS}
    p_ticks = out / "ticks.parquet"
    writer = None
    try:
        for rec in records:
            t = table(ticks_table(rec, root), units)
            if writer is None:
                writer = pq.ParquetWriter(p_ticks, t.schema)
            writer.write_table(t.cast(writer.schema))
    finally:
        if writer is not None:
            writer.close()
    ev = [r for rec in records for r in events_table(rec, root)]
    p_events = out / "events.parquet"
    ev_cols = {c: [r[c] for r in ev] for c in EVENT_COLUMNS}
    pq.write_table(table(ev_cols, {"t": "s", "recv_ns": "ns"}), p_events)
    return [p_runs, p_ticks, p_events]


def _export_mat(records: Sequence[RunRecord], out: Path, root: Path | None) -> list[Path]:
    from scipy.io import savemat

    taken: set[str] = {"index"}
    variables: dict[str, Any] = {}
    index = np.empty((len(records), 2), dtype=object)
    for i, rec in enumerate(records):
        name = mat_name(rec.path.name[: -len(FINAL_SUFFIX)], taken)
        variables[name] = run_struct(rec)
        index[i, 0] = name
        index[i, 1] = _relative(rec.path, root)
    variables["index"] = index  # cell array: variable name, record file
    path = out / "trackexp.mat"
    savemat(path, variables, long_field_names=True, do_compression=True, oned_as="column")
    return [path]


def export(records: Sequence[Path], fmt: str, out: Path, root: Path | None = None) -> list[Path]:
    """Export records to ``out`` in one of :data:`FORMATS`; returns the files written.

    Parameters
    ----------
    records : sequence of Path
        ``.h5`` run records.
    fmt : {"mat", "csv", "parquet"}
    out : Path
        Output folder (created). Files of the same name are replaced; records never are.
    root : Path, optional
        Record paths in the tables are relative to this folder when they lie under it.
    """
    if fmt not in FORMATS:
        raise UserError(f"--format {fmt}: expected one of {', '.join(FORMATS)}")
    recs = [read_record(p) for p in records]
    out.mkdir(parents=True, exist_ok=True)
    if fmt == "mat":
        return _export_mat(recs, out, root)
    if fmt == "csv":
        return _export_csv(recs, out, root)
    return _export_parquet(recs, out, root)
