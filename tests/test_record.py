"""Run records: one file per run, the layout of docs/reference/data.md, crash safety and recovery."""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from app.errors import RecordError
from app.record.hdf5 import RecordWriter, read_record, recover_partial
from app.record.layout import EVENT_DATASETS, REQUIRED_ATTRS, STRING_DATASETS, TICK_DATASETS
from tests.conftest import cli, run_args, start, wait_for_file, wait_group_gone

SHORT = [
    "--set",
    "experiment.measurement_s=6",
    "--set",
    "experiment.M_s=3",
    "--set",
    "experiment.steady_state_s=3",
]


def test_fast_run_writes_exactly_one_record_with_the_layout(tmp_path: Path) -> None:
    p = cli(
        *run_args(
            tmp_path,
            G="2.94",
            realization="3",
            fast=True,
            extra=[
                "--participant",
                "7",
                "--seed",
                "4",
                "--set",
                "experiment.pilot.detection=scheduled",
            ],
        )
    )
    files = list(tmp_path.iterdir())
    assert len(files) == 1 and files[0].suffix == ".h5"
    assert p.stdout.strip().splitlines()[-1] == str(files[0])
    rec = read_record(files[0])
    for k in REQUIRED_ATTRS:
        assert k in rec.attrs, k
    a = rec.attrs
    assert (a["display"], a["case"], a["G"], a["realization"]) == ("compensatory", "C12S2", 2.94, 3)
    assert (a["run_in_s"], a["M_s"], a["rate_hz"], a["participant"]) == (5.0, 35.0, 100, "7")
    assert a["complete"] is True and a["valid"] is True and a["training"] is False
    for name in (*TICK_DATASETS, *EVENT_DATASETS, *STRING_DATASETS):
        assert name in rec.data, name
    n = 5500  # 5 s run-in + 50 s at 100 Hz
    for name in TICK_DATASETS:
        assert rec[name].shape == (n,), name
    t = rec["t"]
    assert t[0] == -5.0 and t[500] == 0.0 and t[-1] == pytest.approx(49.99)
    np.testing.assert_allclose(np.diff(t), 0.01, atol=1e-12)
    np.testing.assert_array_equal(rec["e"], rec["ft"] - rec["y"])
    assert rec["timing/deadline_ns"].dtype == np.int64
    assert np.all(np.diff(rec["timing/deadline_ns"]) == 10_000_000)
    # the CE starts at rest and the gain moves from 15 to 2 around M = 35 s
    assert rec["y"][0] == 0.0
    assert rec["Kc"][0] == pytest.approx(15.0) and rec["Kc"][-1] == pytest.approx(2.0, abs=1e-6)
    # the scheduled simulated pilot presses once, at M_pilot = M + dM
    assert list(rec["events/button_press_t"]) == pytest.approx([38.0], abs=0.011)
    assert len(rec["events/button_release_t"]) == 1
    # the score is the RMSE of e over the measurement window
    m = t >= 0
    assert a["rmse_deg"] == pytest.approx(float(np.sqrt(np.mean(rec["e"][m] ** 2))), rel=1e-9)
    assert "experiment:" in a["config_yaml"] and "lab:" in a["config_yaml"]
    # the hypervisor's share of the run: a whole number of /proc/stat clock ticks, or unknown
    tick_ms = 1000.0 / os.sysconf("SC_CLK_TCK")
    steal = float(a["steal_ms"])
    assert np.isnan(steal) or (
        steal >= 0 and (steal / tick_ms) == pytest.approx(round(steal / tick_ms))
    )


def test_same_seed_same_record_different_seed_different(tmp_path: Path) -> None:
    outs = []
    for seed, sub in ((1, "a"), (1, "b"), (2, "c")):
        cli(
            *run_args(
                tmp_path / sub,
                display="pursuit",
                realization="2",
                fast=True,
                extra=["--seed", str(seed), *SHORT],
            )
        )
        outs.append(read_record(next((tmp_path / sub).iterdir()))["u"])
    np.testing.assert_array_equal(outs[0], outs[1])
    assert not np.array_equal(outs[0], outs[2])


def test_records_are_never_overwritten(tmp_path: Path) -> None:
    for _ in range(2):
        cli(*run_args(tmp_path, display="pursuit", realization="2", fast=True, extra=SHORT))
    assert len(list(tmp_path.glob("*.h5"))) == 2
    w = RecordWriter.__new__(RecordWriter)
    with pytest.raises(FileExistsError):
        RecordWriter.__init__(w, next(tmp_path.glob("*.h5")), {})


def _ticks_in(partial: Path) -> int:
    try:
        with h5py.File(partial, "r", swmr=True) as f:
            return int(f["t"].shape[0])
    except (OSError, KeyError):
        return 0


@pytest.mark.parametrize("kill_after_s", [1.5, 3.2])
def test_sigkill_mid_run_then_recover(tmp_path: Path, kill_after_s: float) -> None:
    proc = start(*run_args(tmp_path, G="100"))
    try:
        partial = wait_for_file(tmp_path, "*.h5.partial")
        time.sleep(kill_after_s)
        seen = _ticks_in(partial)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
        # the loop process notices its parent is gone and stops by itself
        assert wait_group_gone(proc.pid), "the loop process outlived the killed main process"
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.communicate()
    assert not list(tmp_path.glob("*.h5")), "no file with a final name after a crash"
    out = cli("recover", str(tmp_path)).stdout.strip().splitlines()[-1]
    rec = read_record(out)
    assert rec.attrs["complete"] is False and rec.attrs["recovered"] is True
    n = rec["t"].shape[0]
    # everything up to the last flush (at most a second before the kill) is there
    assert n >= seen - 100
    assert n >= (kill_after_s - 1.0) * 100
    np.testing.assert_allclose(np.diff(rec["t"]), 0.01, atol=1e-9)
    assert not list(tmp_path.glob("*.partial"))


def test_not_a_record(tmp_path: Path) -> None:
    junk = tmp_path / "junk.h5"
    junk.write_bytes(b"not hdf5 at all")
    with pytest.raises(RecordError, match="not an HDF5 file"):
        read_record(junk)
    other = tmp_path / "other.h5"
    with h5py.File(other, "w") as f:
        f["x"] = [1, 2]
    with pytest.raises(RecordError, match="not a trackexp run record"):
        read_record(other)
    with pytest.raises(RecordError, match="not a partial record"):
        recover_partial(other)
    p = cli("recover", str(other), check=False)
    assert p.returncode == 2 and "not a partial record" in p.stderr
    assert other.exists()
