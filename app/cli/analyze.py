"""``trackexp analyze``: the seed's detection analysis of run records, as a report directory."""

from __future__ import annotations

import argparse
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
    p.add_argument("--no-plots", action="store_true", help="skip the PNG figures")
    p.add_argument(
        "--allow-mixed",
        action="store_true",
        help="records of several experiment configurations, or of several sessions of a "
        "participant: warn and write one report per group (REPORT_DIR/<group>) instead of "
        "refusing",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run the analysis; returns the exit status."""
    import sys

    from app.analysis.definitions import load_definitions
    from app.analysis.pooling import common_root, pool_groups
    from app.analysis.report import analyze
    from app.analysis.runs import find_records
    from app.errors import UserError

    definitions = load_definitions(args.definitions)
    records, _partials = find_records(args.paths)  # a missing path fails before anything is written
    groups, problems = pool_groups(records)
    if problems and not args.allow_mixed:
        raise UserError(
            "; ".join(problems) + ": analyse them separately, or pass --allow-mixed to split "
            "the report by configuration and session"
        )
    source = str(args.definitions) if args.definitions else ""
    if not problems:
        return _report(analyze(args.paths, args.out, definitions, plots=not args.no_plots,
                               definitions_source=source))  # fmt: skip
    for line in problems:
        print(f"warning: {line}; the report is split into {len(groups)} groups", file=sys.stderr)
    root = common_root(args.paths)
    for g in groups:
        print(f"group {g.label}: {len(g.records)} records")
        _report(analyze([str(p) for p in g.records], args.out / g.label, definitions,
                        plots=not args.no_plots, definitions_source=source,
                        check_pooling=False, root=root))  # fmt: skip
    return 0


def _report(result: Any) -> int:
    c = result.counts
    print(
        f"analysed {c['records']} records ({c['included']} included, {c['excluded']} excluded: "
        f"{c['training']} training, {c['incomplete']} incomplete, {c['invalid']} invalid, "
        f"{c['repeated']} repeated, {c['superseded']} superseded; "
        f"{c['partial_files']} .h5.partial not read) in {result.seconds:.1f} s"
    )
    print(f"report: {result.files['report']}")
    return 0
