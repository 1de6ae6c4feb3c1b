"""The study on real Dask clusters: LocalCluster, external scheduler/workers, lost workers,
kill and resume, the lock on the output folder, bad flags."""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from app.simulate.lock import STUDY_LOCK_NAME, hold_study
from app.simulate.runner import RunOptions, run_study
from app.simulate.study import Study, select_cases

ROOT = Path(__file__).resolve().parents[1]
SEED = Study()
SUBSET = 6


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _read(path: Path) -> dict[str, np.ndarray]:
    t = pq.read_table(path)
    return {c: t.column(c).to_numpy() for c in t.column_names}


def _assert_same(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> None:
    assert a.keys() == b.keys()
    for k in a:
        assert np.array_equal(a[k], b[k], equal_nan=a[k].dtype.kind == "f"), k


@pytest.fixture(scope="module")
def local_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("local")
    r = run_study(
        SEED, RunOptions(out=out, seed=4, subset=SUBSET, workers=2, chunk_size=2, progress=False)
    )
    # the stratified subset: two cases of G_CE 0.5, one of each other, all in other f-cases
    assert (r.chunks_total, r.chunks_computed) == (6, 6)
    return out


def test_local_cluster_writes_every_output(local_run: Path) -> None:
    for name in ("cases.parquet", "fcases.parquet", "table5.csv", "best_n.csv", "report.md"):
        assert (local_run / name).is_file(), name
    assert (local_run / "fig9_boxplots.png").stat().st_size > 10_000
    cases = _read(local_run / "cases.parquet")
    assert cases["case_id"].tolist() == select_cases(SEED, SUBSET).tolist()
    assert sorted(cases["G_ce"].tolist()) == [0.5, 0.5, 2.94, 5.88, 50.0, 100.0]
    assert np.all(cases["sigma_e"] > 0.0) and np.all(np.isfinite(cases["de_all_max"]))
    header = (local_run / "table5.csv").read_text().splitlines()[0]
    assert header == "signal,G_ce,accuracy_pct,trigger_n"
    assert (local_run / "best_n.csv").read_text().splitlines()[0] == "signal,G_ce,n,accuracy_pct"
    report = (local_run / "report.md").read_text()
    assert "67.25" in report and "63.57" in report and "Decisions" in report


def test_the_box_plots_a_worker_drew_are_those_drawn_here(local_run: Path) -> None:
    from app.simulate.outputs import fig9_data, fig9_png
    from app.simulate.reduce import Sweep

    cases = _read(local_run / "cases.parquet")
    here = fig9_png(SEED.G_ce, fig9_data(SEED, Sweep(cases, np.asarray(SEED.n_grid))))
    assert here[:8] == b"\x89PNG\r\n\x1a\n"
    assert (local_run / "fig9_boxplots.png").read_bytes() == here


ENV = dict(os.environ, OMP_NUM_THREADS="1", PYTHONPATH=str(ROOT))


def _wait_port(port: int, proc: subprocess.Popen[bytes]) -> None:
    deadline = time.monotonic() + 90
    while True:
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=1):
                return
        except OSError:
            assert proc.poll() is None, "the scheduler exited"
            assert time.monotonic() < deadline, "the scheduler did not listen in time"
            time.sleep(0.2)


def _scheduler(port: int) -> subprocess.Popen[bytes]:
    p = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "distributed.cli.dask_scheduler",
            "--host",
            "127.0.0.1",
            "--port",
            str(port),
            "--no-dashboard",
        ],
        cwd=ROOT,
        env=ENV,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    _wait_port(port, p)
    return p


def _worker(addr: str) -> subprocess.Popen[bytes]:
    # No nanny: the worker is this very process, so kill -9 loses it for good.
    return subprocess.Popen(
        [
            sys.executable,
            "-m",
            "distributed.cli.dask_worker",
            addr,
            "--no-nanny",
            "--nthreads",
            "1",
            "--no-dashboard",
        ],
        cwd=ROOT,
        env=ENV,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )


def _wait_workers(addr: str, n: int) -> None:
    from dask.distributed import Client

    with Client(addr, timeout="60s") as c:
        c.wait_for_workers(n, timeout=120)


def _stop(procs: list[subprocess.Popen[bytes]]) -> None:
    for p in reversed(procs):
        if p.poll() is None:
            p.terminate()
    for p in procs:
        try:
            p.wait(timeout=20)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def test_external_scheduler_and_worker_give_identical_results(
    local_run: Path, tmp_path: Path
) -> None:
    port = _free_port()
    addr = f"tcp://127.0.0.1:{port}"
    procs = [_scheduler(port)]
    try:
        procs.append(_worker(addr))
        _wait_workers(addr, 1)
        out = tmp_path / "ext"
        r = run_study(
            SEED,
            RunOptions(
                out=out, seed=4, subset=SUBSET, scheduler=addr, chunk_size=6, progress=False
            ),
        )
        assert (r.chunks_total, r.chunks_computed) == (6, 6)
    finally:
        _stop(procs)
    _assert_same(_read(local_run / "cases.parquet"), _read(out / "cases.parquet"))
    assert (local_run / "table5.csv").read_text() == (out / "table5.csv").read_text()


def _wait_chunks(p: subprocess.Popen[str], chunks: Path, n: int) -> int:
    deadline = time.monotonic() + 300
    while True:
        have = len(list(chunks.glob("*.parquet"))) if chunks.is_dir() else 0
        if have >= n:
            return have
        assert p.poll() is None, p.communicate()
        assert time.monotonic() < deadline, "no chunk written in time"
        time.sleep(0.05)


STOP = re.compile(
    r"^trackexp simulate: error: no Dask worker left; (\d+) of (\d+) chunks done, "
    r"resume with the same command\n$"
)


def test_a_lost_worker_is_replaced_and_no_worker_left_stops_in_one_line(
    local_run: Path, tmp_path: Path
) -> None:
    port = _free_port()
    addr = f"tcp://127.0.0.1:{port}"
    procs = [_scheduler(port)]
    try:
        a, b = _worker(addr), _worker(addr)
        procs += [a, b]
        _wait_workers(addr, 2)
        # 1. kill -9 one of two workers mid-study: its tasks run again on the other
        out = tmp_path / "lost1"
        common = ["--scheduler", addr, "--seed", "4", "--chunk-size", "1", "--no-progress"]
        p = _cli("--out", str(out), "--subset", str(SUBSET), *common)
        _wait_chunks(p, out / "chunks", 1)
        a.kill()
        a.wait()
        stdout, stderr = p.communicate(timeout=600)
        assert p.returncode == 0, stderr
        assert "Traceback" not in stderr
        _assert_same(_read(local_run / "cases.parquet"), _read(out / "cases.parquet"))
        assert (local_run / "table5.csv").read_text() == (out / "table5.csv").read_text()
        # 2. kill -9 the last worker mid-study: one line, exit 1, the chunks written kept
        out2 = tmp_path / "lost2"
        args = ["--out", str(out2), "--subset", "15", "--worker-timeout", "3", *common]
        p = _cli(*args)
        _wait_chunks(p, out2 / "chunks", 1)
        b.kill()
        b.wait()
        _, stderr = p.communicate(timeout=300)
        m = STOP.match(stderr)
        assert p.returncode == 1 and m is not None, stderr
        done, total = int(m.group(1)), int(m.group(2))
        kept = {f.name: f.stat().st_mtime_ns for f in (out2 / "chunks").glob("*.parquet")}
        assert total == 15 and 1 <= done < 15 and len(kept) == done
        assert not (out2 / "cases.parquet").exists()
        assert not (out2 / STUDY_LOCK_NAME).exists()
        # 3. a replacement joins: the same command finishes the study
        procs.append(_worker(addr))
        _wait_workers(addr, 1)
        p = _cli(*[x if x != "3" else "60" for x in args])
        stdout, stderr = p.communicate(timeout=600)
        assert p.returncode == 0, stderr
        assert f"{done} already on disk" in stdout
        for f in (out2 / "chunks").glob("*.parquet"):
            if f.name in kept:
                assert f.stat().st_mtime_ns == kept[f.name]
        resumed = _read(out2 / "cases.parquet")
        assert resumed["case_id"].tolist() == select_cases(SEED, 15).tolist()
        first = _read(out / "cases.parquet")
        common_ids = np.isin(resumed["case_id"], first["case_id"])
        assert common_ids.sum() == SUBSET  # the six cases of the first study, the same values
        for k in first:
            assert np.array_equal(resumed[k][common_ids], first[k], equal_nan=True), k
    finally:
        _stop(procs)


def _cli(*args: str, **kw: object) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "app", "simulate", *args],
        cwd=ROOT,
        text=True,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        start_new_session=True,
        **kw,  # type: ignore[call-overload]
    )


def _semaphores() -> set[str]:
    """Named POSIX semaphores of Python's multiprocessing (``/dev/shm/sem.mp-*``)."""
    return {f.name for f in Path("/dev/shm").glob("sem.mp-*")}


def test_killed_run_resumes_without_recomputing_written_chunks(
    local_run: Path, tmp_path: Path
) -> None:
    out = tmp_path / "resume"
    args = [
        "--out",
        str(out),
        "--subset",
        "24",
        "--seed",
        "4",
        "--chunk-size",
        "1",
        "--workers",
        "1",
        "--no-progress",
    ]
    sems = _semaphores()
    p = _cli(*args)
    chunks = out / "chunks"
    deadline = time.monotonic() + 240
    try:
        while not (chunks.is_dir() and len(list(chunks.glob("*.parquet"))) >= 2):
            assert p.poll() is None, p.communicate()
            assert time.monotonic() < deadline, "no chunk written in time"
            time.sleep(0.05)
    finally:
        os.killpg(p.pid, signal.SIGKILL)
        p.communicate()
        # kill -9 of the whole group kills multiprocessing's resource tracker too, so the
        # named semaphores of Dask's worker processes stay behind: this test's own mess
        for name in _semaphores() - sems:
            (Path("/dev/shm") / name).unlink(missing_ok=True)
    before = {f.name: (f.stat().st_ino, f.stat().st_mtime_ns) for f in chunks.glob("*.parquet")}
    assert 2 <= len(before) < 24
    assert not (out / "cases.parquet").exists()
    p = _cli(*args)
    stdout, stderr = p.communicate(timeout=600)
    assert p.returncode == 0, stderr
    assert f"{len(before)} already on disk" in stdout
    for f in chunks.glob("*.parquet"):
        if f.name in before:
            assert (f.stat().st_ino, f.stat().st_mtime_ns) == before[f.name]
    resumed = _read(out / "cases.parquet")
    assert resumed["case_id"].size == 24
    # the local run's six cases are among them, computed in other chunks by other workers
    mine = np.isin(resumed["case_id"], select_cases(SEED, SUBSET))
    _assert_same(_read(local_run / "cases.parquet"), {k: v[mine] for k, v in resumed.items()})
    # a resume with another seed is refused, nothing is overwritten
    stamp = (out / "cases.parquet").stat().st_mtime_ns
    p = _cli(
        "--out", str(out), "--subset", "24", "--seed", "5", "--chunk-size", "1", "--no-progress"
    )
    _, err = p.communicate(timeout=120)
    assert p.returncode == 2 and "seed" in err and err.count("\n") == 1
    assert (out / "cases.parquet").stat().st_mtime_ns == stamp


def test_unreachable_scheduler_is_one_clear_error(tmp_path: Path) -> None:
    p = _cli(
        "--out",
        str(tmp_path / "x"),
        "--subset",
        "2",
        "--no-progress",
        "--scheduler",
        f"tcp://127.0.0.1:{_free_port()}",
    )
    _, err = p.communicate(timeout=120)
    assert p.returncode == 2
    assert "--scheduler" in err and err.count("\n") == 1


@pytest.mark.parametrize("flag", [["--chunk-size", "401"], ["--workers", "0"], ["--study", "nope"]])
def test_bad_flags_exit_2(tmp_path: Path, flag: list[str]) -> None:
    p = _cli("--out", str(tmp_path / "y"), *flag)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 2 and err.count("\n") == 1, err


def test_a_second_study_on_the_same_out_is_refused_naming_the_holder(tmp_path: Path) -> None:
    out = tmp_path / "busy"
    with hold_study(out):
        p = _cli("--out", str(out), "--subset", "2", "--no-progress", "--workers", "1")
        _, err = p.communicate(timeout=120)
    assert p.returncode == 2 and err.count("\n") == 1, err
    assert "already running" in err and f"pid {os.getpid()}" in err
    assert sorted(f.name for f in out.iterdir()) == []  # nothing written; the lock is gone


@pytest.mark.parametrize(
    ("flags", "expect"),
    [
        (["--seed", "-1"], "--seed must be an integer in 0..2**63-1, got -1"),
        (["--scheduler", "garbage"], "--scheduler 'garbage': expected tcp://HOST:PORT"),
        (["--scheduler", "tcp://127.0.0.1:99999"], "expected tcp://HOST:PORT"),
        (["--worker-timeout", "0"], "--worker-timeout must be a positive number"),
        (["--tv-scheme", "matrices", "--delay", "exact"], "needs delay 'pade2'"),
        (["--readings", "--delay", "exact"], "the matrices reading needs the Pade pilot"),
    ],
)
def test_bad_values_are_one_line_and_exit_2(tmp_path: Path, flags: list[str], expect: str) -> None:
    out = tmp_path / "z"
    p = _cli("--out", str(out), "--subset", "2", "--no-progress", *flags)
    _, err = p.communicate(timeout=120)
    assert p.returncode == 2 and err.count("\n") == 1, err
    assert expect in err and "Traceback" not in err
    assert not out.exists()


def test_out_under_a_file_or_empty_is_refused(tmp_path: Path) -> None:
    f = tmp_path / "FILE"
    f.write_bytes(b"keep me")
    p = _cli("--out", str(f / "sub"), "--subset", "2", "--no-progress")
    _, err = p.communicate(timeout=120)
    assert p.returncode == 2 and err.count("\n") == 1, err
    assert f"{f} is a file, expected a folder" in err
    assert f.read_bytes() == b"keep me"
    p = _cli("--out", "", "--subset", "2", "--no-progress")
    _, err = p.communicate(timeout=120)
    assert p.returncode == 2 and "--out ''" in err and err.count("\n") == 1, err


def test_readings_prints_table5_for_every_reading_beside_the_seeds(tmp_path: Path) -> None:
    out = tmp_path / "readings"
    args = ["--out", str(out), "--subset", "5", "--seed", "4", "--workers", "1"]
    p = _cli(*args, "--readings", "--no-progress")
    stdout, stderr = p.communicate(timeout=1200)
    assert p.returncode == 0, stderr
    rows = [ln for ln in stdout.splitlines() if ln.startswith("| `")]
    readings = {tuple(c.replace("`", "").strip() for c in ln.split("|")[1:3]) for ln in rows}
    rules = ("exclude", "dyn1", "fn", "mixed")
    assert readings == {
        (r + (" (default)" if (r, s) == ("mixed", "parameters") else ""), s)
        for r in rules
        for s in ("parameters", "matrices")
    }
    assert "| seed | | 67.25 | 96.99 | 98.16 | 98.25 | 93.88 | 72.14 |" in stdout
    assert "Best reading: tn-rule" in stdout and "93.88 % < best single n = 3.5" in stdout
    assert (out / "readings.md").read_text().strip() in stdout
    # each scheme is a study of its own: the matrices pilot gives other margins
    fp = _read(out / "parameters" / "fcases.parquet")
    fm = _read(out / "matrices" / "fcases.parquet")
    assert np.array_equal(fp["fcase_id"], fm["fcase_id"]) and fp["fcase_id"].size == 5
    assert not np.allclose(fp["phi_m_min"], fm["phi_m_min"])
    np.testing.assert_allclose(fp["phi_m_dyn1"], fm["phi_m_dyn1"], rtol=1e-9)  # same DYN1
    # the same again: nothing recomputed, the same table
    chunks = sorted((out / "matrices" / "chunks").glob("*.parquet"))
    stamps = [f.stat().st_mtime_ns for f in chunks]
    p = _cli(*args, "--readings", "--no-progress")
    again, stderr = p.communicate(timeout=600)
    assert p.returncode == 0, stderr
    assert again == stdout
    assert len(chunks) == 5 and [f.stat().st_mtime_ns for f in chunks] == stamps


def test_a_result_lost_with_the_last_worker_stops_and_does_not_hang() -> None:
    """Two tasks finished; while the first result is written, the last worker dies with the
    second result on it (what the lost-worker test does when chunks come fast): the
    collector must stop with NoWorkerLeft, not wait for that result for ever."""
    from dask.distributed import Client, wait

    from app.simulate.runner import NoWorkerLeft, _collect

    port = _free_port()
    addr = f"tcp://127.0.0.1:{port}"
    procs = [_scheduler(port)]
    try:
        w = _worker(addr)
        procs.append(w)
        _wait_workers(addr, 1)
        with Client(addr, timeout="60s") as client:
            futs = [client.submit(sum, [k, 1], pure=False) for k in range(2)]
            wait(futs, timeout=120)
            assert [f.status for f in futs] == ["finished", "finished"]
            got: list[object] = []

            def on_done(fut: object, value: object) -> None:
                got.append(value)
                if len(got) == 1:  # the first result is in; the worker dies with the other
                    w.kill()
                    w.wait()
                    deadline = time.monotonic() + 60
                    while client.nthreads() and time.monotonic() < deadline:
                        time.sleep(0.1)
                    assert not client.nthreads(), "the scheduler did not notice the dead worker"

            t0 = time.monotonic()
            with pytest.raises(NoWorkerLeft, match="no Dask worker left; 1 of 2 chunks done"):
                _collect(client, futs, on_done, 2.0, lambda: (len(got), 2))
            assert len(got) == 1 and got[0] in (1, 2)
            assert time.monotonic() - t0 < 120  # bounded (the test's own timeout is 300 s)
    finally:
        _stop(procs)


def test_client_warnings_stay_off_the_terminal_once_distributed_is_imported() -> None:
    # distributed's import sets the level of its own loggers from its configuration, so a
    # level set before it (the command sets its loggers before any cluster starts) would be
    # undone and "Couldn't gather ... rescheduling" would reach the terminal; a new
    # interpreter, so that distributed is imported after the command's setting
    code = (
        "import logging\n"
        "from app.cli.simulate import quiet_dask_loggers\n"
        "quiet_dask_loggers()\n"
        "import distributed\n"
        "log = logging.getLogger('distributed.client')\n"
        "log.warning('a warning that must not show')\n"
        "log.error('an error that must show')\n"
    )
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    r = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120
    )
    assert r.returncode == 0, r.stderr
    assert "a warning that must not show" not in r.stderr
    assert "an error that must show" in r.stderr
