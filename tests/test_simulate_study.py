"""``trackexp simulate --study FILE.yaml``: study files, model scoring, DYN21 ROI, onset.

Known answers: the onset finder on hand-made accuracy curves; a one-signal model's Table 5
equals ``app.simulate.reduce.table5`` bit for bit; the rules ``earlier``/``later``/
``either``/``weighted`` and the DYN21 scoring on hand-made cases; a study file equal to the
seed's study gives the built-in ``Study`` itself, and a few of its cases run through the CLI
give the built-in's ``table5.csv`` and case values exactly.
"""

from __future__ import annotations

import csv
import dataclasses
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from app.analysis.models import DetectionModel
from app.errors import ConfigError, UserError
from app.simulate.onset import find_onset, onset_rows
from app.simulate.reduce import table5
from app.simulate.runner import RunOptions, _manifest
from app.simulate.scoring import (
    model_categories,
    model_table5,
    rate_for_transition_time,
    transition_time_s,
)
from app.simulate.study import SEED_MODELS, STUDIES, Study
from app.simulate.studyfile import load_study, shipped_studies

ROOT = Path(__file__).resolve().parents[1]
SEED = STUDIES["patel2024"]

# ---------------------------------------------------------------- onset


def test_onset_is_the_first_time_5_points_below_the_running_plateau() -> None:
    o = find_onset([1, 2, 3, 4, 5, 6], [98.0, 99.0, 97.0, 93.0, 80.0, 99.0])
    # plateau 99 (the best of 1..4 s); 93 is 6 points below it
    assert (o.transition_s, o.accuracy_pct, o.plateau_pct) == (4.0, 93.0, 99.0)


def test_onset_order_nan_and_exact_drop() -> None:
    # given in any order; a transition time without accuracy is skipped
    o = find_onset([3, 1, 2, 4], [90.0, 95.0, math.nan, 91.0])
    assert (o.transition_s, o.plateau_pct) == (3.0, 95.0)  # exactly 5 points: an onset
    none = find_onset([1, 2, 3], [95.0, 90.01, 99.0])
    assert not none.found and none.plateau_pct == 99.0
    assert not find_onset([], []).found
    # a rise after the onset does not move it; a later fall is measured from the new plateau
    assert find_onset([1, 2, 3], [80.0, 100.0, 94.0]).transition_s == 3.0
    assert find_onset([1, 2], [90.0, 80.0], drop=10.0).transition_s == 2.0


def test_onset_rows_per_part_model_and_measure() -> None:
    rows = [
        {"part": "a", "model": "e", "T_tr_s": t, "accuracy_fixed_pct": a, "accuracy_pct": b}
        for t, a, b in ((1.0, 100.0, 100.0), (2.0, 94.0, 99.0), (3.0, 90.0, 94.0))
    ]
    on = onset_rows(rows, 5.0)
    got = {r["measure"]: r["onset_T_tr_s"] for r in on}
    assert got == {"accuracy_fixed_pct": 2.0, "accuracy_pct": 3.0}


# ---------------------------------------------------------------- scoring


def _cols(rng: np.random.Generator, n: int, signals: tuple[str, ...]) -> dict[str, np.ndarray]:
    g = np.array([0.5, 2.94, 100.0])
    fc = rng.integers(0, 9, n)
    cols: dict[str, np.ndarray] = {
        "fcase_id": fc,
        "G_ce": g[fc % 3],
        "dM": np.array([0.0, 3.0, 6.0])[fc // 3],
        "has_roi": (fc // 3 > 0) | (rng.random(n) < 0.2),
    }
    for s in signals:
        cols[f"{s}_pre_max"] = rng.uniform(1.0, 9.0, n)
        cols[f"{s}_roi_max"] = np.where(cols["has_roi"], rng.uniform(1.0, 9.0, n), 0.0)
        cols[f"{s}_all_max"] = np.maximum(cols[f"{s}_pre_max"], rng.uniform(1.0, 9.0, n))
    return cols


@pytest.mark.parametrize("rule", ["mixed", "exclude", "dyn1", "fn"])
def test_one_signal_model_table5_is_the_seeds_table5_exactly(rule: str) -> None:
    cols = _cols(np.random.default_rng(3), 2000, ("e", "de"))
    grid = np.asarray(SEED.n_grid)
    g = (0.5, 2.94, 100.0)
    want = table5(cols, grid, rule, g)
    for model, sig in zip(SEED_MODELS, ("e", "de"), strict=True):
        got = model_table5(cols, model, grid, rule, g)
        ref = [r for r in want if r["signal"] == sig]
        for a, b in zip(got, ref, strict=True):
            assert a["accuracy_pct"] == b["accuracy_pct"]
            assert a["trigger_n"] == b["trigger_n"]
            assert a["n_fcases"] == b["n_fcases"]


def _one(pre: float, roi: float, allm: float) -> dict[str, np.ndarray]:
    return {
        "pre_max": np.array([pre]),
        "roi_max": np.array([roi]),
        "all_max": np.array([allm]),
    }


def _case(kind: str, **signals: tuple[float, float, float]) -> dict[str, np.ndarray]:
    cols: dict[str, np.ndarray] = {
        "fcase_id": np.array([0]),
        "G_ce": np.array([2.94]),
        "dM": np.array([3.0]),
        "has_roi": np.array([kind != "none"]),
        "roi_gain": np.array([kind == "gain"]),
    }
    for s, v in signals.items():
        for k, x in _one(*v).items():
            cols[f"{s}_{k}"] = x
    return cols


def _cat(cols: dict[str, np.ndarray], model: DetectionModel, rule: str = "dyn1") -> str:
    codes = {0: "TP", 1: "TN", 2: "FP", 3: "FN", 4: "FN/P", -1: "excluded"}
    return codes[int(model_categories(cols, model, np.array([3.0]), rule)[0, 0])]


E_DE = {"e": (4.0, 0.0, 4.0), "de": (1.0, 5.0, 5.0)}  # e crosses before the ROI, de inside


@pytest.mark.parametrize(
    ("rule", "loss", "gain", "none"),
    [
        ("earlier", "FP", "FP", "FP"),  # the earliest crossing is e's, before the ROI
        ("later", "TP", "FP", "FP"),  # the last first crossing is de's, inside the ROI
        ("either", "TP", "FP", "FP"),  # de alone is right on a loss ROI
    ],
)
def test_rules_on_hand_made_cases(rule: str, loss: str, gain: str, none: str) -> None:
    m = DetectionModel("m", ("e", "de"), (3.0, 3.0), rule)
    assert _cat(_case("loss", **E_DE), m) == loss
    assert _cat(_case("gain", **E_DE), m) == gain
    assert _cat(_case("none", **E_DE), m) == none


def test_either_with_two_different_wrong_answers_is_fn_p() -> None:
    m = DetectionModel("m", ("e", "de"), (3.0, 3.0), "either")
    cols = _case("loss", e=(4.0, 0.0, 4.0), de=(1.0, 2.0, 2.0))  # e FP, de FN
    assert _cat(cols, m) == "FN/P"


def test_dyn21_scoring_no_trigger_up_to_the_roi_end_is_tp() -> None:
    m = SEED_MODELS[0]  # e at 3.3; the sweep value 3.0 is used here
    assert _cat(_case("gain", e=(2.0, 2.5, 2.5)), m) == "TP"
    assert _cat(_case("gain", e=(3.5, 2.5, 3.5)), m) == "FP"  # before the ROI
    assert _cat(_case("gain", e=(2.0, 3.5, 3.5)), m) == "FP"  # inside the ROI
    assert _cat(_case("gain", e=(2.0, 2.5, 9.0)), m) == "TP"  # after M_pilot: not scored
    # the same maxima on a ROI of reduced stability
    assert _cat(_case("loss", e=(2.0, 3.5, 3.5)), m) == "TP"
    assert _cat(_case("loss", e=(2.0, 2.5, 9.0)), m) == "FN"


def test_weighted_model_uses_its_score_at_the_scaled_threshold() -> None:
    m = DetectionModel("w", ("e", "de"), (3.0, 6.0), "weighted", (0.5, 0.5))
    cols = _case("loss", e=(1.0, 1.0, 1.0), de=(1.0, 1.0, 1.0), w_w=(0.9, 1.2, 1.2))
    # first_n 3.0 is scale 1: the score crosses 1 inside the ROI
    assert _cat(cols, m) == "TP"
    codes = model_categories(cols, m, np.array([3.0, 3.9]), "dyn1")[0]
    assert codes.tolist() == [0, 3]  # at 1.3 x the thresholds it never crosses: FN


def test_transition_time_is_the_seeds_5_to_95_percent() -> None:
    # Section II.A.3: G 0.5, 2.94, 5.88, 50, 100 give T_tr of about 10, 2, 1, 0.1, 0.05 s
    got = [transition_time_s(g) for g in (0.5, 2.94, 5.88, 50.0, 100.0)]
    assert got == pytest.approx([11.78, 2.003, 1.0015, 0.1178, 0.0589], rel=1e-3)
    assert rate_for_transition_time(1.0) == pytest.approx(2.0 * math.log(19.0))


# ---------------------------------------------------------------- study files


def test_a_file_equal_to_the_seeds_study_is_the_builtin_study(tmp_path: Path) -> None:
    f = tmp_path / "seed.yaml"
    f.write_text(
        "name: patel2024\nG: [0.5, 2.94, 5.88, 50.0, 100.0]\nroi_gain_deg: null\nmodels: [e, de]\n"
    )
    (_part, study), *_ = load_study(str(f)).parts
    assert study == SEED


def test_the_seeds_manifest_has_no_new_key() -> None:
    m = _manifest(SEED, RunOptions(out=Path("x")))
    old = {f.name for f in dataclasses.fields(Study)} - {
        "tn_rule",
        "n_grid",
        "tv_scheme",
        "models",
        "roi_gain_deg",
        "e_lowpass_hz",
        "onset_drop_pct",
        "description",
    }
    assert set(m["study"]) == old


def test_shipped_studies_load_by_name_and_by_path() -> None:
    assert set(shipped_studies()) >= {"dyn21", "rates"}
    rates = load_study("rates")
    assert [p for p, _ in rates.parts] == ["dyn12", "dyn21"] and rates.has_parts
    for _part, s in rates.parts:
        assert [round(transition_time_s(g), 9) for g in s.G_ce] == [float(t) for t in range(1, 11)]
        assert {m.name for m in s.models} == {"e", "de", "e_de", "e_lp"}
    d12, d21 = (s for _, s in rates.parts)
    assert (d12.dyn1, d12.dyn2, d12.var1, d12.var2) == (SEED.dyn1, SEED.dyn2, SEED.var1, SEED.var2)
    assert (d21.dyn1, d21.dyn2, d21.var1, d21.var2) == (SEED.dyn2, SEED.dyn1, SEED.var2, SEED.var1)
    by_path = load_study(str(ROOT / "app/simulate/studies/dyn21.yaml"))
    assert by_path.parts == load_study("dyn21").parts
    (_, dyn21), *_ = by_path.parts
    assert dyn21.roi_gain_deg == 10.0 and dyn21.G_ce == SEED.G_ce
    with pytest.raises(UserError, match="unknown study; expected one of dyn21, patel2024"):
        load_study("nosuch")


def test_a_shipped_file_name_works_from_any_folder_unless_a_file_of_that_name_is_there(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    rates = load_study("rates.yaml")
    assert rates.parts == load_study("rates").parts
    assert rates.source == str(shipped_studies()["rates"])
    (tmp_path / "rates.yaml").write_text(
        (ROOT / "app/simulate/studies/dyn21.yaml").read_text(), encoding="utf-8"
    )
    local = load_study("rates.yaml")
    assert local.source == "rates.yaml" and local.parts == load_study("dyn21").parts
    with pytest.raises(ConfigError, match=r"nosuch\.yaml: no such file"):
        load_study("nosuch.yaml")


def test_a_part_error_names_the_part(tmp_path: Path) -> None:
    f = tmp_path / "p.yaml"
    f.write_text("G: [1.0]\nparts:\n  a: {dM: [500.0]}\n")
    with pytest.raises(ConfigError, match=r"p\.yaml: parts\.a\.dM: M_ce \+ dM must lie"):
        load_study(str(f))


BAD_FILES = {
    "malformed": ("G: [1.0\n", "line 2, column 1: malformed YAML"),
    "unknown": ("G: [1.0]\nrealisations: 3\n", "realisations: unknown key"),
    "range": ("G: [1.0]\nrealizations: 11\n", "realizations: expected an integer <= 10, got 11"),
    "signal": (
        "G: [1.0]\ndetection_models: {uu: {signals: {u: 3.3}}}\nmodels: [uu]\n",
        "models: uu: signal u is not simulated",
    ),
}


def test_bad_study_files_give_one_line_and_exit_2(tmp_path: Path) -> None:
    env = {**os.environ, "PYTHONPATH": str(ROOT), "MPLBACKEND": "Agg"}
    cases = {k: (tmp_path / f"{k}.yaml", v[1]) for k, v in BAD_FILES.items()}
    for k, (path, _) in cases.items():
        path.write_text(BAD_FILES[k][0])
    cases["missing"] = (tmp_path / "missing.yaml", "no such file")
    out = tmp_path / "out"
    procs = {
        k: subprocess.Popen(
            [sys.executable, "-m", "app", "simulate", "--study", str(p), "--out", str(out)],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=env,
        )
        for k, (p, _) in cases.items()
    }
    for k, proc in procs.items():
        stdout, stderr = proc.communicate(timeout=600)
        path, want = cases[k]
        lines = stderr.strip().splitlines()
        assert proc.returncode == 2, (k, stderr)
        assert len(lines) == 1 and stdout == "", (k, stderr)
        assert lines[0].startswith(f"trackexp simulate: error: {path}: "), (k, lines[0])
        assert want in lines[0], (k, lines[0])
    assert not out.exists()


# ---------------------------------------------------------------- end to end


def _start(study: str, out: Path, subset: int) -> subprocess.Popen[str]:
    env = {**os.environ, "PYTHONPATH": str(ROOT), "MPLBACKEND": "Agg"}
    return subprocess.Popen(
        [
            sys.executable, "-m", "app", "simulate", "--study", study, "--out", str(out),
            "--subset", str(subset), "--workers", "1", "--no-progress",
        ],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
    )  # fmt: skip


def _csv(path: Path) -> list[dict[str, str]]:
    with path.open() as fh:
        return list(csv.DictReader(fh))


@pytest.mark.timeout(1800)  # two small studies side by side, each with its own LocalCluster
def test_a_seed_equal_study_file_reproduces_the_builtin_exactly(tmp_path: Path) -> None:
    # roi_gain_deg stays at its file default (10): the seed's direction loses stability, so
    # no f-case gets a ROI of increased stability and every number must stay the built-in's
    f = tmp_path / "seedlike.yaml"
    f.write_text("G: [0.5, 2.94, 5.88, 50.0, 100.0]\nmodels: [e, de, e_de]\n")
    a, b = tmp_path / "builtin", tmp_path / "file"
    pa, pb = _start("patel2024", a, 5), _start(str(f), b, 5)
    for proc in (pa, pb):
        _, stderr = proc.communicate(timeout=1700)
        assert proc.returncode == 0, stderr
    assert (a / "table5.csv").read_text() == (b / "table5.csv").read_text()
    ca, cb = pq.read_table(a / "cases.parquet"), pq.read_table(b / "cases.parquet")
    assert set(cb.column_names) - set(ca.column_names) == {"roi_gain"}
    for name in ca.column_names:
        x, y = ca.column(name).to_numpy(), cb.column(name).to_numpy()
        assert np.array_equal(x, y, equal_nan=x.dtype.kind == "f"), name  # roi_start: nan
    assert not any(cb.column("roi_gain").to_pylist())
    # the per-model Table 5 of e and de is the seed's table5.csv (same rounding in the csv)
    t5 = {(r["signal"], r["G_ce"]): r for r in _csv(a / "table5.csv")}
    models = _csv(b / "table5_models.csv")
    for r in models:
        if r["model"] in ("e", "de"):
            ref = t5[(r["model"], r["G_ce"])]
            assert (r["accuracy_pct"], r["trigger_n"]) == (ref["accuracy_pct"], ref["trigger_n"])
    assert {r["model"] for r in models} == {"e", "de", "e_de"}
    # the built-in run writes its onset files too, for the seed's five transition times
    on = _csv(a / "onset.csv")
    assert {(r["model"], r["measure"]) for r in on} == {
        (m, k) for m in ("e", "de") for k in ("accuracy_fixed_pct", "accuracy_pct")
    }
    assert (a / "accuracy_vs_transition.png").stat().st_size > 10_000
