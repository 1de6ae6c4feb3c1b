"""A live record is never touched by anyone else: record locks, session locks, name reservation.

Real processes throughout: a recording ``trackexp run``, concurrent sessions and runs, and
processes killed inside ``finish()`` by the crash-test hook.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from app.record.hdf5 import TEST_KILL_ENV, RecordWriter, read_record, recover_partial
from app.record.layout import TICK_DATASETS
from app.record.lock import RecordBusy, RecordLock, locked_by, reserve_record
from app.record.superblock import status_flags
from app.session.lock import SESSION_LOCK_NAME, SessionBusy, hold_session
from tests.conftest import ROOT, cli, run_args, start, wait_for_file

SHORT = ["--set", "experiment.measurement_s=4", "--set", "experiment.M_s=2"]
SHORT += ["--set", "experiment.steady_state_s=2"]
TICKS = 900  # 5 s run-in + 4 s at 100 Hz


def _env(**extra: str) -> dict[str, str]:
    return {**os.environ, **extra}


def test_recover_leaves_a_recording_run_alone(tmp_path: Path) -> None:
    """The issue's repro: recover DIR while a real-time run records into DIR."""
    live = tmp_path / "live"
    proc = start(*run_args(live, extra=SHORT))
    try:
        partial = wait_for_file(live, "*.h5.partial")
        time.sleep(1.0)
        assert locked_by(partial) == proc.pid
        p = cli("recover", str(live), check=False)
        assert p.returncode == 0, p.stderr
        assert f"recording in progress by pid {proc.pid}" in p.stderr
        assert partial.exists() and not list(live.glob("*.h5"))
        strict = cli("recover", "--strict", str(live), check=False)
        assert strict.returncode == 2 and "--strict" in strict.stderr
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    rec = read_record(Path(out.decode().strip().splitlines()[-1]))
    assert rec.attrs["complete"] is True and rec["t"].shape[0] == TICKS
    assert sorted(p.name for p in live.iterdir()) == [rec.path.name]  # no lock, no reserve left


def test_session_resume_leaves_a_recording_partial_alone(tmp_path: Path) -> None:
    final = tmp_path / "run.h5"
    lock = reserve_record(tmp_path, "run")
    try:
        w = RecordWriter(final, _attrs(), expected_ticks=100)
        w.append_ticks(_rows(50))
        w.flush()
        with pytest.raises(RecordBusy, match=f"recording in progress by pid {os.getpid()}"):
            recover_partial(w.partial)
        assert w.partial.exists() and w.reserve.exists()
        out = w.finish({"complete": True})
    finally:
        lock.release()
    assert read_record(out)["t"].shape == (50,)
    assert locked_by(final) is None and not (tmp_path / "run.h5.lock").exists()


def test_lock_is_released_by_the_kernel_when_the_writer_dies(tmp_path: Path) -> None:
    code = (
        "import sys, time; from pathlib import Path; from app.record.lock import reserve_record;"
        f"l = reserve_record(Path({str(tmp_path)!r}), 'run'); print('held', flush=True);"
        "time.sleep(60)"
    )
    proc = subprocess.Popen([sys.executable, "-c", code], cwd=ROOT, stdout=subprocess.PIPE)
    try:
        assert proc.stdout is not None and proc.stdout.readline().strip() == b"held"
        assert locked_by(tmp_path / "run.h5") == proc.pid
        with pytest.raises(RecordBusy):
            RecordLock.acquire(tmp_path / "run.h5.partial")
        # a second reservation of the same stem gets the next name
        with reserve_record(tmp_path, "run") as second:
            assert second.final.name == "run_2.h5"
        proc.kill()
        proc.wait()
    finally:
        if proc.poll() is None:
            proc.kill()
    assert locked_by(tmp_path / "run.h5") is None  # the lock file stayed, the lock did not
    with reserve_record(tmp_path, "run") as again:
        assert again.final.name == "run.h5"


def test_two_fast_runs_into_one_folder_get_distinct_names(tmp_path: Path) -> None:
    out = tmp_path / "same"
    for _pair in range(3):
        procs = [start(*run_args(out, fast=True, extra=SHORT)) for _ in range(2)]
        results = [p.communicate(timeout=120) for p in procs]
        for p, (_o, err) in zip(procs, results, strict=True):
            assert p.returncode == 0, err.decode()
    records = sorted(out.glob("*.h5"))
    assert len(records) == 6 and len({r.name for r in records}) == 6
    for r in records:
        rec = read_record(r)
        assert rec.attrs["complete"] is True and rec["t"].shape[0] == TICKS
    assert sorted(p.name for p in out.iterdir()) == [r.name for r in records]


def _session_args(out: Path, runs: int = 3) -> list[str]:
    return [
        "session", "--participant", "5", "--out", str(out), "--fast", "--auto",
        "--screen", "none", "--max-runs", str(runs), *SHORT,
    ]  # fmt: skip


def test_second_session_in_a_folder_refuses_naming_the_holder(tmp_path: Path) -> None:
    folder = tmp_path / "P05"
    with hold_session(folder):
        p = cli(*_session_args(tmp_path), check=False)
        assert p.returncode == 2, p.stderr
        assert f"pid {os.getpid()}" in p.stderr and "already running" in p.stderr
        assert "Traceback" not in p.stderr
        with pytest.raises(SessionBusy):
            with hold_session(folder):
                pass
        assert (folder / SESSION_LOCK_NAME).exists()
    assert not (folder / "session.json").exists()  # the refused one wrote nothing
    assert not (folder / SESSION_LOCK_NAME).exists()  # removed when the holder ends


def test_two_concurrent_sessions_never_corrupt_each_other(tmp_path: Path) -> None:
    """The issue's repro: two sessions started at once on one participant folder."""
    procs = [start(*_session_args(tmp_path)) for _ in range(2)]
    results = [p.communicate(timeout=240) for p in procs]
    codes = sorted(p.returncode for p in procs)
    errs = [e.decode() for _o, e in results]
    assert codes in ([0, 0], [0, 2]), errs
    if codes == [0, 2]:
        refused = errs[[p.returncode for p in procs].index(2)]
        assert "a session is already running" in refused and "pid " in refused
    folder = tmp_path / "P05"
    manifest = json.loads((folder / "session.json").read_text())
    files = [a["file"] for r in manifest["runs"] for a in r["attempts"]]
    statuses = [a["status"] for r in manifest["runs"] for a in r["attempts"]]
    on_disk = sorted(p.name for p in folder.glob("*.h5"))
    assert sorted(files) == on_disk and len(files) == 3 * codes.count(0)
    assert set(statuses) == {"complete"}
    for name in on_disk:
        rec = read_record(folder / name)
        assert rec.attrs["complete"] is True and rec["t"].shape[0] > 0
    assert not list(folder.glob("*.partial")) and not list(folder.glob("*.reserve"))


def _attrs() -> dict[str, object]:
    return {
        "participant": "1", "display": "compensatory", "case": "C1", "G": 0.0,
        "realization": 1, "run_in_s": 0.5, "M_s": 35.0, "rate_hz": 100, "run_index": 0,
        "session": "", "training": False, "rmse_deg": float("nan"), "config_yaml": "",
        "software_version": "test", "start_time_utc": "2026-01-01T00:00:00+00:00",
    }  # fmt: skip


def _rows(n: int) -> np.ndarray:
    rows = np.zeros(n, dtype=[(k, v) for k, v in TICK_DATASETS.items()])
    rows["t"] = np.arange(n) / 100 - 0.5
    rows["timing/tick"] = np.arange(n)
    return rows


@pytest.mark.parametrize("point", ["finish-copy", "finish-published"])
def test_kill_inside_finish_leaves_a_recoverable_record(tmp_path: Path, point: str) -> None:
    out = tmp_path / "out"
    args = [sys.executable, "-m", "app", *run_args(out, fast=True, extra=SHORT)]
    p = subprocess.run(args, cwd=ROOT, capture_output=True, env=_env(**{TEST_KILL_ENV: point}))
    assert p.returncode == -9, p.stderr
    partial = next(out.glob("*.h5.partial"))
    assert status_flags(partial) == 0  # never reopened for writing
    r = cli("recover", str(out))
    final = next(out.glob("*.h5"))
    rec = read_record(final)
    assert rec["t"].shape[0] == TICKS
    if point == "finish-copy":  # the final copy was unfinished: recovered from the partial
        assert rec.attrs["complete"] is False and rec.attrs["recovered"] is True
        assert "unfinished final copy" in r.stdout
    else:  # the final record was published: the partial was its copy
        assert rec.attrs["complete"] is True and "recovered" not in rec.attrs
    assert sorted(x.name for x in out.iterdir()) == [final.name]


def test_partial_killed_while_open_for_write_is_recovered(tmp_path: Path) -> None:
    """The old finishing protocol's window: a partial reopened r+ and killed (h5clear case)."""
    final = tmp_path / "run.h5"
    w = RecordWriter(final, _attrs(), expected_ticks=0)
    w.append_ticks(_rows(300))
    w.abandon()
    code = (
        "import h5py, os, sys; f = h5py.File(sys.argv[1], 'r+'); f.attrs['complete'] = True;"
        "f.flush(); os._exit(9)"
    )
    subprocess.run([sys.executable, "-c", code, str(w.partial)], check=False)
    assert status_flags(w.partial) != 0
    with pytest.raises(OSError, match="already open for write"):
        h5py.File(w.partial, "r")
    out = recover_partial(w.partial)
    rec = read_record(out)
    assert rec["t"].shape == (300,) and rec.attrs["complete"] is False
    np.testing.assert_array_equal(rec["t"], _rows(300)["t"])
    assert sorted(x.name for x in tmp_path.iterdir()) == ["run.h5"]


def test_analyze_names_a_partial_that_is_still_recording(tmp_path: Path) -> None:
    cli(*run_args(tmp_path, G="5.88", realization="4", fast=True, extra=SHORT))
    lock = reserve_record(tmp_path, "live")
    try:
        w = RecordWriter(lock.final, _attrs(), expected_ticks=100)
        w.append_ticks(_rows(20))
        w.flush()
        p = cli("analyze", str(tmp_path), "--out", str(tmp_path / "rep"), "--no-plots")
        note = f"{w.partial}: recording in progress by pid {os.getpid()} (not read)"
        assert note in p.stderr
        report = (tmp_path / "rep" / "report.md").read_text()
        assert f"`{w.partial}` (recording in progress by pid {os.getpid()})" in report
        assert w.partial.exists() and w.reserve.exists()
        w.finish({"complete": True})
    finally:
        lock.release()


def test_resume_says_an_unlisted_partial_is_still_recording(tmp_path: Path) -> None:
    """A partial no attempt names, whose writer is alive: in progress, not "not recoverable"."""
    from app.session.manifest import Manifest
    from app.session.opening import reconcile

    final = tmp_path / "stray.h5"
    lock = reserve_record(tmp_path, "stray")
    try:
        w = RecordWriter(final, _attrs(), expected_ticks=100)
        w.append_ticks(_rows(20))
        w.flush()
        m = Manifest("s1", 1, "exp", "exp", {}, "", "", [], 1, ["compensatory"], "test", "", "")
        (line,) = reconcile(tmp_path, m)
        assert line == (
            f"{w.partial.name}: partial record not in the manifest, recording in progress "
            f"by pid {os.getpid()}; left as it is"
        )
        assert "not recoverable" not in line and w.partial.exists()
        w.finish({"complete": True})
    finally:
        lock.release()
