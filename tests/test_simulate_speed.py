"""The compiled simulation kernel gives bit-identical results to the per-tick numpy loop."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from app.simulate.chunk import noise_for_cases, run_chunk
from app.simulate.kernel import simulate_batch, simulate_batch_reference
from app.simulate.loop import FCase, loop_coefficients
from app.simulate.study import Study

pytest.importorskip("numba")

# 40 s runs with the CE transition at 20 s: every G from 0.5 (slow, the whole run moves) to
# 100 (a step within one tick) has ticks before, inside and after its transition.
SHORT = dataclasses.replace(Study(), duration_s=40.0, run_in_s=5.0, M_ce=20.0)

#: (G_CE, G_pilot, K_p x, dM) -- slow/fast on either element, both delay models below.
FCASES = [
    FCase(0, 0.5, 0.5, 0.25, 0.0),
    FCase(1, 100.0, 100.0, 1.0, 6.0),
    FCase(2, 0.5, 100.0, 0.5, 3.0),
    FCase(3, 100.0, 0.5, 0.75, 0.0),
    FCase(4, 5.88, 2.94, 1.0, 3.0),
]


def _inputs(study: Study, n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    t = study.t
    F = np.stack([study.forcing(r).values(t) for r in range(1, n + 1)], axis=1)
    W = noise_for_cases(study, seed, np.arange(n)) * (1.7 / math.sqrt(study.dt))
    return F, W


@pytest.mark.parametrize("delay", ["pade2", "exact"])
@pytest.mark.parametrize("fc", FCASES, ids=lambda f: f"Gce{f.G_ce}-Gp{f.G_pilot}")
def test_compiled_kernel_is_bit_identical_to_the_per_tick_loop(fc: FCase, delay: str) -> None:
    st = dataclasses.replace(SHORT, delay=delay)
    coef = loop_coefficients(st, fc)
    F, W = _inputs(st, 3, seed=5)
    ref = simulate_batch_reference(coef, F, W)
    new = simulate_batch(coef, F, W, method="compiled")
    assert new.shape == ref.shape == (st.n_steps, 3)
    assert np.array_equal(new, ref)
    assert np.array_equal(simulate_batch(coef, F, W), ref)  # the default is the compiled loop
    assert np.array_equal(simulate_batch(coef, F, W, method="reference"), ref)
    # not a trivial signal: the loop tracks, the noise shows, the transition changes it
    assert 0.0 < np.std(ref[: round(15 / st.dt)]) < np.std(F)


def test_a_different_input_changes_the_compiled_result() -> None:
    coef = loop_coefficients(SHORT, FCASES[1])
    F, W = _inputs(SHORT, 2, seed=5)
    W2 = W.copy()
    W2[100, 1] += 1e-9  # one noise sample of the second case
    a = simulate_batch(coef, F, W, method="compiled")
    b = simulate_batch(coef, F, W2, method="compiled")
    assert np.array_equal(a[:, 0], b[:, 0])  # cases are independent
    assert not np.array_equal(a[:, 1], b[:, 1])
    assert np.array_equal(a[:101, 1], b[:101, 1])  # causal: nothing changes before tick 101


def test_chunk_reductions_are_bit_identical_with_either_kernel() -> None:
    # Full-length seed study, a few cases of G_CE 0.5 and of G_CE 100 (f-cases 0 and 287).
    st = Study()
    for fid, roi in ((0, math.nan), (4 * 60 + 47, 75.3)):
        ids = np.arange(fid * 400 + 37, fid * 400 + 40)
        ref = run_chunk(st, 3, ids, roi, method="reference")
        new = run_chunk(st, 3, ids, roi)
        assert ref.keys() == new.keys()
        for key in ref:
            assert np.array_equal(ref[key], new[key], equal_nan=True), key
        assert np.all(ref["sigma_e"] > 0)


def test_unknown_kernel_method_is_refused() -> None:
    coef = loop_coefficients(SHORT, FCASES[0])
    F, W = _inputs(SHORT, 1, seed=1)
    with pytest.raises(ValueError, match="method must be one of"):
        simulate_batch(coef, F, W, method="fast")  # type: ignore[arg-type]


@pytest.mark.parametrize("deriv", [False, True])
@pytest.mark.parametrize(
    ("k0", "kr", "kend", "has_roi"),
    [(30, 120, 160, True), (0, 50, 70, True), (30, 171, 170, False), (40, 20, 60, True)],
)
def test_compiled_scan_is_the_numpy_reductions_bit_for_bit(
    deriv: bool, k0: int, kr: int, kend: int, has_roi: bool
) -> None:
    """One pass per case gives the maxima and first crossing of the numpy path, also with
    NaN samples, a zero sigma, a ROI before the scan's start and tick 0 in the scan."""
    from app.simulate.chunk import _first_cross_time, _maxima
    from app.simulate.scan import compiled_scan, signal_window

    rng = np.random.default_rng(11)
    E = np.cumsum(rng.standard_normal((6, 200)), axis=1)
    E[1, 90] = np.nan  # a NaN before the ROI, and one inside it
    E[2, 130] = np.nan
    E[3, :] = 0.0  # sigma 0: 0 / 0 is NaN everywhere
    dt = 0.01
    X = signal_window(E, 0, E.shape[1], deriv, dt)
    sigma = np.nanstd(X[:, 10:60], axis=1, ddof=1)
    sigma[3] = 0.0
    with np.errstate(invalid="ignore", divide="ignore"):
        Z = np.abs(X) / sigma[:, None]
    want: dict[str, np.ndarray] = {}
    _maxima(want, "s", Z, (k0, kr, kend, has_roi))
    want["s_t_cross_seed"] = _first_cross_time(Z, 1.5, k0, dt)
    scan = compiled_scan()
    assert scan is not None
    got = [np.empty(6) for _ in range(4)]
    scan(E, sigma, deriv, dt, k0, kr, kend, has_roi, 1.5, *got, np.empty(200), np.empty(3))
    for key, v in zip(("pre_max", "roi_max", "all_max", "t_cross_seed"), got, strict=True):
        np.testing.assert_array_equal(v, want[f"s_{key}"], err_msg=key)
    assert np.isnan(got[2][1]) and np.isnan(got[2][3])  # NaN propagates as in ndarray.max
    assert np.isfinite(got[3][0])  # a real crossing, not only NaNs
