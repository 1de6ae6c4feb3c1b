"""The study on real Dask clusters: LocalCluster, an external scheduler/worker, kill and resume."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from app.simulate.runner import RunOptions, run_study
from app.simulate.study import Study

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
    assert (r.chunks_total, r.chunks_computed) == (3, 3)
    return out


def test_local_cluster_writes_every_output(local_run: Path) -> None:
    for name in ("cases.parquet", "fcases.parquet", "table5.csv", "best_n.csv", "report.md"):
        assert (local_run / name).is_file(), name
    assert (local_run / "fig9_boxplots.png").stat().st_size > 10_000
    cases = _read(local_run / "cases.parquet")
    assert cases["case_id"].tolist() == [0, 10, 20, 30, 40, 50]
    assert np.all(cases["sigma_e"] > 0.0) and np.all(np.isfinite(cases["de_all_max"]))
    header = (local_run / "table5.csv").read_text().splitlines()[0]
    assert header == "signal,G_ce,accuracy_pct,trigger_n"
    assert (local_run / "best_n.csv").read_text().splitlines()[0] == "signal,G_ce,n,accuracy_pct"
    report = (local_run / "report.md").read_text()
    assert "67.25" in report and "63.57" in report and "Decisions" in report


def test_external_scheduler_and_worker_give_identical_results(
    local_run: Path, tmp_path: Path
) -> None:
    port = _free_port()
    addr = f"tcp://127.0.0.1:{port}"
    env = dict(os.environ, OMP_NUM_THREADS="1")
    dask = [sys.executable, "-m", "distributed.cli.dask_scheduler"]
    procs = [
        subprocess.Popen(
            [*dask, "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"],
            cwd=ROOT,
            env=env,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
    ]
    try:
        from dask.distributed import Client

        deadline = time.monotonic() + 60
        while True:
            try:
                with socket.create_connection(("127.0.0.1", port), timeout=1):
                    break
            except OSError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.2)
        procs.append(
            subprocess.Popen(
                [
                    sys.executable,
                    "-m",
                    "distributed.cli.dask_worker",
                    addr,
                    "--nworkers",
                    "1",
                    "--nthreads",
                    "1",
                    "--no-dashboard",
                ],
                cwd=ROOT,
                env=env,
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
            )
        )
        with Client(addr, timeout="30s") as c:
            c.wait_for_workers(1, timeout=90)
        out = tmp_path / "ext"
        r = run_study(
            SEED,
            RunOptions(
                out=out, seed=4, subset=SUBSET, scheduler=addr, chunk_size=6, progress=False
            ),
        )
        assert (r.chunks_total, r.chunks_computed) == (1, 1)
    finally:
        for p in reversed(procs):
            p.terminate()
        for p in procs:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
    _assert_same(_read(local_run / "cases.parquet"), _read(out / "cases.parquet"))
    assert (local_run / "table5.csv").read_text() == (out / "table5.csv").read_text()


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
    # the first six cases are the local run's, computed in other chunks by other workers
    head = {k: v[:SUBSET] for k, v in resumed.items()}
    _assert_same(_read(local_run / "cases.parquet"), head)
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
