"""Run a study on Dask: frequency-domain stage, time-domain chunks, Parquet, outputs.

Layout of the output folder ``DIR``:

- ``manifest.json``: study definition, seed, selection, chunk size (a resume must match);
- ``fcases.parquet``: one row per frequency-domain case (ROI start, phase margins);
- ``chunks/c<first case>_<count>.parquet``: one file per finished chunk, written atomically by
  the client as results arrive, so a killed run resumes with the chunks not yet written;
- ``cases.parquet``: every time-domain case with its parameters and reductions;
- ``table5.csv``, ``best_n.csv``, ``fig9_boxplots.png``, ``report.md``.

Chunks go to the scheduler as tasks (``dask.distributed``): an embedded ``LocalCluster`` by
default, or any running scheduler (``tcp://host:port``). Results depend only on the study, the
seed and the case ids, never on the workers or the chunk size.

A lost worker: every task is a pure function of its arguments (the study definition travels
with each task; nothing is scattered, so no data lives only on one worker) and its result is
written by the client, so the scheduler re-runs the tasks of a dead worker on another worker
or on a replacement that joins later. With no worker at all for ``worker_timeout`` seconds
the study stops (:class:`NoWorkerLeft`, exit status 1) with what it has written kept for the
resume. The output folder is locked for the run (:mod:`app.simulate.lock`).
"""

from __future__ import annotations

import dataclasses
import functools
import json
import os
import time
from collections.abc import Callable, Iterator
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, cast

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from app.errors import UserError
from app.simulate.chunk import fdomain_case, run_chunk
from app.simulate.lock import hold_study
from app.simulate.study import Study, select_cases

__all__ = ["NoWorkerLeft", "RunOptions", "RunResult", "plan_chunks", "run_study"]


class NoWorkerLeft(UserError):
    """The scheduler had no worker for ``worker_timeout`` seconds; the study stopped.

    Not bad input -- the same command resumes it -- hence exit status 1, not 2.
    """

    exit_status = 1


MANIFEST_VERSION = 1


@dataclass(frozen=True)
class RunOptions:
    """How to run a study.

    Parameters
    ----------
    out : Path
        Output folder.
    seed : int
        Study seed (remnant noise).
    subset : int or None
        Number of cases (``select_cases``); None for all.
    scheduler : str or None
        Address of a running Dask scheduler; None starts a ``LocalCluster``.
    workers : int or None
        Workers of the ``LocalCluster`` (default: CPU count).
    chunk_size : int
        Cases per chunk, at most one frequency-domain case (400 for the seed).
    progress : bool
        Show a progress bar with ETA.
    worker_timeout : float
        Seconds without any Dask worker after which the study stops (:class:`NoWorkerLeft`).
    """

    out: Path
    seed: int = 0
    subset: int | None = None
    scheduler: str | None = None
    workers: int | None = None
    chunk_size: int = 400
    progress: bool = True
    worker_timeout: float = 60.0


@dataclass(frozen=True)
class RunResult:
    """What a run did: chunks computed now / found on disk, wall time [s] of the stages, and
    the cases (``cases.parquet`` as written; None only where a caller builds one by hand)."""

    n_cases: int
    chunks_total: int
    chunks_computed: int
    chunks_reused: int
    wall_s: float
    cases: pa.Table | None = field(default=None, compare=False, repr=False)


def plan_chunks(study: Study, case_ids: np.ndarray, chunk_size: int) -> list[np.ndarray]:
    """Split the selected cases into chunks of one frequency-domain case each."""
    if chunk_size <= 0:
        raise ValueError("chunk_size must be positive")
    ids = np.sort(np.asarray(case_ids, dtype=np.int64))
    fc = ids // study.per_fcase
    chunks: list[np.ndarray] = []
    for f in np.unique(fc):
        mine = ids[fc == f]
        for i in range(0, mine.size, chunk_size):
            chunks.append(mine[i : i + chunk_size])
    return chunks


def _chunk_name(ids: np.ndarray) -> str:
    return f"c{int(ids[0]):06d}_{ids.size:04d}.parquet"


def _write_table(table: pa.Table, path: Path) -> None:
    tmp = path.with_name(path.name + ".tmp")
    pq.write_table(table, tmp)
    os.replace(tmp, path)


#: Study fields that only change the summaries, not the simulated cases: a resume may change
#: them (the outputs are rewritten from cases.parquet).
SUMMARY_FIELDS: frozenset[str] = frozenset(
    {"tn_rule", "n_grid", "models", "onset_drop_pct", "description"}
)
#: Fields added after studies were first run, left out of the manifest at these values (the
#: values every older folder was computed with), so those folders still resume.
_LATER_DEFAULTS: dict[str, Any] = {
    "tv_scheme": "parameters",
    "roi_gain_deg": None,
    "e_lowpass_hz": 1.0,
}


def _manifest(study: Study, opts: RunOptions) -> dict[str, Any]:
    fields = {k: v for k, v in study.to_dict().items() if k not in SUMMARY_FIELDS}
    for key, default in _LATER_DEFAULTS.items():
        if key in fields and fields[key] == default:
            del fields[key]
    # What the chunks depend on from the models: the signals reduced per case and the
    # weighted models (whose score is reduced in the chunk); thresholds only re-score.
    if study.signals != ("e", "de"):
        fields["signals"] = study.signals
    weighted = [dataclasses.asdict(m) for m in study.models if m.rule == "weighted"]
    if weighted:
        fields["weighted_models"] = json.loads(json.dumps(weighted))
    return {
        "version": MANIFEST_VERSION,
        "study": {k: list(v) if isinstance(v, tuple) else v for k, v in fields.items()},
        "seed": int(opts.seed),
        "subset": opts.subset,
        "chunk_size": int(opts.chunk_size),
    }


def _check_or_write_manifest(study: Study, opts: RunOptions) -> None:
    path = opts.out / "manifest.json"
    want = _manifest(study, opts)
    if path.exists():
        try:
            have = json.loads(path.read_text())
        except (OSError, ValueError) as exc:
            raise UserError(f"{path}: not a readable study manifest ({exc})") from exc
        for key in ("version", "study", "seed", "subset", "chunk_size"):
            if have.get(key) != want[key]:
                raise UserError(
                    f"{path}: {key} differs from this run ({have.get(key)!r} on disk, "
                    f"{want[key]!r} now); resume with the same options or use another --out"
                )
        return
    opts.out.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name("manifest.json.tmp")
    tmp.write_text(json.dumps(want, indent=2, sort_keys=True))
    os.replace(tmp, path)


def _fdomain_task(study: Study, fcase_ids: list[int]) -> list[dict[str, float]]:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    return [fdomain_case(study, i) for i in fcase_ids]


def _chunk_task(
    study: Study, seed: int, ids: np.ndarray, roi_start: float, roi_gain: bool = False
) -> dict[str, np.ndarray]:
    return run_chunk(study, seed, ids, roi_start, roi_gain=roi_gain)


#: glibc malloc settings for the embedded cluster's workers: allocations of up to 1 GiB
#: from the heap, which is trimmed only above 4 GiB free. Why: a chunk's temporaries are
#: arrays of 400 x 12,000 doubles (38 MB), above glibc's largest mmap threshold (32 MB), and
#: Dask's workers also set MALLOC_TRIM_THRESHOLD_=65536; so every temporary was mapped,
#: zeroed by the kernel and unmapped again. Measured on 3 chunks (docs/simulate_speed.md):
#: system time 0.32 s of a 1.9 s chunk before, 0.01 s of 1.5 s after; the same values.
WORKER_MALLOC_ENV: dict[str, str] = {
    "MALLOC_MMAP_THRESHOLD_": str(1 << 30),
    "MALLOC_TRIM_THRESHOLD_": str(4 << 30),
}


def _worker_environ() -> dict[str, Any]:
    """Dask's environment for new worker processes, with :data:`WORKER_MALLOC_ENV`."""
    import dask

    have = dask.config.get("distributed.nanny.pre-spawn-environ", default={}) or {}
    return {**have, **WORKER_MALLOC_ENV}


@contextmanager
def _client(opts: RunOptions) -> Iterator[Any]:
    import dask
    from dask.distributed import Client, LocalCluster

    if opts.scheduler:
        try:
            client = Client(opts.scheduler, timeout="10s")
        except (OSError, TimeoutError, ValueError, TypeError) as exc:
            raise UserError(
                f"--scheduler {opts.scheduler}: no Dask scheduler answered ({exc}); "
                "expected tcp://HOST:PORT of a running `dask scheduler`"
            ) from exc
        try:
            yield client
        finally:
            client.close()
        return
    n = opts.workers or os.cpu_count() or 1
    # One BLAS thread per worker process: the workers are the parallelism.
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    # ":0": any free port (None still tries 8787 and warns on stderr when it is taken)
    with dask.config.set({"distributed.nanny.pre-spawn-environ": _worker_environ()}):
        cluster = LocalCluster(
            n_workers=n, threads_per_worker=1, processes=True, dashboard_address=":0"
        )
    client = Client(cluster)
    try:
        yield client
    finally:
        client.close()
        cluster.close()


class _Progress:
    """Rich progress bar with ETA, or nothing."""

    def __init__(self, enabled: bool, total: int, done: int, label: str) -> None:
        self._bar: Any = None
        if enabled:
            from rich.progress import (
                BarColumn,
                MofNCompleteColumn,
                Progress,
                TextColumn,
                TimeElapsedColumn,
                TimeRemainingColumn,
            )

            self._bar = Progress(
                TextColumn("{task.description}"),
                BarColumn(),
                MofNCompleteColumn(),
                TimeElapsedColumn(),
                TextColumn("ETA"),
                TimeRemainingColumn(),
            )
            self._bar.start()
            self._task = self._bar.add_task(label, total=total, completed=done)

    def advance(self) -> None:
        if self._bar is not None:
            self._bar.advance(self._task)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.stop()


def _existing_fdomain(opts: RunOptions, fcase_ids: list[int]) -> pa.Table | None:
    path = opts.out / "fcases.parquet"
    if path.exists():
        table = pq.read_table(path)
        if sorted(int(x) for x in table.column("fcase_id").to_pylist()) == fcase_ids:
            return table
    return None


def _tdomain_stage(
    client: Any,
    study: Study,
    opts: RunOptions,
    chunks: list[np.ndarray],
    todo: list[np.ndarray],
    ftable: pa.Table,
    on_chunk: Callable[[Path], None] | None,
) -> None:
    if not todo:
        return

    chunk_dir = opts.out / "chunks"
    roi = dict(
        zip(
            (int(x) for x in ftable.column("fcase_id").to_pylist()),
            (float(x) for x in ftable.column("roi_start").to_pylist()),
            strict=True,
        )
    )
    gain: dict[int, bool] = {}
    if "roi_gain" in ftable.column_names:
        gain = dict(
            zip(
                (int(x) for x in ftable.column("fcase_id").to_pylist()),
                (bool(x) for x in ftable.column("roi_gain").to_pylist()),
                strict=True,
            )
        )
    # The study travels inline with each task (a few hundred bytes): scattered data would live
    # on the workers only and be lost with them.
    futures = {}
    for c in todo:
        f = int(c[0] // study.per_fcase)
        args = (study, opts.seed, c, roi[f]) + ((gain[f],) if gain else ())
        fut = client.submit(_chunk_task, *args, pure=False)
        futures[fut] = c
    done = len(chunks) - len(todo)
    bar = _Progress(opts.progress, len(chunks), done, "t-domain chunks")

    def write(fut: Any, value: Any) -> None:
        nonlocal done
        path = chunk_dir / _chunk_name(futures[fut])
        _write_table(_to_table(value), path)
        done += 1
        if on_chunk is not None:
            on_chunk(path)
        bar.advance()

    try:
        _collect(client, list(futures), write, opts.worker_timeout, lambda: (done, len(chunks)))
    finally:
        bar.close()


def _workers(client: Any) -> int:
    """Workers the scheduler knows now (one call to the scheduler)."""
    return len(client.nthreads())


def _collect(
    client: Any,
    futures: list[Any],
    on_done: Callable[[Any, Any], None],
    worker_timeout: float,
    progress: Callable[[], tuple[int, int]],
    clock: Callable[[], float] = time.monotonic,
) -> None:
    """Hand each finished future and its result to ``on_done``; stop when no worker is left.

    The scheduler itself re-runs the tasks of a worker that dies (on the others, or on one
    that joins later); this only watches that some worker exists. ``progress`` gives
    ``(chunks done, chunks in all)`` for the stop message.

    Raises
    ------
    NoWorkerLeft
        No worker for ``worker_timeout`` seconds; the pending tasks are cancelled.
    UserError
        The scheduler went away, or a task killed a worker every time it ran.
    """
    from dask.distributed import wait
    from distributed.scheduler import KilledWorker

    pending = set(futures)
    alone_since: float | None = None
    try:
        while pending:
            try:
                finished, pending = wait(pending, timeout=1.0, return_when="FIRST_COMPLETED")
            except TimeoutError:
                finished = set()
            for fut in finished:
                try:
                    value = fut.result(timeout=max(worker_timeout, 1.0))
                except TimeoutError:
                    # Why: a finished task's result lives on its worker. If that worker dies
                    # before the result is fetched, the task runs again, and the fetch
                    # would wait for it for ever when no worker is left.
                    pending.add(fut)
                    continue
                except KilledWorker as exc:
                    raise UserError(
                        f"a study task killed every Dask worker that ran it ({exc}); "
                        "resume with the same command"
                    ) from None
                on_done(fut, value)
            if not pending:
                break
            if _workers(client) > 0:
                alone_since = None
                continue
            now = clock()
            if alone_since is None:
                alone_since = now
            elif now - alone_since >= worker_timeout:
                client.cancel(list(pending))
                n, m = progress()
                raise NoWorkerLeft(
                    f"no Dask worker left; {n} of {m} chunks done, resume with the same command"
                )
    except (OSError, EOFError) as exc:
        n, m = progress()
        raise UserError(
            f"lost the Dask scheduler ({type(exc).__name__}: {exc}); {n} of {m} chunks done, "
            "resume with the same command"
        ) from None


def _fdomain_stage(
    client: Any, study: Study, fcase_ids: list[int], opts: RunOptions, n_chunks: int, done: int
) -> pa.Table:
    path = opts.out / "fcases.parquet"
    groups = [fcase_ids[i : i + 5] for i in range(0, len(fcase_ids), 5)]
    futures = client.map(_fdomain_task, [study] * len(groups), groups, pure=False)
    bar = _Progress(opts.progress, len(groups), 0, "f-domain cases")
    rows: list[dict[str, float]] = []

    def take(fut: Any, value: Any) -> None:
        rows.extend(value)
        bar.advance()

    try:
        _collect(client, futures, take, opts.worker_timeout, lambda: (done, n_chunks))
    finally:
        bar.close()
    rows.sort(key=lambda r: r["fcase_id"])
    cols = {k: [r[k] for r in rows] for k in rows[0]}
    arrays = {k: np.asarray(v, dtype=float) for k, v in cols.items()}
    arrays["fcase_id"] = arrays["fcase_id"].astype(np.int64)
    arrays["has_roi"] = arrays["has_roi"].astype(bool)
    if "roi_gain" in arrays:
        arrays["roi_gain"] = arrays["roi_gain"].astype(bool)
    table = pa.table({k: pa.array(v) for k, v in arrays.items()})
    _write_table(table, path)
    return table


def _to_table(cols: dict[str, np.ndarray]) -> pa.Table:
    return pa.table({k: pa.array(np.asarray(v)) for k, v in cols.items()})


def run_study(
    study: Study, opts: RunOptions, on_chunk: Callable[[Path], None] | None = None
) -> RunResult:
    """Run (or resume) a study and write every output into ``opts.out``.

    Parameters
    ----------
    study : Study
    opts : RunOptions
    on_chunk : callable, optional
        Called with the path of every chunk file written (tests).

    Returns
    -------
    RunResult
    """
    with hold_study(opts.out):
        return _run_locked(study, opts, on_chunk)


def _run_locked(
    study: Study, opts: RunOptions, on_chunk: Callable[[Path], None] | None
) -> RunResult:
    t0 = time.perf_counter()
    if opts.chunk_size > study.per_fcase:
        raise UserError(
            f"--chunk-size {opts.chunk_size}: at most {study.per_fcase} "
            "(one frequency-domain case) expected"
        )
    _check_or_write_manifest(study, opts)
    ids = select_cases(study, opts.subset)
    chunks = plan_chunks(study, ids, opts.chunk_size)
    chunk_dir = opts.out / "chunks"
    chunk_dir.mkdir(parents=True, exist_ok=True)
    todo = [c for c in chunks if not (chunk_dir / _chunk_name(c)).exists()]
    fcase_ids = sorted({int(i) for i in np.unique(ids // study.per_fcase)})
    ftable = _existing_fdomain(opts, fcase_ids)
    with ExitStack() as stack:
        client = stack.enter_context(_client(opts)) if todo or ftable is None else None
        if client is not None:
            if ftable is None:
                done = len(chunks) - len(todo)
                ftable = _fdomain_stage(client, study, fcase_ids, opts, len(chunks), done)
            _tdomain_stage(client, study, opts, chunks, todo, ftable, on_chunk)
        assert ftable is not None
        cases, wall = _join_and_report(study, opts, chunks, ftable, len(todo), t0, client)
    return RunResult(ids.size, len(chunks), len(todo), len(chunks) - len(todo), wall, cases)


def _join_and_report(
    study: Study,
    opts: RunOptions,
    chunks: list[np.ndarray],
    ftable: pa.Table,
    computed: int,
    t0: float,
    client: Any | None,
) -> tuple[pa.Table, float]:
    """cases.parquet from the chunk files, the runs.jsonl entry and every output; the
    study's cases and the wall time of the stages.

    With a client, a worker draws the Fig. 9 box plots while this process makes the tables:
    after the stages the workers are idle.
    """
    chunk_dir = opts.out / "chunks"
    # one dataset scan reads the chunk files on pyarrow's threads: half the time of one
    # read_table per file (300 files: 0.8 against 1.6 s)
    import pyarrow.dataset as pds

    paths = [str(chunk_dir / _chunk_name(c)) for c in chunks]
    cases = pds.dataset(paths, format="parquet").to_table().sort_by("case_id")
    _write_table(cases, opts.out / "cases.parquet")
    from app.simulate.outputs import write_outputs

    wall = time.perf_counter() - t0
    entry = {
        "finished": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "cases": int(sum(c.size for c in chunks)),
        "chunks_computed": computed,
        "wall_s": round(wall, 2),
        "scheduler": opts.scheduler,
        "workers": opts.workers,
        "load_avg": [round(x, 2) for x in os.getloadavg()],
    }
    with (opts.out / "runs.jsonl").open("a") as fh:
        fh.write(json.dumps(entry) + "\n")
    draw = None if client is None else functools.partial(_submit, client, opts.worker_timeout)
    write_outputs(study, opts, cases, ftable, wall_s=wall, chunks_computed=computed, draw=draw)
    return cases, wall


def _submit(
    client: Any, timeout: float, fn: Callable[..., bytes], *args: Any
) -> Callable[[], bytes]:
    """``fn(*args)`` started on a worker; the function that waits for its result."""
    fut = client.submit(fn, *args, pure=False)
    return lambda: cast(bytes, fut.result(timeout=timeout))
