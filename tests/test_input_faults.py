"""Input faults during a real run: detected, logged in the record with their time, run invalid.

The run reads the CAN stick over ``udp_multicast`` from this test process, which plays the
stick: valid frames, then error values, then silence, then valid frames again.
"""

from __future__ import annotations

import random
import time
from pathlib import Path

import can
import numpy as np
import pytest

from app.record.hdf5 import read_record
from hardware.profiles import load_profile
from tests.conftest import run_args, start, wait_for_file
from tests.test_simstick import _multicast_unavailable


def _group() -> str:
    """A multicast group of this test's own: a run elsewhere on the machine (another
    checkout's tests) never hears this test's stick, nor this run theirs."""
    return f"239.74.{random.randint(164, 254)}.{random.randint(1, 254)}"


def _send(bus: can.BusABC, frame, n: int = 1, period: float = 0.01) -> None:
    for _ in range(n):
        bus.send(
            can.Message(
                arbitration_id=frame.arbitration_id,
                is_extended_id=frame.is_extended,
                data=frame.data,
            )
        )
        time.sleep(period)


def test_faults_are_logged_and_make_the_run_invalid(tmp_path: Path) -> None:
    reason = _multicast_unavailable()
    if reason:
        print(f"skipped: {reason}")
        pytest.skip(reason)
    profile = load_profile("lab")
    group = _group()
    proc = start(
        *run_args(
            tmp_path,
            extra=[
                "--stick",
                "can",
                "--can-profile",
                "lab",
                "--can-interface",
                "udp_multicast",
                "--can-channel",
                group,
                "--set",
                "experiment.measurement_s=3",
                "--set",
                "experiment.M_s=1",
                "--set",
                "experiment.steady_state_s=1",
                "--set",
                "lab.stick.stale_periods=5",
            ],
        )
    )
    tx = can.Bus(interface="udp_multicast", channel=group, hop_limit=0)  # kept on this machine
    try:
        wait_for_file(tmp_path, "*.h5.partial")
        good, bad = profile.encode_stick(2.0), profile.encode_stick(0.0, valid=False)
        _send(tx, good, 100)
        _send(tx, profile.encode_button(True), 1)
        _send(tx, good, 10)  # held 0.1 s: longer than the button's debounce time
        _send(tx, profile.encode_button(False), 1)
        _send(tx, bad, 10)
        _send(tx, good, 1)
        time.sleep(0.3)  # silent for 30 periods: stale
        _send(tx, good, 590)
        out, err = proc.communicate(timeout=60)
    finally:
        tx.shutdown()
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    rec = read_record(out.decode().strip().splitlines()[-1])
    kinds = list(rec["faults/kind"])
    assert "error_value" in kinds and "stale" in kinds, kinds
    assert rec.attrs["valid"] is False and rec.attrs["complete"] is True
    # the first fault is the reason: an input fault, or on a loaded machine a loop stall
    assert rec.attrs["invalid_reason"].startswith(("input fault at t=", "loop stall at t="))
    t_fault = rec["faults/t"][kinds.index("error_value")]
    assert rec["t"][0] <= t_fault <= rec["t"][-1]
    # the faulty stretch is in the per-tick input record too, held at neutral
    invalid = rec["input/valid"] == 0
    assert invalid.any() and np.all(rec["u"][invalid & (rec["input/seq"] > 0)] == 0.0)
    assert np.isclose(rec["u"], 2.0, atol=0.01).sum() > 100
    assert len(rec["events/button_press_t"]) == 1 and len(rec["events/button_release_t"]) == 1
    assert np.isfinite(rec["events/button_press_device_ts"]).all()


def test_implausible_input_makes_the_run_invalid(tmp_path: Path) -> None:
    """A stick at 300 deg and a button bouncing at 50 Hz: faults, not a valid run."""
    reason = _multicast_unavailable()
    if reason:
        pytest.skip(reason)
    profile = load_profile("lab")
    group = _group()
    proc = start(
        *run_args(
            tmp_path,
            extra=[
                "--stick", "can", "--can-profile", "lab",
                "--can-interface", "udp_multicast", "--can-channel", group,
                "--set", "experiment.measurement_s=3", "--set", "experiment.M_s=1",
                "--set", "experiment.steady_state_s=1",
            ],
        )
    )  # fmt: skip
    tx = can.Bus(interface="udp_multicast", channel=group, hop_limit=0)  # kept on this machine
    try:
        wait_for_file(tmp_path, "*.h5.partial")
        good = profile.encode_stick(2.0)
        # the device's own frame: the profile's encoder would clip it to the range
        wild = profile._encode(
            profile.stick.message, None, profile.stick.encode_values(300.0, True)
        )
        _send(tx, good, 100)
        _send(tx, wild, 30)
        for i in range(150):  # 1.5 s of a change every 10 ms
            _send(tx, profile.encode_button(i % 2 == 0), 1)
        _send(tx, profile.encode_button(False), 1)
        _send(tx, good, 500)
        out, err = proc.communicate(timeout=60)
    finally:
        tx.shutdown()
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    rec = read_record(out.decode().strip().splitlines()[-1])
    kinds = list(rec["faults/kind"])
    assert "out_of_range" in kinds and "button_bounce" in kinds, kinds
    assert rec.attrs["valid"] is False
    assert "Traceback" not in err.decode()
    wild_ticks = np.isclose(rec["input/angle_deg"], 300.0)
    assert wild_ticks.sum() > 10  # the device's value kept ...
    held = wild_ticks & (rec["input/valid"] == 1)  # (silent meanwhile: stale, neutral)
    assert held.any() and np.all(rec["u"][held] == 15.0)  # ... u clipped to the range
    # a bouncing button is no participant's press: far fewer than its 75 closings
    assert len(rec["events/button_press_t"]) < 10


def test_simulated_stick_travels_the_can_path(tmp_path: Path) -> None:
    """``--stick sim`` in real time: frames on a virtual bus, decoded like the hardware's."""
    p = start(
        *run_args(
            tmp_path,
            G="100",
            extra=[
                "--set",
                "experiment.measurement_s=3",
                "--set",
                "experiment.M_s=1",
                "--set",
                "experiment.steady_state_s=1",
                # what is tested is the CAN path, not the machine: a loaded machine may
                # starve the stick's processes for longer than the lab's 0.5 s
                "--set",
                "lab.stall_limits.max_input_age_s=10",
                "--set",
                "lab.stall_limits.max_gap_s=10",
                "--set",
                "lab.stall_limits.max_missed_ticks=100000",
                "--set",
                "lab.stick.stale_periods=1000",
            ],
        )
    )
    out, err = p.communicate(timeout=60)
    assert p.returncode == 0, err
    rec = read_record(out.decode().strip().splitlines()[-1])
    assert rec.attrs["valid"] is True
    u = rec["u"][rec["input/seq"] > 0]
    res = load_profile("j1939-bjm1").stick_resolution_deg  # 0.1 % of 15 deg
    assert res == pytest.approx(0.015)
    np.testing.assert_allclose(u / res, np.round(u / res), atol=1e-6)  # on the wire's grid
    assert np.ptp(u) > 1.0  # and the pilot really moved the stick
    seq = rec["input/seq"]
    assert np.all(np.diff(seq) >= 0) and seq[-1] >= 0.8 * len(seq)  # ~one frame per tick
    age = rec["input/age_s"][seq > 0]
    assert 0.0 <= np.median(age) <= 0.02  # newest frame, never older than two periods
