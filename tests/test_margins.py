"""Open-loop stability model over time, the simulation ROI, and ``trackexp margins``."""

from __future__ import annotations

import math
import re

import control as ct
import numpy as np
import pytest

from app.analysis.margins import (
    experiment_margins,
    margins_over_time,
    pilot_params_over_time,
    simulation_roi,
)
from app.cli.main import main
from app.dynamics.controlled_element import DYN1_EXPERIMENT, DYN2_EXPERIMENT
from app.pilot.model import (
    VAR_DYN1,
    VAR_DYN2,
    PilotParams,
    crossover_and_margin,
    open_loop_response,
    var_pilot,
)

P1 = var_pilot(*DYN1_EXPERIMENT, *VAR_DYN1)
P2 = var_pilot(*DYN2_EXPERIMENT, *VAR_DYN2)


def _trace(G: float = 0.5, G_pilot: float = 0.5, dM: float = 6.0, rate: float = 100.0):
    t = np.arange(0.0, 50.0 + 0.5 / rate, 1.0 / rate)
    return experiment_margins(t, DYN1_EXPERIMENT, DYN2_EXPERIMENT, G, 35.0, P1, P2, G_pilot, dM)


def _control_margin(
    Kc: float, wb: float, Kp: float, tau_L: float, tau_e: float
) -> tuple[float, float]:
    s = ct.tf("s")
    num, den = ct.pade(tau_e, 2)
    loop = (
        Kp
        * (tau_L * s + 1)
        * ct.tf(num, den)
        * 225.0
        / (s**2 + 21.0 * s + 225.0)
        * Kc
        / (s * (s + wb))
    )
    _, pm, _, _, wc, _ = ct.stability_margins(loop)
    return float(wc), float(pm)


def test_crossing_is_where_the_open_loop_gain_is_one() -> None:
    tr = _trace()
    assert not np.any(np.isnan(tr.w_c))
    for i in range(0, tr.t.size, 97):
        p = PilotParams(tr.Kp[i], tr.tau_L[i], tr.tau_e[i])
        h = complex(open_loop_response(tr.w_c[i], p, tr.Kc[i], tr.wb[i]))
        assert abs(h) == pytest.approx(1.0, rel=1e-12)
        # The margin is 180 + the (unwrapped) phase; np.angle agrees modulo 360.
        diff = tr.phi_m[i] - (180.0 + math.degrees(np.angle(h)))
        assert diff / 360.0 == pytest.approx(round(diff / 360.0), abs=1e-10)


def test_margins_along_a_transition_match_python_control() -> None:
    t = np.arange(0.0, 50.0, 0.01)
    tr = experiment_margins(
        t, DYN1_EXPERIMENT, DYN2_EXPERIMENT, 0.5, 35.0, P1, P2, 0.5, 6.0, delay="pade2"
    )
    wrapped = margins_over_time(
        t, tr.Kc, tr.wb, tr.Kp, tr.tau_L, tr.tau_e, delay="pade2", wrap=True
    )[1]
    for i in (0, 3000, 3400, 3600, 3800, 4100, 4500, 4999):
        wc_ref, pm_ref = _control_margin(tr.Kc[i], tr.wb[i], tr.Kp[i], tr.tau_L[i], tr.tau_e[i])
        assert tr.w_c[i] == pytest.approx(wc_ref, rel=1e-7)
        assert wrapped[i] == pytest.approx(pm_ref, abs=1e-5)


def test_steady_state_values_and_a_dyn1_run() -> None:
    wc1, pm1 = crossover_and_margin(P1, *DYN1_EXPERIMENT)
    wc2, pm2 = crossover_and_margin(P2, *DYN2_EXPERIMENT)
    assert (wc1, wc2) == pytest.approx((3.17, 2.80), rel=1e-12)
    assert (pm1, pm2) == pytest.approx((39.554, 23.031), abs=1e-3)
    tr = _trace(G=0.0)
    np.testing.assert_allclose(tr.w_c, wc1, rtol=1e-12)
    np.testing.assert_allclose(tr.phi_m, pm1, atol=1e-9)
    assert tr.roi is None
    tr = _trace()
    assert tr.phi_m[0] == pytest.approx(pm1, abs=0.01)  # t = 0: still DYN1 to 1e-7
    assert tr.phi_m[-1] < pm1  # at t = 50 the pilot is still adapting (M_pilot = 41)


def test_roi_for_the_default_transition() -> None:
    tr = _trace()
    assert tr.roi is not None
    start, end = tr.roi
    assert end == 41.0
    assert tr.phi_m[round(start * 100) - 1] > 15.0 >= tr.phi_m[round(start * 100)]
    assert 37.5 < start < 38.5


def test_simulation_roi_known_answers() -> None:
    t = np.arange(10) * 1.0
    phi = np.array([40, 30, 20, 15.0, 10, -5, 0, 10, 20, 30])
    assert simulation_roi(t, phi, 7.5) == (3.0, 7.5)  # exactly 15 counts
    assert simulation_roi(t, phi, 7.5, limit_deg=-10.0) is None  # never that low
    assert simulation_roi(t, phi, 2.0) is None  # drops only after the detection
    assert simulation_roi(t, np.full(10, np.nan), 7.5) is None


def test_pilot_params_over_time() -> None:
    t = np.array([-100.0, 41.0, 300.0])
    Kp, tau_L, tau_e = pilot_params_over_time(t, P1, P2, 0.5, 41.0)
    np.testing.assert_allclose(Kp, [P1.Kp, (P1.Kp + P2.Kp) / 2, P2.Kp], rtol=1e-12)
    np.testing.assert_allclose(tau_e, [0.183, 0.253, 0.323], rtol=1e-12)
    # Appendix A: K_e = K_p tau_L is its own sigmoid, so the lead at the centre is
    # (K_e1 + K_e2) / (K_p1 + K_p2), not (tau_L1 + tau_L2) / 2.
    lead = (P1.Kp * P1.tau_L + P2.Kp * P2.tau_L) / (P1.Kp + P2.Kp)
    np.testing.assert_allclose(tau_L, [P1.tau_L, lead, P2.tau_L], rtol=1e-12)
    Kp, tau_L, _ = pilot_params_over_time(t, P1, P2, 0.5, 41.0, transition=False)
    np.testing.assert_array_equal(tau_L, np.full(3, P1.tau_L))


def test_several_crossings_take_the_smallest_margin() -> None:
    # A lightly damped NMS (z = 0.15) makes |H_OL| cross 1 three times (6.3, 11.9, 15.8
    # rad/s); python-control finds the same three, and we return the smallest margin.
    Kp, tau_L, tau_e, z = 7.0, 0.05, 0.05, 0.15
    wc, pm = margins_over_time(
        np.zeros(1), 15.0, 20.0, Kp, tau_L, tau_e, z_nm=z, delay="pade2", wrap=True
    )
    s = ct.tf("s")
    num, den = ct.pade(tau_e, 2)
    loop = (
        Kp
        * (tau_L * s + 1)
        * ct.tf(num, den)
        * 225
        / (s**2 + 2 * z * 15 * s + 225)
        * 15
        / (s * (s + 20))
    )
    _, pms, _, _, wcs, _ = ct.stability_margins(loop, returnall=True)
    assert len(wcs) == 3
    k = int(np.argmin(pms))
    assert wc[0] == pytest.approx(wcs[k], rel=1e-7)
    assert pm[0] == pytest.approx(pms[k], abs=1e-5)
    assert pm[0] < -60.0


def test_cli_prints_margins_roi_and_writes_the_plot(tmp_path, capsys) -> None:
    out = tmp_path / "phi.png"
    assert main(["margins", "--plot", str(out)]) == 0
    text = capsys.readouterr().out
    assert "DYN1: Kc=15 wb=20" in text and "w_c=3.1700 rad/s  phi_m=39.55 deg" in text
    assert "DYN2: Kc=2 wb=0.2" in text and "w_c=2.8000 rad/s  phi_m=23.03 deg" in text
    assert "ROI: 37.82 s to 41.00 s" in text
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert main(["margins", "--G", "0"]) == 0
    assert "no ROI" in capsys.readouterr().out
    assert main(["margins", "--Kc1", "90", "--Kc2", "30", "--delay", "pade2"]) == 0
    assert "phi_m=39.56 deg" in capsys.readouterr().out


def test_cli_bad_values_exit_2(capsys) -> None:
    assert main(["margins", "--kp-mult", "-1"]) == 2
    assert "--kp-mult must be a positive number" in capsys.readouterr().err
    assert main(["margins", "--t-start", "10", "--t-end", "5"]) == 2


def _independent_frozen_margins(t: np.ndarray, order: int) -> tuple[np.ndarray, np.ndarray]:
    """python-control on the frozen-time systems, each element's sigmoid written out here.

    ``order`` is the Pade order of the delay: 2 is the seed's Eq. A.5 (its coefficients
    ``tau^2 / 12`` and ``tau / 2`` on their own sigmoids), a high order stands in for the exact
    delay ``e^{-s tau_e(t)}``.
    """
    Kc1, wb1 = DYN1_EXPERIMENT
    Kc2, wb2 = DYN2_EXPERIMENT
    wc = np.empty(t.size)
    pm = np.empty(t.size)
    for i, ti in enumerate(t):
        sc = 1.0 / (1.0 + math.exp(-0.5 * (ti - 35.0)))
        sp = 1.0 / (1.0 + math.exp(-0.5 * (ti - 41.0)))
        Kc = Kc1 + (Kc2 - Kc1) * sc
        wb = wb1 + (wb2 - wb1) * sc
        Kp = P1.Kp + (P2.Kp - P1.Kp) * sp
        Ke = P1.Kp * P1.tau_L + (P2.Kp * P2.tau_L - P1.Kp * P1.tau_L) * sp
        tau = P1.tau_e + (P2.tau_e - P1.tau_e) * sp
        if order == 2:
            c2 = P1.tau_e**2 / 12 + (P2.tau_e**2 / 12 - P1.tau_e**2 / 12) * sp
            delay = ct.tf([c2, -tau / 2, 1.0], [c2, tau / 2, 1.0])
        else:
            delay = ct.tf(*ct.pade(tau, order))
        loop = (
            ct.tf([Ke, Kp], [1.0])
            * delay
            * ct.tf([225.0], [1.0, 21.0, 225.0])
            * ct.tf([Kc], [1.0, wb, 0.0])
        )
        _, pm[i], _, _, wc[i], _ = ct.stability_margins(loop)
    return wc, pm


@pytest.mark.parametrize(("delay", "order"), [("exact", 8), ("pade2", 2)])
def test_cli_margins_g05_dm6_against_python_control(delay: str, order: int, capsys) -> None:
    assert main(["margins", "--G", "0.5", "--dM", "6", "--delay", delay]) == 0
    text = capsys.readouterr().out
    m = re.search(r"minimum phi_m=(-?[\d.]+) deg at t=([\d.]+) s", text)
    r = re.search(r"ROI: ([\d.]+) s to ([\d.]+) s", text)
    assert m is not None and r is not None, text
    # The CLI samples at 100 Hz from t = 0; so does the independent computation (the margin
    # falls monotonically from DYN1 until its minimum, so 30..45 s holds both answers).
    t = np.round(np.arange(3000, 4501) / 100.0, 2)
    _, pm = _independent_frozen_margins(t, order)
    i = int(np.argmin(pm))
    assert float(m.group(1)) == pytest.approx(pm[i], abs=0.006)
    assert float(m.group(2)) == pytest.approx(t[i], abs=0.015)
    start = t[np.flatnonzero(pm <= 15.0)[0]]
    assert float(r.group(1)) == pytest.approx(start, abs=0.005)
    assert float(r.group(2)) == 41.0
    # The seed's scheme: a positive minimum margin (the separate-tau_L scheme gave -160 deg).
    assert 5.0 < pm[i] < 15.0


def _matrices_reference(G: float, dM: float, i: int) -> float:
    """python-control's margin of the matrices-reading pilot at sample ``i`` (100 Hz from 0)."""
    ti = i / 100.0
    sc = 1.0 / (1.0 + math.exp(-G * (ti - 35.0)))
    sp = 1.0 / (1.0 + math.exp(-0.5 * (ti - 35.0 - dM)))
    Kc = 15.0 + (2.0 - 15.0) * sc
    wb = 20.0 + (0.2 - 20.0) * sc
    mats = []
    for p in (P1, P2):
        n, d = ct.pade(p.tau_e, 2)
        h = ct.tf([p.Kp * p.tau_L, p.Kp], [1]) * ct.tf(n, d) * ct.tf([225.0], [1.0, 21.0, 225.0])
        num = np.asarray(h.num[0][0]) / h.den[0][0][0]
        den = np.asarray(h.den[0][0]) / h.den[0][0][0]
        mats.append((num, den))
    # each entry of Eq. A.4's canonical A (the denominator) and C (the numerator) blended
    num = mats[0][0] + (mats[1][0] - mats[0][0]) * sp
    den = mats[0][1] + (mats[1][1] - mats[0][1]) * sp
    loop = ct.tf(num, den) * ct.tf([Kc], [1.0, wb, 0.0])
    return float(ct.stability_margins(loop)[1])


@pytest.mark.parametrize(
    ("G", "dM", "minimum", "t_min", "roi"),
    [
        (0.5, 6.0, -7.73, 40.74, 36.79),
        (2.94, 3.0, -24.45, 36.83, 35.36),
        (100.0, 6.0, -33.31, 35.11, 35.01),
    ],
)
def test_cli_margins_matrices_reading(
    G: float, dM: float, minimum: float, t_min: float, roi: float, capsys
) -> None:
    assert main(["margins", "--G", str(G), "--dM", str(dM), "--tv-scheme", "matrices"]) == 0
    text = capsys.readouterr().out
    assert "delay model: pade2" in text and "each entry of the matrices A, B, C, D" in text
    m = re.search(r"minimum phi_m=(-?[\d.]+) deg at t=([\d.]+) s", text)
    r = re.search(r"ROI: ([\d.]+) s to", text)
    assert m is not None and r is not None, text
    assert (float(m.group(1)), float(m.group(2)), float(r.group(1))) == (minimum, t_min, roi)
    i = round(t_min * 100)
    ref = _matrices_reference(G, dM, i)
    assert ref == pytest.approx(float(m.group(1)), abs=0.006)
    assert _matrices_reference(G, dM, i - 3) > ref and _matrices_reference(G, dM, i + 3) > ref
    j = round(roi * 100)
    assert _matrices_reference(G, dM, j - 1) > 15.0 >= _matrices_reference(G, dM, j)


def test_cli_matrices_reading_needs_the_pade_delay(capsys) -> None:
    assert main(["margins", "--tv-scheme", "matrices", "--delay", "exact"]) == 2
    err = capsys.readouterr().err
    assert "--tv-scheme matrices" in err and "--delay pade2" in err and err.count("\n") == 1
    # the default reading keeps its numbers
    assert main(["margins", "--tv-scheme", "parameters"]) == 0
    assert "minimum phi_m=9.49 deg at t=39.71 s" in capsys.readouterr().out


def _random_loops(n: int, seed: int) -> tuple[np.ndarray, ...]:
    rng = np.random.default_rng(seed)
    Kc = rng.uniform(0.5, 12.0, n) * rng.choice([-1.0, 1.0], n)
    wb = rng.uniform(0.05, 8.0, n)
    Kp = rng.uniform(0.05, 8.0, n)
    tau_L = rng.uniform(0.0, 2.0, n)
    tau_e = rng.uniform(0.05, 0.4, n)
    return Kc, wb, Kp, tau_L, tau_e


@pytest.mark.parametrize("method", ["reference", "compiled"])
def test_grid_signs_are_the_logarithms_signs(method: str) -> None:
    if method == "compiled":
        pytest.importorskip("numba")
    from app.pilot.model import _grid_crossings, _log_mag

    Kc, wb, Kp, tau_L, _ = _random_loops(500, 7)
    w = np.logspace(-3.0, 3.0, 400)
    # Rows whose |H_OL| is 1 at a grid point to rounding: there the products cannot tell
    # the sign, and the logarithm's must be taken.
    for i, j in ((0, 137), (1, 222), (2, 301)):
        lm = _log_mag(w[j : j + 1], Kc[i], wb[i], Kp[i], tau_L[i], 15.0, 0.15)
        Kp[i] *= math.exp(-float(lm[0]))
    lm = _log_mag(w[None, :], Kc[:, None], wb[:, None], Kp[:, None], tau_L[:, None], 15.0, 0.15)
    assert np.abs(lm[[0, 1, 2], [137, 222, 301]]).max() < 1e-12
    above = lm > 0.0
    rows, cols = np.nonzero(above[:, :-1] != above[:, 1:])
    got_rows, got_cols, got_above = _grid_crossings(w, Kc, wb, Kp, tau_L, 15.0, 0.15, method)
    np.testing.assert_array_equal(got_rows, rows)
    np.testing.assert_array_equal(got_cols, cols)
    np.testing.assert_array_equal(got_above, above[rows, cols])
    assert rows.size > 500  # a lightly damped NMS: some rows cross three times


def test_margins_are_the_same_bits_with_and_without_the_compiled_signs() -> None:
    pytest.importorskip("numba")
    from app.pilot.model import open_loop_margins

    Kc, wb, Kp, tau_L, tau_e = _random_loops(2000, 11)
    for delay in ("exact", "pade2"):
        a = open_loop_margins(Kc, wb, Kp, tau_L, tau_e, delay=delay, method="compiled")
        b = open_loop_margins(Kc, wb, Kp, tau_L, tau_e, delay=delay, method="reference")
        for x, y in zip(a, b, strict=True):
            assert np.isfinite(x).sum() > 1900
            np.testing.assert_array_equal(x, y)
