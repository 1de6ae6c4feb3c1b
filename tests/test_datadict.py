"""DATA.md is generated and current; every dataset carries units and a description; the
example lab file and ``trackexp config show`` give the defaults."""

from __future__ import annotations

from pathlib import Path

import h5py
import yaml

from app.config import ExperimentConfig, LabConfig, load_config
from app.config.loader import to_plain
from app.export.datadict import data_dictionary, missing_descriptions
from app.record.hdf5 import write_record
from app.record.layout import DATASET_INFO, EVENT_DATASETS, STRING_DATASETS, TICK_DATASETS
from tests.conftest import ROOT, cli
from tests.test_export import _attrs


def test_data_md_is_up_to_date() -> None:
    assert (ROOT / "DATA.md").read_text(encoding="utf-8") == data_dictionary(), (
        "DATA.md is out of date: run `trackexp datadict`"
    )
    assert cli("datadict", "--check").stdout.endswith("up to date\n")


def test_every_dataset_attribute_and_column_is_described() -> None:
    assert missing_descriptions() == []
    text = data_dictionary()
    for name in (*TICK_DATASETS, *EVENT_DATASETS, *STRING_DATASETS):
        assert f"| `{name}` |" in text
    for column in ("rmse_mean_deg", "session_order", "block", "window", "excluded_reason"):
        assert f"| `{column}` |" in text


def _check_units(path: Path) -> None:
    seen = []
    with h5py.File(path, "r") as f:

        def visit(name: str, obj: object) -> None:
            if isinstance(obj, h5py.Dataset):
                seen.append(name)
                assert obj.attrs["units"] == DATASET_INFO[name][0], name
                assert obj.attrs["description"] == DATASET_INFO[name][1] != "", name

        f.visititems(visit)
    assert set(seen) == {*TICK_DATASETS, *EVENT_DATASETS, *STRING_DATASETS}
    with h5py.File(path, "r") as f:
        assert f["e"].attrs["units"] == "deg" and f["timing/wake_ns"].attrs["units"] == "ns"


def test_streamed_and_written_records_carry_units(tmp_path: Path) -> None:
    cli(
        "run", "--display", "pursuit", "--G", "0", "--realization", "1", "--run-in", "5",
        "--screen", "none", "--fast", "--set", "experiment.measurement_s=2",
        "--set", "experiment.M_s=1", "--set", "experiment.steady_state_s=1",
        "--out", str(tmp_path / "run"),
    )  # fmt: skip
    _check_units(next((tmp_path / "run").glob("*.h5")))
    _check_units(write_record(tmp_path / "w.h5", _attrs(), {"t": [0.0], "e": [1.0]}))


def test_example_lab_file_is_the_defaults() -> None:
    path = ROOT / "examples" / "lab.yaml"
    assert load_config(LabConfig, path, {}) == LabConfig()

    # every key is in it: the file's key tree is the defaults' key tree
    def keys(d: object, prefix: str = "") -> set[str]:
        if not isinstance(d, dict):
            return set()
        return {f"{prefix}{k}" for k in d} | {
            x for k, v in d.items() for x in keys(v, f"{prefix}{k}.")
        }

    assert keys(yaml.safe_load(path.read_text())) == keys(to_plain(LabConfig()))


def test_config_show_prints_the_resolved_configuration() -> None:
    p = cli("config", "show", "--lab", "examples/lab.yaml", "--set", "lab.loop.rate_hz=500",
            "--set", "experiment.M_s=30")  # fmt: skip
    shown = yaml.safe_load(p.stdout)
    assert shown["lab"]["loop"]["rate_hz"] == 500 and shown["experiment"]["M_s"] == 30
    shown["lab"]["loop"]["rate_hz"] = 100
    assert shown["lab"] == to_plain(LabConfig())
    assert load_config(ExperimentConfig, None, {"M_s": 30.0}) == load_config(
        ExperimentConfig, None, shown["experiment"]
    )
    lab_only = yaml.safe_load(cli("config", "show", "--section", "lab").stdout)
    assert lab_only == to_plain(LabConfig())
    bad = cli("config", "show", "--lab", "nope.yaml", check=False)
    assert bad.returncode == 2 and "nope.yaml: no such file" in bad.stderr


def test_normal_output_has_no_banner(tmp_path: Path) -> None:
    import os
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k != "PYGAME_HIDE_SUPPORT_PROMPT"}
    p = subprocess.run(
        [sys.executable, "-m", "app", "run", "--display", "pursuit", "--G", "0",
         "--realization", "1", "--run-in", "5", "--screen", "offscreen", "--fast",
         "--set", "experiment.measurement_s=2", "--set", "experiment.M_s=1",
         "--set", "experiment.steady_state_s=1", "--out", str(tmp_path)],
        capture_output=True, text=True, env=env, cwd=ROOT, timeout=120, check=True,
    )  # fmt: skip
    assert "pygame" not in p.stdout + p.stderr and "setuptools" not in p.stdout + p.stderr
