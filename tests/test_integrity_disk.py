"""Full disks: a real small tmpfs filled by another writer; exit-2 messages, nothing left over."""

from __future__ import annotations

import os
import shutil
import subprocess
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from app.errors import UserError
from app.record.hdf5 import RecordWriter, read_record
from app.record.layout import TICK_DATASETS
from app.session import manifest as mf
from tests.conftest import cli, run_args

SHORT = ["--set", "experiment.measurement_s=4", "--set", "experiment.M_s=2"]
SHORT += ["--set", "experiment.steady_state_s=2"]


@pytest.fixture
def tiny(tmp_path: Path) -> Iterator[Path]:
    """A 4 MB tmpfs, unmounted afterwards."""
    if shutil.which("mount") is None or os.geteuid() != 0:
        pytest.skip("needs root and mount(8) to create a small tmpfs")
    mnt = tmp_path / "tiny"
    mnt.mkdir()
    m = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "size=4m", "tmpfs", str(mnt)], capture_output=True, text=True
    )
    if m.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {m.stderr.strip()}")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], check=False)


def _fill(folder: Path, name: str = "filler") -> Path:
    """Another program takes every free byte."""
    path = folder / name
    with open(path, "ab", buffering=0) as f:
        try:
            while True:
                f.write(b"\0" * 4096)
        except OSError:
            pass
    return path


def _attrs() -> dict[str, object]:
    return {
        "participant": "1", "display": "compensatory", "case": "C1", "G": 0.0,
        "realization": 1, "run_in_s": 0.5, "M_s": 35.0, "rate_hz": 100, "run_index": 0,
        "session": "", "training": False, "rmse_deg": float("nan"), "config_yaml": "",
        "software_version": "test", "start_time_utc": "2026-01-01T00:00:00+00:00",
    }  # fmt: skip


def _rows(start: int, n: int) -> np.ndarray:
    rows = np.zeros(n, dtype=[(k, v) for k, v in TICK_DATASETS.items()])
    rows["t"] = (start + np.arange(n)) / 100
    rows["timing/tick"] = start + np.arange(n)
    return rows


def test_two_writers_never_take_each_others_reserve(tiny: Path) -> None:
    a = RecordWriter(tiny / "a.h5", _attrs(), expected_ticks=2000)
    b = RecordWriter(tiny / "b.h5", _attrs(), expected_ticks=2000)
    a.append_ticks(_rows(0, 500))
    b.append_ticks(_rows(0, 500))
    _fill(tiny)
    a.append_ticks(_rows(500, 500))
    # a gave back its own reserve to go on; b's is untouched and b is not stopped
    assert a.reserve_used and not a.reserve.exists() and not a.disk_full
    assert b.reserve.exists() and not b.reserve_used
    a.append_ticks(_rows(1000, 1000))
    out = a.finish({"complete": True})
    assert read_record(out)["t"].shape == (2000,)
    np.testing.assert_array_equal(read_record(out)["t"], _rows(0, 2000)["t"])
    # the space a's partial held went back to the disk; the filler takes it too
    _fill(tiny, "filler2")
    b.append_ticks(_rows(500, 500))
    assert b.reserve_used and not b.disk_full
    # someone takes the space b's reserve gave back: b is told to stop, nothing is lost
    _fill(tiny, "filler3")
    b.append_ticks(_rows(1000, 10))
    assert b.disk_full and b.n_ticks == 1010
    (tiny / "filler3").unlink()
    out_b = b.finish({"complete": False, "stop_reason": "disk full"})
    assert read_record(out_b)["t"].shape == (1010,)
    assert sorted(p.name for p in tiny.iterdir()) == ["a.h5", "b.h5", "filler", "filler2"]


def test_recover_on_a_full_disk_is_exit_2_and_leaves_the_partial(tiny: Path) -> None:
    w = RecordWriter(tiny / "run.h5", _attrs(), expected_ticks=0)
    w.append_ticks(_rows(0, 3000))
    partial = w.abandon()
    before = partial.read_bytes()
    _fill(tiny)
    p = cli("recover", str(tiny), check=False)
    assert p.returncode == 2, p.stderr
    assert "disk full" in p.stderr and "Traceback" not in p.stderr
    assert partial.read_bytes() == before
    assert sorted(x.name for x in tiny.iterdir()) == ["filler", "run.h5.partial"]
    (tiny / "filler").unlink()
    cli("recover", str(tiny))
    assert read_record(tiny / "run.h5")["t"].shape == (3000,)


def test_analyze_on_a_full_disk_is_exit_2_and_writes_nothing(tiny: Path, tmp_path: Path) -> None:
    cli(*run_args(tmp_path / "recs", G="5.88", realization="4", fast=True, extra=SHORT))
    _fill(tiny)
    p = cli("analyze", str(tmp_path / "recs"), "--out", str(tiny / "report"), check=False)
    assert p.returncode == 2, p.stderr
    assert "disk full" in p.stderr and "Traceback" not in p.stderr
    left = sorted(x.name for x in (tiny / "report").iterdir()) if (tiny / "report").exists() else []
    assert left == []


def test_session_manifest_on_a_full_disk(tiny: Path) -> None:
    p = cli("session", "--participant", "5", "--out", str(tiny), "--fast", "--auto",
            "--screen", "none", "--max-runs", "1", *SHORT)  # fmt: skip
    assert p.returncode == 0, p.stderr
    folder = tiny / "P05"
    text = (folder / "session.json").read_text()
    _fill(tiny)
    m = mf.read_manifest(folder)
    m.note("one more line")
    with pytest.raises(UserError, match="disk full while updating the session manifest"):
        mf.write_manifest(folder, m)
    assert (folder / "session.json").read_text() == text  # the previous one is kept
    assert not [x for x in folder.iterdir() if x.name.endswith(".tmp") or ".writing" in x.name]
    p = cli("session", "--participant", "5", "--out", str(tiny), "--fast", "--auto",
            "--screen", "none", "--max-runs", "1", *SHORT, check=False)  # fmt: skip
    assert p.returncode == 2, p.stderr
    assert "Traceback" not in p.stderr and ("disk full" in p.stderr or "free space" in p.stderr)
    assert not [x for x in folder.iterdir() if x.name.endswith(".tmp") or ".writing" in x.name]
    assert not list(folder.glob("*.partial")) and not list(folder.glob("*.reserve"))


def test_manifest_follows_the_umask(tmp_path: Path) -> None:
    p = cli("session", "--participant", "5", "--out", str(tmp_path), "--fast", "--auto",
            "--screen", "none", "--max-runs", "1", *SHORT)  # fmt: skip
    assert p.returncode == 0, p.stderr
    folder = tmp_path / "P05"
    old = os.umask(0)
    os.umask(old)
    want = 0o666 & ~old
    record = next(folder.glob("*.h5"))
    assert (folder / "session.json").stat().st_mode & 0o777 == want
    assert record.stat().st_mode & 0o777 == want
