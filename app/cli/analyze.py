"""``trackexp analyze``: the seed's detection analysis of run records, as a report directory."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

HELP = "detection analysis of run records: runs.csv, summary.csv, plots, report.md"


def register(subparsers: Any) -> None:
    """Add the ``analyze`` subcommand."""
    p = subparsers.add_parser(
        "analyze",
        help=HELP,
        description=(
            "Analyse run records as the seed's Section IV does: steady-state RMSE, the "
            "participant's detection and lag, the threshold models' TP/TN/FP/FN and accuracy "
            "per display and case, a threshold sweep, and figures. Directories are searched "
            "recursively for *.h5 records; *.h5.partial files are counted, not read. "
            "Training, incomplete and invalid runs are excluded from the statistics."
        ),
    )
    p.add_argument(
        "paths", nargs="+", metavar="SESSION_DIR_OR_RECORD", help="session folders or .h5 records"
    )
    p.add_argument("--out", required=True, type=Path, metavar="REPORT_DIR", help="report directory")
    p.add_argument(
        "--definitions",
        type=Path,
        metavar="FILE.yaml",
        help="YAML mapping of analysis definitions to change (default: the seed's)",
    )
    p.add_argument(
        "--models",
        metavar="NAME,NAME",
        help="detection models to evaluate on the same runs, comma-separated: built-in "
        "e_de (default; the combined model), e_de_u, e_de_u_y, e_lp, e_de_lag, e_u_weighted, "
        "or a name from the definitions' detection_models",
    )
    p.add_argument(
        "--tune",
        action="store_true",
        help="also choose each model's thresholds on the data, with leave-one-participant-"
        "out cross-validation: held-out accuracy beside the in-sample one (tuning.csv)",
    )
    p.add_argument("--no-plots", action="store_true", help="skip the PNG figures")
    p.add_argument(
        "--allow-mixed",
        action="store_true",
        help="records of several experiment configurations, or of several sessions of a "
        "participant: warn and write one report per group (REPORT_DIR/<group>) instead of "
        "refusing",
    )
    p.add_argument(
        "--strict",
        action="store_true",
        help="a file in a folder that cannot be analysed is an error (default: skipped, named)",
    )
    p.add_argument(
        "--identify",
        nargs="?",
        const="0:30",
        default=None,
        metavar="START:END",
        help="also identify the pilot model in the included runs (trackexp identify, window "
        "default 0:30) into REPORT_DIR/identify and add a section to report.md",
    )
    p.add_argument(
        "--stats",
        action="store_true",
        help="also compute the seed's Section IV statistics (trackexp stats) into REPORT_DIR; "
        "implies --identify",
    )
    p.add_argument(
        "--roi",
        choices=("model", "data"),
        default="model",
        help="ROI the detection models are scored against: model (default, the "
        "experiment's: from M to the press) or data (also score them against the ROI of the "
        "pilot identified along each run, trackexp identify --time-varying, computed for the "
        "included runs into REPORT_DIR/identify_tv; both side by side in report.md)",
    )
    p.add_argument(
        "--roi-file",
        type=Path,
        metavar="ROI_TV.csv",
        help="read the data ROI from this roi_tv.csv (of trackexp identify --time-varying) "
        "instead of computing it; implies --roi data",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run the analysis; returns the exit status."""
    import time

    from app.analysis.definitions import load_definitions
    from app.analysis.models import resolve_models
    from app.analysis.pooling import common_root, pool_groups
    from app.analysis.runs import find_records, read_and_analyse
    from app.errors import UserError
    from app.record.lock import locked_by

    definitions = load_definitions(args.definitions)
    if args.stats and args.identify is None:
        args.identify = "0:30"  # the statistics need omega_c and phi_m of the DYN1 part
    names = [n.strip() for n in (args.models or "").split(",") if n.strip()]
    models = resolve_models(definitions, names or None)  # an unknown name fails here
    if args.identify is not None:
        from app.identify.record import parse_window

        parse_window(args.identify)  # a bad window fails before anything is written
    roi_table = None
    if args.roi_file is not None:
        from app.analysis.roi_data import read_roi_table

        roi_table = read_roi_table(args.roi_file)  # a bad file fails before anything is written
    records, partials = find_records(args.paths)  # a missing path fails before anything is written
    for p in partials:
        pid = locked_by(p)
        if pid is not None:
            print(f"note: {p}: recording in progress by pid {pid} (not read)", file=sys.stderr)
    # each record is read and analysed once, here (one pass, app.analysis.runs): pooling
    # reads the attributes, and every report marks and tabulates the analyses of its group
    started = time.perf_counter()
    named = {Path(p) for p in args.paths if Path(p).is_file()}
    skipped: list[tuple[Path, str]] = []
    root = common_root(args.paths)
    pairs = read_and_analyse(
        records, definitions, skipped, lambda p: p not in named, root, models, args.tune
    )
    loaded = [rec for rec, _ in pairs]
    analysis_of = {rec.path: an for rec, an in pairs}
    if roi_table is not None:
        from app.analysis.roi_data import match_rois

        match_rois([rec.path for rec in loaded], roi_table, str(args.roi_file))
    args.roi_table = roi_table
    groups, problems = pool_groups(loaded)
    if problems and not args.allow_mixed:
        raise UserError(
            "; ".join(problems) + ": analyse them separately, or pass --allow-mixed to split "
            "the report by configuration and session"
        )
    if not problems:  # checked just now: the report need not pool them again
        return _one(
            args, args.paths, args.out, definitions, None, False, loaded, skipped, models,
            [an for _, an in pairs], started,
        )  # fmt: skip
    by_path = {rec.path: rec for rec in loaded}
    for line in problems:
        print(f"warning: {line}; the report is split into {len(groups)} groups", file=sys.stderr)
    from app.analysis.report import NothingIncluded

    status = 0
    for g in groups:
        print(f"group {g.label}: {len(g.records)} records")
        try:
            mine = [by_path[p] for p in g.records]
            _one(
                args,
                [str(p) for p in g.records],
                args.out / g.label,
                definitions,
                root,
                False,
                mine,
                None,
                models,
                [analysis_of[p] for p in g.records],
            )
        except NothingIncluded as exc:  # the other groups still get their report
            print(f"trackexp analyze: group {g.label}: {exc}", file=sys.stderr)
            status = exc.exit_status
    return status


def _one(
    args: argparse.Namespace,
    paths: list[str],
    out_dir: Path,
    definitions: Any,
    root: Path | None,
    check_pooling: bool,
    loaded: list[Any],
    skipped: list[tuple[Path, str]] | None = None,
    models: Any = None,
    analysed: list[Any] | None = None,
    started: float | None = None,
) -> int:
    """One report directory: the analysis of ``paths`` into ``out_dir`` (``analysed``: the
    records' analyses, unmarked; ``started``: when their reading began)."""
    from app.analysis.report import analyze
    from app.errors import UserError
    from app.record.folders import disk_full_message, is_disk_full, prepare_out_dir

    out = prepare_out_dir(out_dir)
    before = {p.name for p in out.iterdir()}
    try:
        result = analyze(
            paths,
            out,
            definitions,
            plots=not args.no_plots,
            definitions_source=str(args.definitions) if args.definitions else "",
            strict=args.strict,
            check_pooling=check_pooling,
            root=root,
            loaded=loaded,
            skipped=skipped or [],
            models=models,
            tune=args.tune,
            analysed=analysed,
            started=started,
        )
    except (OSError, RuntimeError) as exc:
        if not is_disk_full(exc):
            raise
        for p in out.iterdir():  # what this run began to write is incomplete: never leave it
            if p.name not in before and p.is_file():
                p.unlink()
        raise UserError(disk_full_message(out, "the report")) from None
    for path, why in result.skipped:
        print(f"skipped {path}: {why}", file=sys.stderr)
    c = result.counts
    print(
        f"analysed {c['records']} records ({c['included']} included, {c['excluded']} excluded: "
        f"{c['training']} training, {c['incomplete']} incomplete, {c['invalid']} invalid, "
        f"{c['repeated']} repeated, {c['superseded']} superseded; "
        f"{c['partial_files']} .h5.partial not read"
        f"{'; ' + str(c['skipped']) + ' skipped' if c.get('skipped') else ''}) "
        f"in {result.seconds:.1f} s"
    )
    if args.models:
        _print_models(result)
    if args.roi == "data" or args.roi_file is not None:
        _data_roi(args, result, definitions)
    if args.identify is not None:
        from app.analysis.report import append_identification

        folder = append_identification(result, (args.identify,), plots=not args.no_plots)
        print(f"identification: {folder}")
    if args.stats:
        from app.stats.output import run_stats

        print(f"statistics: {run_stats(out).files['md']}")
    print(f"report: {result.files['report']}")
    return 0


def _data_roi(args: argparse.Namespace, result: Any, definitions: Any) -> None:
    """Score the models against the data ROI too (``--roi data`` / ``--roi-file``)."""
    from app.analysis.roi_data import (
        append_data_roi,
        compute_roi_table,
        match_rois,
        read_roi_table,
    )

    table = getattr(args, "roi_table", None)
    source = str(args.roi_file) if args.roi_file is not None else ""
    included = [an.path for an in result.analyses if an.row["included"]]
    if table is None:
        folder = result.out_dir / "identify_tv"
        path = compute_roi_table(included, folder, plots=not args.no_plots) if included else None
        if path is None:
            print("data ROI: no included run to identify")
            return
        table = read_roi_table(path)
        source = f"{folder.name}/{path.name}"
    # a given file was matched against all records before the analysis (one group may miss)
    rois = match_rois([an.path for an in result.analyses], table, source, require=False)
    rows = append_data_roi(result, rois, definitions, source)
    print(f"data ROI ({source}): {sum(r['no_data_roi'] for r in rows)} DYN12 runs without one")
    for r in rows:
        print(
            f"  {r['display']}/{r['case']}: combined accuracy model ROI "
            f"{r['combined_model_acc']:.1f} %, data ROI {r['combined_data_acc']:.1f} % "
            f"({r['data_scored']} of {r['runs']} runs scored)"
        )


def _print_models(result: Any) -> None:
    """Each model's accuracy per case, as in report.md's table."""
    from app.analysis.summary import model_accuracy_column

    names = result.models
    width = max(8, *(len(n) for n in names))
    print("accuracy per case [%]: " + "  ".join(["display/case".ljust(20), "subject".rjust(8),
                                                 *(n.rjust(width) for n in names)]))  # fmt: skip
    for r in result.summary:
        cells = [f"{r.get(model_accuracy_column(n), float('nan')):{width}.2f}" for n in names]
        label = f"{r['display']}/{r['case']}"
        print("  " + "  ".join([label.ljust(20), f"{r['subject_accuracy_pct']:8.2f}", *cells]))
