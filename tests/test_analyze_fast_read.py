"""The analysis' fast paths give what the plain ones give.

- ``read_record(path, datasets, attrs)`` (the required attributes and a few more, datasets
  through h5py's low-level API) against the full ``read_record(path)`` on real HDF5 records
  written in a temporary folder;
- the analysis in forked processes (`jobs=2`) against the serial one (`jobs=1`): the same
  CSV tables byte for byte, the same skipped files in the same order;
- `ordered_map`: the order of the items, and an exception raised at the item where the
  serial loop raises it;
- the running u->y lag estimate against the former one-array-per-lag computation.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest

from app.analysis.definitions import Definitions
from app.analysis.detection import derivative
from app.analysis.models import lag_estimate, resolve_models
from app.analysis.parallel import ordered_map
from app.analysis.report import AnalysisOutput, analyze
from app.analysis.runs import (
    ANALYSIS_ATTRS,
    ANALYSIS_DATASETS,
    analyse_records,
    load_records,
    mark_blocks,
    mark_exclusions,
    read_and_analyse,
)
from app.errors import RecordError
from app.record.hdf5 import read_record, write_record
from app.record.layout import REQUIRED_ATTRS

RATE = 100.0


def _attrs(participant: str, case: str, G: float, k: int, run_in: float) -> dict[str, object]:
    return {
        "participant": participant,
        "display": "compensatory" if case.startswith("C") else "pursuit",
        "case": case,
        "G": G,
        "realization": k % 5 + 1,
        "run_in_s": run_in,
        "M_s": 35.0,
        "rate_hz": RATE,
        "run_index": k,
        "session": f"S-{participant}",
        "session_order": k,
        "attempt": 1,
        "training": False,
        "complete": True,
        "valid": k % 7 != 3,  # some invalid runs: excluded, counted
        "invalid_reason": "" if k % 7 != 3 else "stale: stick",
        "rmse_deg": 1.0 + 0.01 * k,
        "steady_state_s": 30.0,
        "config_yaml": "experiment:\n  M_s: 35.0\n  steady_state_s: 30.0\nlab:\n  name: x\n",
        "software_version": "test",
        "start_time_utc": f"2024-01-01T00:00:{k:02d}Z",
        # attributes the analysis does not read, of every kind a record holds
        "ticks": 5500,
        "lateness_p99_us": 12.5,
        "host": "lab-pc-ü",
        "aborted": False,
        "px_per_deg": np.float32(12.25),
        "screen_w": np.int32(1920),
        "n_faults": np.uint8(0),
    }


def _run(rng: np.random.Generator, G: float, run_in: float) -> dict[str, object]:
    """e growing after M when G > 0, u and y from it, a press after M for most DYN12 runs."""
    n = round((run_in + 50.0) * RATE)
    t = (np.arange(n) - round(run_in * RATE)) / RATE
    e = np.convolve(rng.standard_normal(n), np.ones(15) / 15, mode="same")
    if G > 0:
        e *= 1.0 + 2.0 / (1.0 + np.exp(-np.clip(G * (t - 35.0), -50, 50)))
    press = 35.0 + rng.uniform(0.5, 4.0) if G > 0 and rng.random() < 0.9 else math.nan
    if G == 0 and rng.random() < 0.2:
        press = float(rng.uniform(5, 40))
    u = np.convolve(e, np.ones(8) / 8, mode="same")
    y = np.cumsum(u) / RATE
    presses = [press] if math.isfinite(press) else []
    return {
        "t": t,
        "e": e,
        "u": u,
        "y": y,
        "ft": e + y,
        "button": (t >= press).astype(np.uint8) if presses else np.zeros(n, np.uint8),
        "timing/tick": np.arange(n, dtype=np.int64),
        "events/button_press_t": presses,
        "faults/t": [1.5],
        "faults/kind": ["stale"],
        "faults/detail": ["stick sample older than 5 periods — held"],
    }


def _experiment(root: Path, participants: int = 2, runs: int = 20) -> list[Path]:
    rng = np.random.default_rng(7)
    cases = [("C1", 0.0), ("C12S1", 0.5), ("C12F1", 5.88), ("P1", 0.0), ("P12F2", 100.0)]
    out = []
    for p in range(1, participants + 1):
        folder = root / f"P{p:02d}"
        folder.mkdir(parents=True)
        for k in range(1, runs + 1):
            case, G = cases[k % len(cases)]
            run_in = float(rng.choice([5.0, 10.0]))
            out.append(
                write_record(
                    folder / f"run_{k:03d}.h5",
                    _attrs(f"P{p:02d}", case, G, k, run_in),
                    _run(rng, G, run_in),
                )
            )
    return out


@pytest.fixture(scope="module")
def experiment(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[Path]]:
    root = tmp_path_factory.mktemp("fast_read") / "sessions"
    return root, _experiment(root)


def test_partial_read_gives_the_full_reads_values(experiment: tuple[Path, list[Path]]) -> None:
    _root, paths = experiment
    datasets = (*ANALYSIS_DATASETS, "u", "y", "faults/kind", "timing/tick")
    for p in paths[:6]:
        full = read_record(p)
        part = read_record(p, datasets, ANALYSIS_ATTRS)
        assert set(part.attrs) == set(REQUIRED_ATTRS) | set(ANALYSIS_ATTRS)
        for k, v in part.attrs.items():
            assert v == full.attrs[k] and type(v) is type(full.attrs[k]), k
        assert set(part.data) == set(datasets)
        for k, v in part.data.items():
            assert v.dtype == full.data[k].dtype and v.shape == full.data[k].shape, k
            if v.dtype.kind == "O":
                assert list(v) == list(full.data[k])
            else:
                np.testing.assert_array_equal(v, full.data[k])
        assert part.attrs["valid"] is full.attrs["valid"]
        assert part.data["faults/kind"][0] == "stale"


def test_every_attribute_read_by_name_as_the_full_read(experiment: tuple[Path, list[Path]]) -> None:
    """The low-level attribute path on every kind of attribute (float32, int32, uint8, text
    with non-ASCII characters, booleans): the same value and Python type as h5py's."""
    _root, paths = experiment
    full = read_record(paths[0], ())
    names = [k for k in full.attrs if k not in REQUIRED_ATTRS]
    part = read_record(paths[0], (), names)
    assert part.attrs == full.attrs
    assert {k: type(v) for k, v in part.attrs.items()} == {
        k: type(v) for k, v in full.attrs.items()
    }
    assert part.attrs["host"] == "lab-pc-ü" and part.attrs["px_per_deg"] == 12.25
    assert type(part.attrs["screen_w"]) is int and type(part.attrs["aborted"]) is bool


def test_partial_read_of_a_missing_dataset_or_attribute(
    experiment: tuple[Path, list[Path]],
) -> None:
    _root, paths = experiment
    with pytest.raises(RecordError, match="has no dataset 'nope'"):
        read_record(paths[0], ("t", "nope"), ())
    rec = read_record(paths[0], ("events/button_release_t",), ("not_an_attribute",))
    assert "not_an_attribute" not in rec.attrs
    assert rec.data["events/button_release_t"].shape == (0,)  # empty, made by write_record


def test_parallel_analysis_writes_the_same_tables(
    experiment: tuple[Path, list[Path]], tmp_path: Path
) -> None:
    root, _paths = experiment
    broken = root / "P02" / "broken.h5"
    broken.write_bytes(b"not hdf5")  # skipped, named, in both
    d = Definitions()
    models = resolve_models(d, ["e_de", "e_de_u", "e_de_lag"])
    try:
        serial = analyze([root], tmp_path / "serial", d, plots=True, models=models, jobs=1)
        forked = analyze([root], tmp_path / "forked", d, plots=True, models=models, jobs=2)
    finally:
        broken.unlink()
    assert [s[0].name for s in serial.skipped] == ["broken.h5"]
    assert serial.skipped == forked.skipped
    assert serial.counts == forked.counts and serial.counts["included"] > 20
    assert list(serial.files) == list(forked.files)  # the figures too, in the same order
    assert {"fig_example", "fig_models", "fig_sweep"} <= set(serial.files)
    for name, path in serial.files.items():
        if name != "report":  # report.md names its own folder
            assert path.read_bytes() == forked.files[name].read_bytes(), name

    def report(r: AnalysisOutput, folder: str) -> str:  # less its folder and the time written
        text = r.files["report"].read_text().replace(str(tmp_path / folder), "OUT")
        return re.sub(r"\d{4}-\d\d-\d\d \d\d:\d\d UTC", "TIME", text)

    assert "TIME" in report(serial, "serial")
    assert report(serial, "serial") == report(forked, "forked")
    assert any(an.row.models["model_e_de_lag_category"] == "TP" for an in serial.analyses)


def test_parallel_reading_and_analysis_of_records_in_memory(
    experiment: tuple[Path, list[Path]],
) -> None:
    _root, paths = experiment
    d = Definitions()
    models = resolve_models(d, ["e_de_u_y", "e_lp", "e_u_weighted"])
    ds = (*ANALYSIS_DATASETS, "u", "y")
    one = load_records(paths, ds, jobs=1)
    two = load_records(paths, ds, jobs=2)
    assert [r.path for r in one] == [r.path for r in two] == paths
    for a, b in zip(one, two, strict=True):
        assert a.attrs == b.attrs
        assert all(np.array_equal(a.data[k], b.data[k], equal_nan=True) for k in ds)
    s = analyse_records(one, d, models=models, tune=True, jobs=1)
    f = analyse_records(one, d, models=models, tune=True, jobs=2)
    _same_rows(s, f)
    for x, y in zip(s, f, strict=True):
        assert x.tune is not None and y.tune is not None
        for k in x.tune.crossings:
            np.testing.assert_array_equal(x.tune.crossings[k], y.tune.crossings[k])


def test_read_and_analyse_in_one_pass_is_the_two_passes(
    experiment: tuple[Path, list[Path]], tmp_path: Path
) -> None:
    root, paths = experiment
    bad = tmp_path / "bad.h5"
    bad.write_bytes(b"nope")
    mixed = [*paths[:7], bad, *paths[7:]]
    d = Definitions()
    models = resolve_models(d, ["e_de", "e_de_lag"])
    ds = (*ANALYSIS_DATASETS, "u", "y")
    two = analyse_records(load_records(paths, ds, jobs=1), d, root=root, models=models, jobs=1)
    for jobs in (1, 2):
        skipped: list[tuple[Path, str]] = []
        pairs = read_and_analyse(mixed, d, skipped, root=root, models=models, jobs=jobs)
        assert [s[0] for s in skipped] == [bad]
        assert [rec.path for rec, _ in pairs] == paths
        # the records keep what pooling reads and none of their datasets
        assert all(rec.data == {} and rec.attrs["participant"] for rec, _ in pairs)
        one = [an for _, an in pairs]
        mark_exclusions(one, d)
        mark_blocks(one)
        _same_rows(one, two)
        with pytest.raises(RecordError, match=r"bad\.h5: not an HDF5 file"):
            read_and_analyse(mixed, d, None, root=root, models=models, jobs=jobs)


def _same_rows(a: list, b: list) -> None:
    """Rows equal, NaN equal to NaN (a dict comparison counts two NaN objects unequal)."""
    for x, y in zip(a, b, strict=True):
        for k, v in x.row.as_dict().items():
            w = y.row.as_dict()[k]
            if isinstance(v, float) and math.isnan(v):
                assert isinstance(w, float) and math.isnan(w), k
            else:
                assert v == w, k


def test_unreadable_record_named_in_order(
    experiment: tuple[Path, list[Path]], tmp_path: Path
) -> None:
    """A record that may not be skipped raises the serial path's error from the parallel one."""
    _root, paths = experiment
    bad = tmp_path / "bad.h5"
    bad.write_bytes(b"nope")
    mixed = [*paths[:20], bad, *paths[20:]]
    for jobs in (1, 2):
        with pytest.raises(RecordError, match=r"bad\.h5: not an HDF5 file"):
            load_records(mixed, jobs=jobs)
        skipped: list[tuple[Path, str]] = []
        got = load_records(mixed, skipped=skipped, jobs=jobs)
        assert len(got) == len(paths) and skipped[0][0] == bad


def _square_or_fail(x: int) -> int:
    if x == 37:
        raise ValueError(f"item {x}")
    return x * x


def test_ordered_map_keeps_order_and_raises_where_the_loop_would() -> None:
    items = list(range(100))
    assert list(ordered_map(_square_or_fail, items[:37], jobs=2)) == [x * x for x in range(37)]
    seen = []
    with pytest.raises(ValueError, match="item 37"):
        for v in ordered_map(_square_or_fail, items, jobs=2):
            seen.append(v)
    assert seen == [x * x for x in range(37)]


def test_ordered_map_spans_of_one_spread_a_few_items_over_the_workers() -> None:
    """Two items, two workers, span 1: each worker takes one (with spans of 16 one worker
    took both, and the figures were drawn one after the other)."""
    import multiprocessing
    import os

    barrier = multiprocessing.get_context("fork").Barrier(2, timeout=30)

    def meet(_item: int) -> int:
        barrier.wait()  # passes only when the other item is being computed at the same time
        return os.getpid()

    pids = list(ordered_map(meet, [0, 1], jobs=2, span=1))
    assert len(set(pids)) == 2
    assert os.getpid() not in pids


def _lag_reference(
    u: np.ndarray, y: np.ndarray, rate: float, window_s: float, max_lag_s: float
) -> np.ndarray:
    """The former lag_estimate: one product, window sum and comparison array per lag."""
    uu = np.nan_to_num(np.asarray(u, dtype=float))
    dy = np.nan_to_num(derivative(np.asarray(y, dtype=float), rate, "backward", "pair"))
    n = uu.size
    w = max(2, round(window_s * rate))
    lmax = max(1, round(max_lag_s * rate))
    out = np.full(n, np.nan)
    if n < w + lmax:
        return out

    def windows(x: np.ndarray) -> np.ndarray:
        c = np.cumsum(x)
        o = c[w - 1 :].copy()
        o[1:] -= c[: c.size - w]
        return o

    ey, eu = windows(dy * dy), windows(uu * uu)
    m = n - w + 1
    best = np.full(m, -np.inf)
    arg = np.zeros(m)
    for lag in range(lmax + 1):
        num = windows(uu[: n - lag] * dy[lag:])
        den = np.sqrt(eu[: m - lag] * ey[lag:])
        with np.errstate(invalid="ignore", divide="ignore"):
            corr = np.where(den > 0, num / den, -np.inf)
        tail = best[lag:]
        better = corr > tail
        tail[better] = corr[better]
        arg[lag:][better] = lag
    est = arg / rate
    est[~np.isfinite(best)] = np.nan
    out[w - 1 :] = est
    out[: w - 1 + lmax] = np.nan
    return out


@pytest.mark.parametrize("method", ["reference", "compiled"])
@pytest.mark.parametrize(
    ("n", "rate", "window_s", "max_lag_s"),
    [
        (6500, 100.0, 2.0, 0.6),
        (3000, 1000.0, 0.5, 0.2),
        (261, 100.0, 2.0, 0.6),
        (100, 100.0, 2.0, 0.6),
    ],
)
def test_lag_estimate_bit_for_bit_as_before(
    n: int, rate: float, window_s: float, max_lag_s: float, method: str
) -> None:
    rng = np.random.default_rng(n)
    u = np.convolve(rng.standard_normal(n), np.ones(5) / 5, mode="same")
    y = np.cumsum(np.roll(u, 12)) / rate  # y's rate lags u by 12 ticks
    u[n // 3 : n // 3 + 40] = 0.0  # a silent stretch: zero energy windows
    y[n // 2] = np.nan
    got = lag_estimate(u, y, rate, window_s, max_lag_s, method=method)  # type: ignore[arg-type]
    np.testing.assert_array_equal(got, _lag_reference(u, y, rate, window_s, max_lag_s))
    if n == 6500:
        assert np.nanmedian(got) == pytest.approx(0.12)
