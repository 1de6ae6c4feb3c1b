"""``trackexp simulate``: the seed's Monte-Carlo study (Tables 3-5, Fig. 9) on Dask."""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path
from typing import Any

from app.errors import UserError

HELP = "the seed's Monte-Carlo study: 300 f-domain / 120,000 t-domain cases on Dask"


def register(subparsers: Any) -> None:
    """Add the ``simulate`` subcommand."""
    p = subparsers.add_parser(
        "simulate",
        help=HELP,
        description=(
            "Run the seed's computer-simulation study (Part II Section II, Tables 1-5, Fig. 9): "
            "frozen-time phase margins and ROI of 300 frequency-domain cases, 120,000 "
            "closed-loop time-domain cases (vectorised, exact ZOH), the threshold sweep "
            "n = 2.0..8.0, and table5.csv, best_n.csv, cases.parquet, box plots and report.md "
            "in --out. Chunks run as Dask tasks (an embedded LocalCluster, or --scheduler); a "
            "killed run resumes with the chunks not yet written."
        ),
    )
    a = p.add_argument
    a("--study", default="patel2024", help="study definition (default patel2024, the seed's)")
    a("--out", required=True, type=Path, metavar="DIR", help="output folder (created; resumed)")
    a("--scheduler", default=None, metavar="tcp://HOST:PORT", help="use a running scheduler")
    a("--workers", type=int, default=None, help="LocalCluster workers (default: CPU count)")
    a("--subset", type=int, default=None, metavar="N", help="only the first N cases (run-major)")
    a("--seed", type=int, default=0, help="seed of the remnant noise (default 0)")
    a("--chunk-size", dest="chunk_size", type=int, default=400, help="cases per chunk (<= 400)")
    a(
        "--delay",
        choices=("pade2", "exact"),
        default=None,
        help="pilot delay: the seed's 2nd-order Pade (study default) or exact",
    )
    a(
        "--ce-gain-on",
        dest="ce_gain_on",
        choices=("output", "input"),
        default=None,
        help="where K_c acts: output (seed Eq. A.3, study default) or input",
    )
    a(
        "--tn-rule",
        dest="tn_rule",
        choices=("exclude", "dyn1", "fn"),
        default=None,
        help="how cases without a ROI count (default exclude; dyn1: as DYN1-like runs, TN/FP)",
    )
    a("--no-progress", dest="progress", action="store_false", help="no progress bar")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run or resume the study; returns the exit status."""
    from app.simulate.runner import RunOptions, run_study
    from app.simulate.study import STUDIES

    if args.study not in STUDIES:
        raise UserError(f"--study {args.study!r}: unknown study; expected one of {sorted(STUDIES)}")
    study = STUDIES[args.study]
    changes = {k: getattr(args, k) for k in ("delay", "ce_gain_on", "tn_rule")}
    study = dataclasses.replace(study, **{k: v for k, v in changes.items() if v is not None})
    if args.workers is not None and args.workers <= 0:
        raise UserError(f"--workers must be a positive integer, got {args.workers}")
    if args.subset is not None and args.subset <= 0:
        raise UserError(f"--subset must be a positive integer, got {args.subset}")
    if not 0 < args.chunk_size <= study.per_fcase:
        raise UserError(f"--chunk-size must be in 1..{study.per_fcase}, got {args.chunk_size}")
    if args.out.exists() and not args.out.is_dir():
        raise UserError(f"--out {args.out}: exists and is not a folder")
    opts = RunOptions(
        out=args.out,
        seed=args.seed,
        subset=args.subset,
        scheduler=args.scheduler,
        workers=args.workers,
        chunk_size=args.chunk_size,
        progress=args.progress,
    )
    r = run_study(study, opts)
    print(
        f"simulated {r.n_cases} cases in {r.chunks_total} chunks ({r.chunks_computed} computed, "
        f"{r.chunks_reused} already on disk) in {r.wall_s:.1f} s"
    )
    print(f"report: {args.out / 'report.md'}")
    return 0
