"""The report directory: CSV tables, PNG figures and a report.md that reads on its own.

:func:`analyze` reads the records, computes the tables (:mod:`app.analysis.summary`,
:mod:`app.analysis.sweep`) and writes them as CSV, draws the figures
(:mod:`app.analysis.plots`) and has :mod:`app.analysis.report_md` write report.md from the
same tables; :func:`append_identification` adds the pilot identification to it.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from app.analysis.definitions import Definitions
from app.analysis.detection import derivative
from app.analysis.models import DetectionModel, resolve_models
from app.analysis.parallel import default_jobs, ordered_map
from app.analysis.pooling import common_root, pooling_problems
from app.analysis.report_md import write_report
from app.analysis.runs import (
    RunAnalysis,
    analyse_records,
    find_records,
    mark_blocks,
    mark_exclusions,
    read_and_analyse,
    sweep_values,
    write_csv,
    write_runs_csv,
)
from app.analysis.summary import (
    LAG_COLUMNS,
    RMSE_COLUMNS,
    RMSE_DISPLAY_COLUMNS,
    SUMMARY_COLUMNS,
    VARIANCE_COLUMNS,
    exclusion_counts,
    lag_stats,
    model_accuracy_column,
    rmse_display_table,
    rmse_table,
    table9,
    variance_table,
)
from app.analysis.sweep import SWEEP_COLUMNS, best_n, sweep_table
from app.analysis.tuning import TUNING_COLUMNS, TUNING_FOLD_COLUMNS, tune_models
from app.errors import UserError
from app.record.hdf5 import RunRecord, read_record
from app.record.layout import Col

__all__ = ["AnalysisOutput", "NothingIncluded", "analyze", "append_identification"]


class NothingIncluded(UserError):
    """Every record was excluded: there is nothing to compute a statistic from.

    Not a mistake in the command (the records are fine, they are only all training,
    incomplete ...), so the exit status is 1, not 2. runs.csv is written all the same:
    it says why each record was excluded.
    """

    exit_status = 1


@dataclass(frozen=True)
class AnalysisOutput:
    """What `analyze` wrote.

    Attributes
    ----------
    out_dir : Path
    files : dict
        Name -> path of every file written.
    counts : dict
        Records read, included, excluded per reason, partial files seen.
    analyses : list of RunAnalysis
    seconds : float
        Wall time of the analysis.
    """

    out_dir: Path
    files: dict[str, Path]
    counts: dict[str, int]
    analyses: list[RunAnalysis]
    seconds: float
    #: files found in a folder that could not be analysed, with the reason
    skipped: list[tuple[Path, str]] = field(default_factory=list)
    #: the rows of summary.csv and the names of the detection models in it
    summary: list[dict[str, Any]] = field(default_factory=list)
    models: tuple[str, ...] = ()


def analyze(
    paths: Sequence[str | os.PathLike[str]],
    out_dir: str | os.PathLike[str],
    definitions: Definitions,
    *,
    plots: bool = True,
    definitions_source: str = "",
    strict: bool = False,
    check_pooling: bool = True,
    root: Path | None = None,
    loaded: Sequence[RunRecord] | None = None,
    skipped: Sequence[tuple[Path, str]] = (),
    models: Sequence[DetectionModel] | None = None,
    tune: bool = False,
    jobs: int | None = None,
    analysed: Sequence[RunAnalysis] | None = None,
    started: float | None = None,
) -> AnalysisOutput:
    """Analyse records and write the report directory.

    Parameters
    ----------
    paths : sequence of path-like
        Session folders (searched recursively for ``*.h5``) and record files.
    out_dir : path-like
        Report directory (created; files of the same name are replaced).
    definitions : Definitions
    plots : bool
        Write the PNG figures.
    definitions_source : str
        Where the definitions came from, for the report.
    strict : bool
        A file found in a folder that cannot be analysed is an error; by default it is
        skipped and named with its reason (``AnalysisOutput.skipped``, report.md).
        A record named in ``paths`` is always an error when it cannot be read.
    check_pooling : bool
        Refuse records of more than one experiment configuration, or of more than one
        session of a participant (`app.analysis.pooling`); False: the caller has split them.
    root : Path, optional
        runs.csv names records relative to this folder (default: the common folder of the
        directories in ``paths``).
    loaded : sequence of RunRecord, optional
        The records of ``paths`` already read (`app.analysis.runs.load_records`): they are
        not read again. None: read here.
    skipped : sequence of (Path, str)
        With ``loaded``: the files its reading skipped, with the reason.
    models : sequence of DetectionModel, optional
        Detection models evaluated on every run (default:
        `app.analysis.models.DEFAULT_MODELS`); ``loaded`` must hold their datasets.
    tune : bool
        Also tune every model's thresholds with leave-one-participant-out
        cross-validation (`app.analysis.tuning`): tuning.csv and tuning_folds.csv.
    jobs : int, optional
        Processes reading and analysing the records (`app.analysis.parallel.ordered_map`;
        None: one per CPU for a large set, 1: this process). Every table is the same.
    analysed : sequence of RunAnalysis, optional
        With ``loaded``: the analyses of those records, not yet marked
        (`app.analysis.runs.read_and_analyse`); they are marked here, not analysed again.
    started : float, optional
        ``time.perf_counter()`` when the caller began (the reading): the reported seconds
        count from then. None: from this call.

    Returns
    -------
    AnalysisOutput

    Raises
    ------
    UserError
        Missing path, no records found, or a file that is not a run record.
    """
    start = time.perf_counter() if started is None else started
    records, partials = find_records(paths)
    if not records:
        where = ", ".join(str(p) for p in paths)
        raise UserError(f"{where}: no run records (*.h5) found")
    named = {Path(p) for p in paths if Path(p).is_file()}
    skipped = list(skipped)
    if models is None:
        models = resolve_models(definitions)
    root = root or common_root(paths)
    if loaded is None:  # one pass: each record read and analysed by the same worker
        pairs = read_and_analyse(
            records, definitions, skipped, lambda p: p not in named, root, models, tune,
            jobs=jobs,
        )  # fmt: skip
        loaded = [rec for rec, _ in pairs]
        analysed = [an for _, an in pairs]
    if check_pooling and (problems := pooling_problems(loaded)):
        raise UserError(
            "; ".join(problems) + ": analyse them separately, or pass --allow-mixed to split "
            "the report by configuration and session"
        )
    if analysed is None:
        analyses = analyse_records(
            loaded, definitions, skipped, lambda p: p not in named, root, models, tune,
            jobs=jobs,
        )  # fmt: skip
    else:
        analyses = list(analysed)
        mark_exclusions(analyses, definitions)
        mark_blocks(analyses)
    if skipped and strict:
        first, why = skipped[0]
        raise UserError(
            f"--strict: {len(skipped)} file(s) cannot be analysed; first {first}: {why}"
        )
    if not analyses:
        raise UserError(
            f"{', '.join(str(p) for p in paths)}: no readable run records "
            f"({len(skipped)} skipped; first {skipped[0][0]}: {skipped[0][1]})"
        )
    rows = [an.row for an in analyses]
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files: dict[str, Path] = {"runs": write_runs_csv(analyses, out / "runs.csv")}
    if not any(r.included for r in rows):
        counts = exclusion_counts(rows, len(partials))
        why = ", ".join(
            f"{counts[k]} {k}"
            for k in ("training", "incomplete", "invalid", "no_data", "repeated", "superseded")
            if counts[k]
        )
        raise NothingIncluded(
            f"{', '.join(str(p) for p in paths)}: all {len(rows)} records are excluded ({why}); "
            f"no statistic, table or figure written; {files['runs']} lists every record with "
            "its reason"
        )
    names = [m.name for m in models]
    t9 = table9(rows, names)
    files["summary"] = write_csv(
        out / "summary.csv", (*SUMMARY_COLUMNS, *map(model_accuracy_column, names)), t9
    )
    lags = lag_stats(rows)
    files["lags"] = write_csv(out / "lags.csv", LAG_COLUMNS, lags)
    n_values = sweep_values(definitions)
    sweep = sweep_table(analyses, n_values)
    files["sweep"] = write_csv(out / "sweep.csv", SWEEP_COLUMNS, sweep)
    best = best_n(sweep)
    files["best_n"] = write_csv(out / "best_n.csv", SWEEP_COLUMNS, best)
    rmse = rmse_table(rows)
    files["rmse"] = write_csv(out / "rmse.csv", RMSE_COLUMNS, rmse)
    rmse_display = rmse_display_table(rmse)
    files["rmse_display"] = write_csv(out / "rmse_display.csv", RMSE_DISPLAY_COLUMNS, rmse_display)
    variances = variance_table(rows)
    files["variances"] = write_csv(out / "variances.csv", VARIANCE_COLUMNS, variances)
    tuning: list[dict[str, Any]] = []
    if tune:
        tuning, folds = tune_models(analyses, models, n_values)
        files["tuning"] = write_csv(out / "tuning.csv", TUNING_COLUMNS, tuning)
        files["tuning_folds"] = write_csv(out / "tuning_folds.csv", TUNING_FOLD_COLUMNS, folds)
    counts = exclusion_counts(rows, len(partials))
    counts["skipped"] = len(skipped)
    figures: dict[str, Path] = {}
    if plots:
        figures = _write_figures(analyses, sweep, definitions, out, (t9, names), jobs)
        files.update(figures)
    files["report"] = write_report(
        out / "report.md",
        paths=paths,
        definitions=definitions,
        definitions_source=definitions_source,
        counts=counts,
        partials=partials,
        skipped=skipped,
        summary=t9,
        lags=lags,
        best=best,
        rmse=rmse,
        rmse_display=rmse_display,
        variances=variances,
        figures=figures,
        steady_windows=[an.detection.steady_window for an in analyses if an.detection],
        models=models,
        tuning=tuning,
    )
    return AnalysisOutput(
        out, files, counts, analyses, time.perf_counter() - start, skipped, t9, tuple(names)
    )


def _example_run(analyses: Sequence[RunAnalysis]) -> RunAnalysis | None:
    """A run like the seed's Fig. 14: compensatory, slowest G, participant's and model's TP."""
    inc = [an for an in analyses if an.row["included"] and an.detection is not None]

    def rank(an: RunAnalysis) -> tuple[int, int, int, float, str]:
        r = an.row
        return (
            0 if float(r["G"]) > 0 else 1,
            0 if r["subject_category"] == "TP" and r["combined_category"] == "TP" else 1,
            0 if r["display"] == "compensatory" else 1,
            float(r["G"]),
            str(r["record"]),
        )

    return min(inc, key=rank) if inc else None


def _write_figures(
    analyses: Sequence[RunAnalysis],
    sweep: Sequence[dict[str, Any]],
    d: Definitions,
    out: Path,
    model_table: tuple[Sequence[dict[str, Any]], Sequence[str]] = ((), ()),
    jobs: int | None = None,
) -> dict[str, Path]:
    """Draw every figure once; ``model_table``: summary rows and model names (models.png).

    The figures are independent: with ``jobs`` (None: as many processes as the analysis of
    these records gets) they are drawn in forked processes, each a whole figure.
    """
    import importlib

    for module in ("matplotlib.figure", "matplotlib.backends.backend_agg"):
        importlib.import_module(module)  # before any fork: the workers do not import it again

    from app.analysis import plots

    rows = [an.row for an in analyses]
    table, names = model_table
    # the costliest first (sweep 1.1 s, RMSE 1.0 s, ...), so that two workers end together
    todo: list[tuple[str, Callable[[], Path]]] = [
        ("fig_sweep", lambda: plots.plot_sweep(sweep, out / "sweep.png", rows)),
        ("fig_rmse", lambda: plots.plot_rmse(rows, out / "rmse.png")),
        ("fig_model_accuracy", lambda: plots.plot_model_accuracy(rows, out / "model_accuracy.png")),
        ("fig_detection_lag", lambda: plots.plot_detection_lags(rows, out / "detection_lag.png")),
    ]
    example = _example_run(analyses)
    if example is not None and example.detection is not None:
        todo.append(("fig_example", lambda: _plot_example(example, d, out)))
    if names:
        todo.append(
            ("fig_models", lambda: plots.plot_accuracy_by_G(table, names, out / "models.png", rows))
        )
    n_jobs = min(len(todo), default_jobs(len(rows)) if jobs is None else jobs)
    drawn = ordered_map(lambda item: item[1](), todo, n_jobs, span=1)
    return {name: path for (name, _draw), path in zip(todo, drawn, strict=True)}


def _plot_example(example: RunAnalysis, d: Definitions, out: Path) -> Path:
    """The example run's e and de/dt (`_example_run`), read again: only t and e."""
    from app.analysis import plots

    assert example.detection is not None
    rec = read_record(example.path, (Col.T, Col.E), ())  # not its ~25 other datasets
    t = np.asarray(rec[Col.T], dtype=float)
    e = np.asarray(rec[Col.E], dtype=float)
    de = derivative(e, float(rec.attrs["rate_hz"]), d.de_method, d.de_first)
    r = example.row
    title = (
        f"participant {r['participant']}, {r['display']} {r['case']} (G = {float(r['G']):g}), "
        f"realization {r['realization']}: participant {r['subject_category']}, "
        f"combined model {r['combined_category']}"
    )
    return plots.plot_example_trace(
        t, e, de, example.detection, d, out / "example_trace.png", title
    )


def append_identification(
    result: AnalysisOutput,
    windows: Sequence[str] = ("0:30",),
    *,
    jobs: int = 0,
    plots: bool = True,
) -> Path:
    """Identify the pilot in the included records (``trackexp analyze --identify``).

    Writes the identification (app.identify) into ``REPORT_DIR/identify/`` and appends its
    section to report.md.

    Parameters
    ----------
    result : AnalysisOutput
        What `analyze` wrote.
    windows : sequence of str
        Fitted windows, ``START:END`` [s].
    jobs : int
        Worker processes (0: one per CPU).
    plots : bool
        Write the identification's figures.

    Returns
    -------
    Path
        The identification's folder.
    """
    from app.identify.output import markdown_section, run_identification
    from app.identify.record import IdentifyOptions, parse_window

    records = [an.path for an in result.analyses if an.row["included"]]
    folder = result.out_dir / "identify"
    section = ["\n## Pilot identification (seed Appendix E, Fig. 16)\n"]
    if records:
        options = IdentifyOptions(windows=tuple(parse_window(w) for w in windows))
        ident = run_identification(records, folder, options, jobs=jobs, progress=False, plots=plots)
        section.append(
            f"Included runs only; full tables in `{folder.name}/` (identification.csv, "
            "summary.csv, comparison.csv).\n"
        )
        section.append(markdown_section(ident, level=3, link_prefix=f"{folder.name}/"))
    else:
        section.append("No included run to identify.\n")
    report = result.files["report"]
    with report.open("a", encoding="utf-8") as f:
        f.write("\n".join(section))
    return folder
