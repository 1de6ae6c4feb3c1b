"""The steady-state window is one setting: the analysis takes it from each record."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest

from app.analysis.definitions import Definitions
from app.analysis.runs import record_steady_state_s
from app.cli.main import main
from app.record.hdf5 import read_record
from app.record.layout import DEFAULT_STEADY_STATE_S, Col
from tests.conftest import cli, run_args


def _rows(path: Path) -> list[dict[str, str]]:
    with path.open(newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f))


@pytest.fixture(scope="module")
def record_20s(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("runs")
    cli(*run_args(out, fast=True, extra=["--seed", "3", "--set", "experiment.steady_state_s=20"]))
    (path,) = out.glob("*.h5")
    return path


def _sigma(path: Path, start: float, end: float) -> tuple[float, float]:
    rec = read_record(path)
    t, e = np.asarray(rec[Col.T]), np.asarray(rec[Col.E])
    w = (t >= start) & (t < end)
    return float(np.std(e[w])), float(np.sqrt(np.mean(e[w] ** 2)))


def test_record_stores_steady_state_s(record_20s: Path) -> None:
    a = read_record(record_20s).attrs
    assert a["steady_state_s"] == 20.0
    assert record_steady_state_s(a) == 20.0


def test_analysis_takes_the_window_from_the_record(record_20s: Path, tmp_path: Path) -> None:
    out = tmp_path / "r"
    assert main(["analyze", str(record_20s), "--out", str(out), "--no-plots"]) == 0
    (row,) = _rows(out / "runs.csv")
    want_sigma, want_rmse = _sigma(record_20s, 0.0, 20.0)
    assert float(row["sigma_e"]) == pytest.approx(want_sigma, rel=1e-9)
    assert float(row["rmse_ss_deg"]) == pytest.approx(want_rmse, rel=1e-9)
    # the recorder's rmse_ss_deg and the analysis' are over the same window
    assert float(row["rmse_ss_deg"]) == pytest.approx(
        read_record(record_20s).attrs["rmse_ss_deg"], rel=1e-9
    )
    assert want_sigma != pytest.approx(_sigma(record_20s, 0.0, 30.0)[0], rel=1e-6)
    report = (out / "report.md").read_text()
    assert "the steady-state window each record was made with" in report
    assert "(0 <= t < 20 s)" in report


def test_definitions_override_the_records_window(record_20s: Path, tmp_path: Path) -> None:
    defs = tmp_path / "defs.yaml"
    defs.write_text("steady_start_s: 5.0\nsteady_end_s: 15.0\n")
    out = tmp_path / "r"
    argv = ["analyze", str(record_20s), "--out", str(out), "--definitions", str(defs)]
    assert main([*argv, "--no-plots"]) == 0
    (row,) = _rows(out / "runs.csv")
    assert float(row["sigma_e"]) == pytest.approx(_sigma(record_20s, 5.0, 15.0)[0], rel=1e-9)
    report = (out / "report.md").read_text()
    assert "the steady-state window the definitions set (5 <= t < 15 s" in report
    assert "steady_end_s | 15.0" in report


def test_an_override_of_one_bound_keeps_the_other() -> None:
    assert Definitions().steady_window(20.0) == (0.0, 20.0)
    assert Definitions(steady_end_s=10.0).steady_window(20.0) == (0.0, 10.0)
    assert Definitions(steady_start_s=2.0).steady_window(20.0) == (2.0, 20.0)


def test_older_records_fall_back_to_config_yaml_then_30_s() -> None:
    yaml_text = "experiment:\n  measurement_s: 50.0\n  steady_state_s: 12.5\nlab: {}\n"
    assert record_steady_state_s({"config_yaml": yaml_text}) == 12.5
    assert record_steady_state_s({"config_yaml": ""}) == DEFAULT_STEADY_STATE_S == 30.0
    assert record_steady_state_s({"config_yaml": "experiment: [\n"}) == 30.0
    assert record_steady_state_s({}) == 30.0
