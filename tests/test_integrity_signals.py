"""SIGHUP (the terminal closed) ends a run like SIGTERM: record kept, marked incomplete."""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path

from app.record.hdf5 import read_record
from tests.conftest import run_args, start, wait_for_file, wait_group_gone

LONG = ["--set", "experiment.measurement_s=30", "--set", "experiment.M_s=20"]


def test_sighup_to_the_process_group_ends_the_run_cleanly(tmp_path: Path) -> None:
    proc = start(*run_args(tmp_path, extra=LONG))
    try:
        wait_for_file(tmp_path, "*.h5.partial")
        time.sleep(1.5)
        # a closed terminal hangs up its whole process group, the loop process included
        os.killpg(proc.pid, signal.SIGHUP)
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 129, err
    rec = read_record(Path(out.decode().strip().splitlines()[-1]))
    assert rec.attrs["complete"] is False and rec.attrs["stop_reason"] == "SIGHUP"
    assert rec["t"].shape[0] >= 100
    # the loop process survived the hang-up and stopped when told: no loop failure
    assert "loop_failed" not in list(rec["faults/kind"])
    assert sorted(p.name for p in tmp_path.iterdir()) == [rec.path.name]
    assert wait_group_gone(proc.pid)
