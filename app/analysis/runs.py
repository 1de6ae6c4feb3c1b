"""From run records to one analysed row per run (the rows of ``runs.csv``)."""

from __future__ import annotations

import csv
import json
import math
import os
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from app.analysis.definitions import Definitions
from app.analysis.detection import (
    MODELS,
    RunDetection,
    derivative,
    detect_run,
    first_crossing_times,
)
from app.analysis.models import (
    DetectionModel,
    datasets_for,
    evaluate_model,
    prepare_kernels,
    run_signals,
)
from app.analysis.parallel import ordered_map
from app.analysis.tuning import TuneData, tune_data
from app.errors import RecordError, UserError
from app.record.hdf5 import RunRecord, read_record
from app.record.layout import DEFAULT_STEADY_STATE_S, FINAL_SUFFIX, PARTIAL_SUFFIX, Col, EventCol
from app.record.validate import unusable_reason

__all__ = [
    "ANALYSIS_ATTRS",
    "ANALYSIS_DATASETS",
    "MODEL_PREFIX",
    "RUN_COLUMNS",
    "RunAnalysis",
    "RunRow",
    "analyse_record",
    "analyse_records",
    "find_records",
    "first_press",
    "format_cell",
    "load_records",
    "mark_blocks",
    "mark_exclusions",
    "model_columns",
    "read_and_analyse",
    "record_steady_state_s",
    "repeated_files",
    "sweep_values",
    "write_csv",
    "write_runs_csv",
]

#: columns of runs.csv; the first block is a contract (external tools rely on the names)
RUN_COLUMNS: tuple[str, ...] = (
    "record",
    "participant",
    "display",
    "case",
    "G",
    "realization",
    "run_in_s",
    "training",
    "complete",
    "valid",
    "rmse_ss_deg",
    "sigma_e",
    "sigma_de",
    "press_t",
    "detection_lag_s",
    "subject_category",
    *(f"{m}_{c}" for m in MODELS for c in ("trigger_t", "trigger_lag_s", "category")),
    "roi_var_e",
    "roi_var_de",
    # additional columns
    "included",
    "excluded_reason",
    "session",
    "session_order",
    "block",
    "attempt",
    "run_index",
    "M_s",
    "rate_hz",
    "rmse_deg",
    "n_presses",
    "roi_start_t",
    "roi_end_t",
    "invalid_reason",
    "start_time_utc",
)


def _nan() -> float:
    return math.nan


@dataclass
class RunRow:
    """One row of runs.csv: an analysed run, a field per column (`RUN_COLUMNS`).

    NaN is an empty cell. ``included`` and ``excluded_reason`` are filled by
    `mark_exclusions`, ``block`` by `analyse_records`. Columns are also read by name,
    ``row["G"]`` (why: the tables are built from column names).
    """

    record: str
    participant: str
    display: str
    case: str
    G: float
    realization: int
    run_in_s: float
    training: bool
    complete: bool
    valid: bool
    M_s: float
    rate_hz: float
    session: str = ""
    session_order: int = 0
    block: int = 0
    attempt: int = 0
    run_index: int = 0
    rmse_deg: float = field(default_factory=_nan)
    rmse_ss_deg: float = field(default_factory=_nan)
    sigma_e: float = field(default_factory=_nan)
    sigma_de: float = field(default_factory=_nan)
    press_t: float = field(default_factory=_nan)
    n_presses: int = 0
    detection_lag_s: float = field(default_factory=_nan)
    subject_category: str = ""
    e_trigger_t: float = field(default_factory=_nan)
    e_trigger_lag_s: float = field(default_factory=_nan)
    e_category: str = ""
    de_trigger_t: float = field(default_factory=_nan)
    de_trigger_lag_s: float = field(default_factory=_nan)
    de_category: str = ""
    combined_trigger_t: float = field(default_factory=_nan)
    combined_trigger_lag_s: float = field(default_factory=_nan)
    combined_category: str = ""
    roi_var_e: float = field(default_factory=_nan)
    roi_var_de: float = field(default_factory=_nan)
    roi_start_t: float = field(default_factory=_nan)
    roi_end_t: float = field(default_factory=_nan)
    included: bool = False
    excluded_reason: str = ""
    invalid_reason: str = ""
    start_time_utc: str = ""
    #: the detection models' columns (`model_columns`), after `RUN_COLUMNS` in runs.csv
    models: dict[str, Any] = field(default_factory=dict)

    def __getitem__(self, column: str) -> Any:
        if column.startswith(MODEL_PREFIX):
            return self.models[column]
        return getattr(self, column)

    def __setitem__(self, column: str, value: Any) -> None:
        if column.startswith(MODEL_PREFIX):
            self.models[column] = value
            return
        if column not in _ROW_FIELDS:
            raise KeyError(column)
        setattr(self, column, value)

    def get(self, column: str, default: Any = None) -> Any:
        if column.startswith(MODEL_PREFIX):
            return self.models.get(column, default)
        return getattr(self, column, default)

    def as_dict(self) -> dict[str, Any]:
        """The row as ``{column: value}``: `RUN_COLUMNS`, then the models' columns."""
        return {c: getattr(self, c) for c in RUN_COLUMNS} | self.models


#: runs.csv and summary.csv columns of a detection model start with this
MODEL_PREFIX = "model_"


def model_columns(name: str) -> tuple[str, str]:
    """The runs.csv columns of the model called `name`: trigger time and category."""
    return (f"{MODEL_PREFIX}{name}_trigger_t", f"{MODEL_PREFIX}{name}_category")


_ROW_FIELDS = frozenset(f.name for f in fields(RunRow)) - {"models"}
assert _ROW_FIELDS == set(RUN_COLUMNS), "RunRow and RUN_COLUMNS name the same columns"


@dataclass(frozen=True)
class RunAnalysis:
    """One analysed run.

    Attributes
    ----------
    row : RunRow
        The runs.csv row.
    detection : RunDetection or None
        None when the record holds no samples.
    sweep_t : dict
        Signal (``"e"``, ``"de"``) -> first-crossing time per sweep value of n (NaN: none).
    """

    row: RunRow
    detection: RunDetection | None
    sweep_t: dict[str, np.ndarray]
    #: the record's file (``row.record`` is relative to the analysed folder)
    path: Path = Path()
    #: what threshold tuning needs of the run (None unless asked for, or without samples)
    tune: TuneData | None = None


def sweep_values(definitions: Definitions) -> np.ndarray:
    """The sweep's values of n, rounded to the step's decimals so that 3.3 is 3.3."""
    d = definitions
    count = math.floor((d.sweep_n_max - d.sweep_n_min) / d.sweep_n_step + 1e-9) + 1
    values = d.sweep_n_min + d.sweep_n_step * np.arange(count)
    return np.round(values, 10)


def find_records(paths: Sequence[str | os.PathLike[str]]) -> tuple[list[Path], list[Path]]:
    """Record files named by `paths`, recursing into directories.

    Returns
    -------
    records, partials : list of Path
        ``*.h5`` files (sorted per argument) and the ``*.h5.partial`` files seen (not read).

    Raises
    ------
    UserError
        A path that does not exist, or a file that is not named ``*.h5``.
    """
    records: list[Path] = []
    partials: list[Path] = []
    for raw in paths:
        p = Path(raw)
        if p.is_dir():
            records.extend(sorted(x for x in p.rglob(f"*{FINAL_SUFFIX}") if x.is_file()))
            partials.extend(sorted(p.rglob(f"*{PARTIAL_SUFFIX}")))
        elif p.is_file():
            if p.name.endswith(PARTIAL_SUFFIX):
                partials.append(p)
            else:
                records.append(p)  # read_record says so if it is not a record
        else:
            raise UserError(
                f"{p}: no such file or directory (expected a session folder or a record)"
            )
    return records, partials


def first_press(rec: RunRecord) -> tuple[float, int]:
    """First button press (measurement clock, NaN if none) and the number of presses."""
    presses = np.asarray(rec.data.get(EventCol.PRESS_T, np.empty(0)), dtype=float)
    presses = presses[np.isfinite(presses)]
    if presses.size == 0:
        return math.nan, 0
    return float(presses.min()), int(presses.size)


def record_steady_state_s(attrs: Mapping[str, Any]) -> float:
    """The experiment's ``steady_state_s`` a record was made with.

    From the ``steady_state_s`` attribute; a record written before it existed falls back to
    ``experiment.steady_state_s`` in its ``config_yaml``, then to `DEFAULT_STEADY_STATE_S`.
    """
    found = _finite(attrs.get("steady_state_s"))
    if found is not None:
        return found
    text = attrs.get("config_yaml") or ""
    if isinstance(text, str) and text:
        try:
            doc = yaml.safe_load(text)
        except yaml.YAMLError:
            doc = None
        exp = doc.get("experiment") if isinstance(doc, dict) else None
        found = _finite(exp.get("steady_state_s")) if isinstance(exp, dict) else None
        if found is not None:
            return found
    return DEFAULT_STEADY_STATE_S


def _finite(value: Any) -> float | None:
    """``value`` as a float when it is a finite number, else None."""
    if _is_number(value) and math.isfinite(float(value)):
        return float(value)
    return None


def _relative(path: Path, root: Path | None) -> str:
    """A record's path relative to the analysed folder (why: runs.csv stays valid when the
    data are moved or shared); absolute when it lies elsewhere."""
    if root is not None:
        try:
            return str(path.resolve().relative_to(root.resolve()))
        except ValueError:
            pass
    return str(path)


def analyse_record(
    rec: RunRecord,
    definitions: Definitions,
    n_values: np.ndarray | None = None,
    root: Path | None = None,
    models: Sequence[DetectionModel] = (),
    tune_grid: np.ndarray | None = None,
) -> RunAnalysis:
    """Analyse one record: the runs.csv row and the sweep's first-crossing times.

    Parameters
    ----------
    rec : RunRecord
        From `app.record.hdf5.read_record`.
    definitions : Definitions
    n_values : ndarray, optional
        Sweep values of n (default: `sweep_values`).
    root : Path, optional
        ``record`` is relative to this folder when the record lies under it.
    models : sequence of DetectionModel
        Detection models to apply (their columns: `model_columns`); the record must hold
        the datasets they need (`app.analysis.models.datasets_for`).
    tune_grid : ndarray, optional
        Values of n to tune the models' thresholds on: `RunAnalysis.tune` is filled.
    """
    a = rec.attrs
    d = definitions
    if n_values is None:
        n_values = sweep_values(d)
    press_t, n_presses = first_press(rec)
    G = float(a["G"])
    rate = float(a["rate_hz"])
    row = RunRow(
        record=_relative(rec.path, root),
        participant=str(a["participant"]),
        display=str(a["display"]),
        case=str(a["case"]),
        G=G,
        realization=int(a["realization"]),
        run_in_s=float(a["run_in_s"]),
        training=bool(a["training"]),
        complete=bool(a["complete"]),
        valid=bool(a["valid"]),
        press_t=press_t,
        session=str(a.get("session", "")),
        session_order=int(a.get("session_order", 0)),
        attempt=int(a.get("attempt", 0)),
        run_index=int(a.get("run_index", 0)),
        M_s=float(a["M_s"]),
        rate_hz=rate,
        rmse_deg=float(a["rmse_deg"]) if _is_number(a.get("rmse_deg")) else math.nan,
        n_presses=n_presses,
        invalid_reason=str(a.get("invalid_reason", "")),
        start_time_utc=str(a.get("start_time_utc", "")),
    )
    t = np.asarray(rec.data.get(Col.T, np.empty(0)), dtype=float)
    e = np.asarray(rec.data.get(Col.E, np.empty(0)), dtype=float)
    nan_sweep = np.full(n_values.shape, np.nan)
    for m in models:
        for col in model_columns(m.name):
            row.models[col] = math.nan if col.endswith("_t") else ""
    if t.size < 2 or t.size != e.size:
        return RunAnalysis(
            row=row, detection=None, sweep_t={"e": nan_sweep, "de": nan_sweep}, path=rec.path
        )
    de = derivative(e, rate, d.de_method, d.de_first)
    det = detect_run(
        t,
        e,
        rate_hz=rate,
        M_s=row.M_s,
        G=G,
        press_t=press_t,
        definitions=d,
        de=de,
        steady_state_s=record_steady_state_s(a),
    )
    row.rmse_ss_deg = det.rmse_ss_deg
    row.sigma_e = det.sigma_e
    row.sigma_de = det.sigma_de
    row.detection_lag_s = det.detection_lag_s
    row.subject_category = det.subject_category
    row.roi_var_e = det.roi_var_e
    row.roi_var_de = det.roi_var_de
    row.roi_start_t = det.roi[0] if det.roi else math.nan
    row.roi_end_t = det.roi[1] if det.roi else math.nan
    for name in MODELS:
        row[f"{name}_trigger_t"] = det.trigger_t[name]
        row[f"{name}_trigger_lag_s"] = det.trigger_lag_s[name]
        row[f"{name}_category"] = det.category[name]
    sweep_t = {
        "e": first_crossing_times(t, e, n_values * det.sigma_e, d.scan_start_s),
        "de": first_crossing_times(t, de, n_values * det.sigma_de, d.scan_start_s),
    }
    tune = None
    if models:
        names = list(dict.fromkeys(s for m in models for s in m.signals))
        try:
            sig = run_signals(
                t, rec.data, names, rate_hz=rate, definitions=d, window=det.steady_window, de=de
            )
        except (KeyError, ValueError) as exc:
            raise RecordError(f"{rec.path}: the detection models need {exc}") from None
        for m in models:
            res = evaluate_model(
                m, sig, G=G, t_roi_start=det.t_roi_start, roi=det.roi, scan_start_s=d.scan_start_s
            )
            col_t, col_c = model_columns(m.name)
            row.models[col_t] = res.trigger_t
            row.models[col_c] = res.category
        if tune_grid is not None:
            weighted = [s for m in models if m.rule == "weighted" for s in m.signals]
            tune = tune_data(sig, tune_grid, d.scan_start_s, list(dict.fromkeys(weighted)))
    return RunAnalysis(row=row, detection=det, sweep_t=sweep_t, path=rec.path, tune=tune)


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


#: the session manifest's name and the attempt status of a run the session repeated
#: (app.session.manifest; read here as the plain JSON it is, so the analysis needs no session code)
MANIFEST_NAME = "session.json"
REPEATED_STATUS = "repeated"


def repeated_files(folder: Path) -> frozenset[str]:
    """Record files that the folder's ``session.json`` marks ``repeated`` (none without one)."""
    path = folder / MANIFEST_NAME
    if not path.is_file():
        return frozenset()
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise UserError(f"{path}: not a readable session manifest ({exc})") from None
    out = set()
    for entry in data.get("runs", []) if isinstance(data, dict) else []:
        for att in entry.get("attempts", []) if isinstance(entry, dict) else []:
            if isinstance(att, dict) and att.get("status") == REPEATED_STATUS:
                out.add(str(att.get("file", "")))
    return frozenset(out)


def mark_exclusions(analyses: Sequence[RunAnalysis], definitions: Definitions) -> None:
    """Fill ``included`` and ``excluded_reason`` of every row (in place).

    Reasons, ``;``-separated: ``training``, ``incomplete``, ``invalid``, ``no_data``,
    ``repeated`` (the session's manifest marks the attempt repeated: the experimenter ran
    it again) and ``superseded`` (an earlier record of a run that the session repeated;
    only with ``drop_repeated_runs``).
    """
    repeated: dict[Path, frozenset[str]] = {}
    for an in analyses:
        r = an.row
        folder = an.path.parent
        if folder not in repeated:
            repeated[folder] = repeated_files(folder)
        reasons = []
        if r.training:
            reasons.append("training")
        if not r.complete:
            reasons.append("incomplete")
        if not r.valid:
            reasons.append("invalid")
        if an.detection is None:
            reasons.append("no_data")
        if an.path.name in repeated[folder]:
            reasons.append("repeated")
        r.excluded_reason = ";".join(reasons)
    if definitions.drop_repeated_runs:
        latest: dict[tuple[str, str, str, int], RunAnalysis] = {}
        for an in analyses:
            r = an.row
            if r.excluded_reason or r.run_index <= 0:
                continue
            key = (r.session, r.participant, r.display, r.run_index)
            kept = latest.get(key)
            if kept is None or r.start_time_utc >= kept.row.start_time_utc:
                if kept is not None:
                    kept.row.excluded_reason = "superseded"
                latest[key] = an
            else:
                r.excluded_reason = "superseded"
    for an in analyses:
        an.row.included = an.row.excluded_reason == ""


def mark_blocks(analyses: Sequence[RunAnalysis]) -> None:
    """``block``: 1 for the display a session did first, 2 for the next (0 outside one).

    From the records' ``session_order``: the display block whose runs come first in the
    session is block 1 (the seed's counterbalanced order).
    """
    first: dict[tuple[str, str], dict[str, int]] = {}
    for an in analyses:
        r = an.row
        if r.session and r.session_order > 0 and not r.training:
            d = first.setdefault((r.participant, r.session), {})
            d[r.display] = min(d.get(r.display, r.session_order), r.session_order)
    for an in analyses:
        r = an.row
        blocks = first.get((r.participant, r.session))
        if blocks and r.display in blocks:
            r.block = 1 + sorted(blocks.values()).index(blocks[r.display])


#: the only datasets the per-run analysis reads (reading is most of its time)
ANALYSIS_DATASETS = (Col.T, Col.E, EventCol.PRESS_T)
#: the attributes the analysis and pooling read besides the required ones (a record has
#: about 60; each costs about as much as a dataset to read)
ANALYSIS_ATTRS = ("session_order", "attempt", "invalid_reason", "steady_state_s")


@dataclass(frozen=True)
class _Unusable:
    """A record that cannot be read or holds nothing to analyse: the RecordError's text."""

    message: str


def _read_usable(path: Path, datasets: Sequence[str]) -> RunRecord | _Unusable:
    """The record with the datasets and `ANALYSIS_ATTRS`, or why it cannot be analysed."""
    try:
        rec = read_record(path, datasets, ANALYSIS_ATTRS)
        why = unusable_reason(rec.attrs, rec.data)
        if why:
            raise RecordError(f"{rec.path}: {why}; nothing to analyse")
    except RecordError as exc:
        return _Unusable(str(exc))
    return rec


def _skip_or_raise(
    path: Path,
    bad: _Unusable,
    skipped: list[tuple[Path, str]] | None,
    skip_ok: Callable[[Path], bool],
) -> None:
    if skipped is None or not skip_ok(path):
        raise RecordError(bad.message)
    skipped.append((path, bad.message.removeprefix(f"{path}: ")))


def load_records(
    records: Iterable[str | os.PathLike[str]],
    datasets: Sequence[str] = ANALYSIS_DATASETS,
    skipped: list[tuple[Path, str]] | None = None,
    skip_ok: Callable[[Path], bool] = lambda _p: True,
    *,
    jobs: int | None = None,
) -> list[RunRecord]:
    """Read the records once, with only the datasets and attributes the analysis needs.

    Pooling, the per-run analysis and the tables then work on these objects (why: reading a
    record's attributes costs more than its analysis; each record is opened once). The
    attributes are the required ones and `ANALYSIS_ATTRS`.

    Parameters
    ----------
    records : iterable of path-like
    datasets : sequence of str
        Datasets to read (`ANALYSIS_DATASETS` and those the detection models need).
    skipped, skip_ok
        As in `analyse_records`: a file that cannot be read or holds nothing to analyse is
        added to ``skipped`` with its reason when ``skip_ok(path)`` says so.
    jobs : int, optional
        Processes reading (`app.analysis.parallel.ordered_map`; None: one per CPU for a
        large set, 1: this process). The records are the same, in the same order.

    Raises
    ------
    RecordError
        A record that cannot be read, when it may not be skipped.
    """
    paths = [Path(item) for item in records]
    out = []
    read = ordered_map(lambda p: _read_usable(p, datasets), paths, jobs)
    for path, rec in zip(paths, read, strict=True):
        if isinstance(rec, _Unusable):
            _skip_or_raise(path, rec, skipped, skip_ok)
            continue
        out.append(rec)
    return out


def read_and_analyse(
    records: Iterable[str | os.PathLike[str]],
    definitions: Definitions,
    skipped: list[tuple[Path, str]] | None = None,
    skip_ok: Callable[[Path], bool] = lambda _p: True,
    root: Path | None = None,
    models: Sequence[DetectionModel] = (),
    tune: bool = False,
    *,
    jobs: int | None = None,
) -> list[tuple[RunRecord, RunAnalysis]]:
    """Read and analyse each record in one pass: `load_records` and `analyse_records` in one.

    Each worker reads a record and analyses it at once, so its datasets never travel between
    processes (960 records: 6.6-7.4 s against 8.0-8.6 s for the two passes). The exclusions
    and display blocks are not marked: they depend on the records analysed together, so
    the caller pools the records first and marks each group (``analyze(analysed=...)``).

    Parameters
    ----------
    records : iterable of path-like
    definitions, skipped, skip_ok, root, models, tune, jobs
        As in `analyse_records` (and `load_records` for ``skipped`` and ``skip_ok``).

    Returns
    -------
    list of (RunRecord, RunAnalysis)
        Per usable record, in order: the record with its attributes only (what pooling
        reads; ``data`` is empty) and its analysis.

    Raises
    ------
    RecordError
        A record that cannot be read, when it may not be skipped.
    """
    pairs = _analyse_each(
        list(records), definitions, skipped, skip_ok, root, models, tune, jobs, keep_attrs=True
    )
    return [(rec, an) for rec, an in pairs if rec is not None]


def _analyse_each(
    items: list[RunRecord | str | os.PathLike[str]],
    definitions: Definitions,
    skipped: list[tuple[Path, str]] | None,
    skip_ok: Callable[[Path], bool],
    root: Path | None,
    models: Sequence[DetectionModel],
    tune: bool,
    jobs: int | None,
    *,
    keep_attrs: bool,
) -> list[tuple[RunRecord | None, RunAnalysis]]:
    """Each usable item read (a path) and analysed in one worker, unmarked, in order; with
    ``keep_attrs`` also its record without datasets (else None): what pooling reads."""
    n_values = sweep_values(definitions)
    datasets = (*ANALYSIS_DATASETS, *datasets_for(models))
    grid = n_values if tune else None

    def one(
        item: RunRecord | str | os.PathLike[str],
    ) -> tuple[RunRecord | None, RunAnalysis] | _Unusable:
        rec = item if isinstance(item, RunRecord) else _read_usable(Path(item), datasets)
        if isinstance(rec, _Unusable):
            return rec
        why = unusable_reason(rec.attrs, rec.data)
        if why:
            return _Unusable(f"{rec.path}: {why}; nothing to analyse")
        an = analyse_record(rec, definitions, n_values, root, models, grid)
        return (RunRecord(path=rec.path, attrs=rec.attrs, data={}) if keep_attrs else None), an

    prepare_kernels(models)
    out = []
    for item, got in zip(items, ordered_map(one, items, jobs), strict=True):
        if isinstance(got, _Unusable):
            path = item.path if isinstance(item, RunRecord) else Path(item)
            _skip_or_raise(path, got, skipped, skip_ok)
            continue
        out.append(got)
    return out


def analyse_records(
    records: Iterable[RunRecord | str | os.PathLike[str]],
    definitions: Definitions,
    skipped: list[tuple[Path, str]] | None = None,
    skip_ok: Callable[[Path], bool] = lambda _p: True,
    root: Path | None = None,
    models: Sequence[DetectionModel] = (),
    tune: bool = False,
    *,
    jobs: int | None = None,
) -> list[RunAnalysis]:
    """Analyse records (objects or paths), mark the exclusions and the display blocks.

    A record that cannot be read, or holds nothing to analyse (``t`` all NaN, rate 0),
    raises RecordError naming it; with ``skipped`` given, a path for which ``skip_ok``
    says so is added to ``skipped`` with its reason instead. ``root``: the ``record``
    column is relative to this folder (when under it). ``models``: detection models to
    apply to every run (`analyse_record`); ``tune``: keep what tuning their thresholds
    needs (on the sweep's grid). ``jobs``: processes analysing the records
    (`app.analysis.parallel.ordered_map`; None: one per CPU for a large set, 1: this
    process); the analyses are the same, in the same order.
    """
    pairs = _analyse_each(
        list(records), definitions, skipped, skip_ok, root, models, tune, jobs, keep_attrs=False
    )
    out = [an for _, an in pairs]
    mark_exclusions(out, definitions)
    mark_blocks(out)
    return out


def format_cell(value: Any) -> str:
    """CSV text of one value: empty for NaN/None, lower-case booleans, 10 significant digits."""
    if value is None:
        return ""
    if isinstance(value, bool | np.bool_):
        return "true" if value else "false"
    if isinstance(value, float | np.floating):
        return "" if not math.isfinite(value) else format(float(value), ".10g")
    return str(value)


def write_csv(path: Path, columns: Sequence[str], rows: Iterable[dict[str, Any]]) -> Path:
    """Write dict rows as CSV with the given column order."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(columns)
        for row in rows:
            w.writerow([format_cell(row.get(c)) for c in columns])
    return path


def write_runs_csv(analyses: Sequence[RunAnalysis], path: Path) -> Path:
    """Write runs.csv (columns `RUN_COLUMNS`, then two per detection model)."""
    extra = list(dict.fromkeys(c for an in analyses for c in an.row.models))
    return write_csv(path, (*RUN_COLUMNS, *extra), (an.row.as_dict() for an in analyses))
