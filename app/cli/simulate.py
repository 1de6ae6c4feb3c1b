"""``trackexp simulate``: the seed's Monte-Carlo study (Tables 3-5, Fig. 9) on Dask."""

from __future__ import annotations

import argparse
import dataclasses
import math
import re
from pathlib import Path
from typing import TYPE_CHECKING, Any

from app.errors import UserError

if TYPE_CHECKING:
    from app.simulate.runner import RunOptions

#: ``app.simulate.study.TN_RULES`` and ``TV_SCHEMES`` (spelt out: the study module pulls in
#: numpy and scipy, and every ``trackexp`` command builds this parser)
TN_RULES: tuple[str, ...] = ("exclude", "dyn1", "fn", "mixed")
TV_SCHEMES: tuple[str, ...] = ("parameters", "matrices")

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
    a(
        "--study",
        default="patel2024",
        metavar="NAME|FILE.yaml",
        help=(
            "study definition: patel2024 (default, the seed's), a shipped study (dyn21, "
            "rates) or a study file (docs/studies.md)"
        ),
    )
    a("--out", required=True, metavar="DIR", help="output folder (created; resumed; locked)")
    a("--scheduler", default=None, metavar="tcp://HOST:PORT", help="use a running scheduler")
    a(
        "--worker-timeout",
        dest="worker_timeout",
        type=float,
        default=60.0,
        metavar="S",
        help="stop (exit 1, resumable) after S seconds without any Dask worker (default 60)",
    )
    a("--workers", type=int, default=None, help="LocalCluster workers (default: CPU count)")
    a(
        "--subset",
        type=int,
        default=None,
        metavar="N",
        help="only N cases, drawn across the whole grid stratified by G_CE",
    )
    a("--seed", type=int, default=0, help="seed of the remnant noise, >= 0 (default 0)")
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
        choices=TN_RULES,
        default=None,
        help=(
            "how cases without a ROI count (default mixed: dM = 0 left out, the others as "
            "DYN1-like runs, TN/FP; exclude: all left out; dyn1: all as DYN1-like runs; "
            "fn: missed transitions)"
        ),
    )
    a(
        "--tv-scheme",
        dest="tv_scheme",
        choices=TV_SCHEMES,
        default=None,
        help=(
            "the pilot's transition: parameters (K_p, K_e, tau_e each on a sigmoid; default) "
            "or matrices (each element of Eq. A.4's A, B, C, D on it)"
        ),
    )
    a(
        "--readings",
        action="store_true",
        help=(
            "print Table 5 under every reading the seed leaves open (no-ROI rule x transition "
            "scheme) beside the seed's, with the distance of each, into --out/readings.md"
        ),
    )
    a("--no-progress", dest="progress", action="store_false", help="no progress bar")
    p.set_defaults(func=run)


_SCHEDULER = re.compile(r"^(?:(?:tcp|tls)://)?(?:\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9._-]+):(\d{1,5})$")


def _check_scheduler(address: str) -> None:
    m = _SCHEDULER.match(address)
    if m is None or not 0 < int(m.group(1)) < 65536:
        raise UserError(
            f"--scheduler {address[:200]!r}: expected tcp://HOST:PORT of a running `dask scheduler`"
        )


def _options(args: argparse.Namespace, study_per_fcase: int) -> RunOptions:
    from app.simulate.runner import RunOptions

    if not args.out.strip():
        raise UserError("--out: empty; expected a folder")
    if args.workers is not None and args.workers <= 0:
        raise UserError(f"--workers must be a positive integer, got {args.workers}")
    if args.subset is not None and args.subset <= 0:
        raise UserError(f"--subset must be a positive integer, got {args.subset}")
    if not 0 <= args.seed < 2**63:
        raise UserError(f"--seed must be an integer in 0..2**63-1, got {args.seed}")
    if not 0 < args.chunk_size <= study_per_fcase:
        raise UserError(f"--chunk-size must be in 1..{study_per_fcase}, got {args.chunk_size}")
    if not (math.isfinite(args.worker_timeout) and args.worker_timeout > 0.0):
        raise UserError(f"--worker-timeout must be a positive number, got {args.worker_timeout}")
    if args.scheduler is not None:
        _check_scheduler(args.scheduler)
    out = Path(args.out)
    for p in (out, *out.parents):
        if p.exists():
            if not p.is_dir():
                raise UserError(f"--out {out}: {p} is a file, expected a folder")
            break
    return RunOptions(
        out=out,
        seed=args.seed,
        subset=args.subset,
        scheduler=args.scheduler,
        workers=args.workers,
        chunk_size=args.chunk_size,
        progress=args.progress,
        worker_timeout=args.worker_timeout,
    )


def _errors_only(record: Any) -> bool:
    """Logging filter: errors and worse pass, warnings and below do not."""
    import logging

    return bool(record.levelno >= logging.ERROR)


def quiet_dask_loggers() -> None:
    """Keep distributed's client warnings and asyncio's task tracebacks off the terminal.

    A filter, not a level, for ``distributed.client``: importing distributed (later, and
    only when a cluster is needed) sets its loggers' levels from its configuration, which
    would undo a level set now.
    """
    import logging

    client = logging.getLogger("distributed.client")
    if _errors_only not in client.filters:
        client.addFilter(_errors_only)
    logging.getLogger("asyncio").setLevel(logging.CRITICAL)


def run(args: argparse.Namespace) -> int:
    """Run or resume the study (or print the readings table); returns the exit status."""
    from app.simulate.studyfile import load_study

    # the study file first: a bad one fails before Dask and pyarrow are even imported
    definition = load_study(args.study)
    changes = {k: getattr(args, k) for k in ("delay", "ce_gain_on", "tn_rule", "tv_scheme")}
    parts = []
    for part, study in definition.parts:
        try:
            study = dataclasses.replace(
                study, **{k: v for k, v in changes.items() if v is not None}
            )
        except ValueError as exc:
            raise UserError(f"simulate: {exc}") from None
        parts.append((part, study))
    opts = _options(args, min(s.per_fcase for _, s in parts))
    if args.readings:
        if definition.has_parts:
            raise UserError(
                f"--readings: the study {definition.name!r} has parts; expected a study "
                "without parts"
            )
        from app.simulate.readings import run_readings

        text = run_readings(parts[0][1], opts)
        print(text)
        print(f"readings: {opts.out / 'readings.md'}")
        return 0

    import pyarrow.parquet as pq

    from app.simulate.onset import model_rows, write_study_outputs
    from app.simulate.runner import run_study

    # A result fetch that times out (`runner._collect`, a worker lost) leaves distributed's
    # "Couldn't gather ... rescheduling" warning and an unretrieved AllExit of its gather
    # task, which asyncio prints as a traceback when the task is collected, possibly at
    # exit. The case is handled and reported in one line, so neither reaches the terminal.
    # Set here, by the command that owns the terminal, not by the library.
    quiet_dask_loggers()
    rows = []
    for part, study in parts:
        popts = dataclasses.replace(opts, out=opts.out / part) if definition.has_parts else opts
        r = run_study(study, popts)
        label = f"{part}: " if definition.has_parts else ""
        print(
            f"{label}simulated {r.n_cases} cases in {r.chunks_total} chunks ({r.chunks_computed} "
            f"computed, {r.chunks_reused} already on disk) in {r.wall_s:.1f} s"
        )
        print(f"{label}report: {popts.out / 'report.md'}")
        table = r.cases if r.cases is not None else pq.read_table(popts.out / "cases.parquet")
        cols = {name: table.column(name).to_numpy() for name in table.column_names}
        rows.extend(model_rows(part, study, cols))
    drop = parts[0][1].onset_drop_pct
    write_study_outputs(opts.out, rows, drop, definition.name)
    print(f"onset: {opts.out / 'onset.md'}, {opts.out / 'accuracy_vs_transition.png'}")
    return 0
