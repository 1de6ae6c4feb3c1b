"""Known answers of the time-varying identification: records of a known time-varying pilot
simulated by a plain discrete closed loop written for the test (tv_sim.py, not the app's
pilot), written as real HDF5 records, identified back along the run.

The pilot's K_p and K_e = K_p tau_L move on a sigmoid of rate G centred DM s after the CE's
centre M (the late adaptation that makes the margin dip). Asserted (docs/identify_tv.md has the
spread over 10 seeds): half-change time of K_p within 1.5 s of the truth for G >= 2.94 and
3 s for G 0.5; K_p before within 10 % at VAF >= 80 %, and after for G >= 2.94 (for G 0.5 a
strict xfail: the Cramer-Rao bound, computed here, exceeds 10 %); the after level within 2.5 of
its standard error, which is within -25/+35 % of that bound; both levels and the pilot's own
centre and 95 % point without remnant; a constant delay kept shared by BIC, a delay that grows
with the change (0.24 -> 0.38 s) found; the bias and spread over 10 seeds (slow); the data
ROI start within 2 s of the true one at VAF >= 80 % (and none where the truth has none); a
constant pilot shows no transition larger than its band, no significant change of its levels,
no early dip and no ROI.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np
import pytest
import tv_sim
from conftest import cli

from app.identify.fourier import model_crossover
from app.identify.timevarying import TV_COLUMNS, TVOptions, first_crossover, identify_record_tv

M, DM, PRESS = 35.0, 2.0, 42.0
CASES = [(G, vaf) for G in (0.5, 2.94, 100.0) for vaf in (95.0, 80.0, 65.0)]


@pytest.fixture(scope="module")
def identified(tmp_path_factory: pytest.TempPathFactory) -> dict:
    d = tmp_path_factory.mktemp("tv")
    out = {}
    for G, vaf in CASES:
        sim = tv_sim.simulate(G, M=M, dM=DM, vaf=vaf, seed=3)
        path = tv_sim.write(d / f"g{G:g}_v{vaf:g}.h5", sim, G, M, PRESS)
        res = identify_record_tv(path, TVOptions())
        assert res.ok, res.message
        m = tv_sim.metrics(res, sim)
        m["crb"] = tv_sim.cramer_rao_after(sim, G, M, DM) if vaf < 100 else math.nan
        out[G, vaf] = (res, m, tv_sim.true_roi_start(sim, PRESS))
    return out


@pytest.mark.parametrize(("G", "vaf"), CASES)
def test_half_change_time_of_Kp(identified, G, vaf):
    _, m, _ = identified[G, vaf]
    tol = 1.5 if G >= 2.94 else 3.0
    assert abs(m["centre_s"] - (M + DM)) <= tol, m


@pytest.mark.parametrize(("G", "vaf"), [c for c in CASES if c[1] >= 80])
def test_Kp_before(identified, G, vaf):
    _, m, _ = identified[G, vaf]
    assert abs(m["before_rel"]) <= 0.10, m


@pytest.mark.parametrize(("G", "vaf"), [c for c in CASES if c[1] >= 80 and c[0] >= 2.94])
def test_Kp_after(identified, G, vaf):
    # the level the pilot ends at, from the transition fit over the whole run
    _, m, _ = identified[G, vaf]
    assert abs(m["after_rel"]) <= 0.10, m


@pytest.mark.xfail(
    strict=True,
    reason="below the Cramer-Rao bound (docs/identify_tv.md): with the slow change (95 % "
    "point at 43 s) 7 s of data follow it, and no unbiased estimator has sd(K_p after) under "
    "10-11 % at VAF 95 % or 21-24 % at VAF 80 % on these records (asserted in "
    "test_the_bound_of_the_slow_change); this seed is 13 / 21 % low, within 1.3 se",
)
@pytest.mark.parametrize("vaf", [95.0, 80.0])
def test_Kp_after_slow_change(identified, vaf):
    _, m, _ = identified[0.5, vaf]
    assert abs(m["after_rel"]) <= 0.10, m


@pytest.mark.parametrize(("G", "vaf"), [c for c in CASES if c[1] < 100])
def test_Kp_after_is_as_certain_as_the_data_allow(identified, G, vaf):
    # the error lies within its reported standard error's reach, and that standard error is
    # the Cramer-Rao bound's (computed independently in tv_sim): the estimator is efficient
    _, m, _ = identified[G, vaf]
    bound = m["crb"]
    assert abs(m["after_rel"]) <= 2.5 * m["after_se_rel"], m
    assert 0.75 * bound <= m["after_se_rel"] <= 1.35 * bound, (m, bound)


def test_a_constant_delay_stays_shared(identified):
    # BIC keeps one delay for both regimes when the pilot's delay did not change (one
    # parameter more costs ln N), and finds it
    for G, vaf in CASES:
        res, _, _ = identified[G, vaf]
        assert res.roi["delay_changes"] == 0.0, (G, vaf, res.roi)
        assert res.roi["tau_e_after_s"] == res.roi["tau_e_before_s"]
        assert abs(res.roi["tau_e_before_s"] - tv_sim.TAU_E) <= 0.01, (G, vaf, res.roi)


@pytest.mark.parametrize(("G", "vaf"), [(2.94, 80.0), (100.0, 80.0), (2.94, 95.0)])
def test_a_delay_that_grows_with_the_change(tmp_path, G, vaf):
    # the seed's VAR rules give DYN2 a longer delay (Table 1: +0.14 s), and so does the app's
    # simulated participant: the delay then moves with the gains, and the levels stay right
    sim = tv_sim.simulate(G, M=M, dM=DM, vaf=vaf, seed=3, tau_e_after=0.38)
    res = identify_record_tv(tv_sim.write(tmp_path / "d.h5", sim, G, M, PRESS), TVOptions())
    roi = res.roi
    assert roi["transition"] == 1.0 and roi["delay_changes"] == 1.0, roi
    assert roi["tau_e_before_s"] == pytest.approx(0.24, abs=0.01), roi
    assert roi["tau_e_after_s"] == pytest.approx(0.38, abs=0.015), roi
    assert roi["tau_e_after_se_s"] < 0.015
    assert roi["Kp_before"] == pytest.approx(tv_sim.PILOT1[0], rel=0.10), roi
    assert abs(roi["Kp_after"] / tv_sim.PILOT2[0] - 1) <= 2.5 * roi["Kp_after_se"] / 0.9, roi
    assert roi["t_half_s"] == pytest.approx(M + DM, abs=1.0), roi
    # the windows follow the moving delay: with the steady one they put K_p after the change
    # 50-70 % high over 10 seeds, with it -3 to -15 % (sd 8-9 % at VAF 95, 25-29 % at 80;
    # docs/identify_tv.md)
    t = np.array([r["t_s"] for r in res.rows])
    kp = np.array([r["K_p"] for r in res.rows])
    tau = np.array([r["tau_e_s"] for r in res.rows])
    # (the steady fit's delay, 0.02 s off at VAF 80 %, plus the transition fit's change)
    assert np.all(np.abs(tau[t < 30] - 0.24) <= 0.03) and np.all(np.abs(tau[t > 40] - 0.38) <= 0.03)
    assert np.all(np.diff(tau) >= 0) and tau[-1] - tau[0] == pytest.approx(0.14, abs=0.025)
    after = float(np.median(kp[t >= 44])) / tv_sim.PILOT2[0] - 1
    assert after <= 0.25 and (vaf < 95 or abs(after) <= 0.15), after


def test_the_bound_of_the_slow_change(identified):
    # 10 % per record at VAF >= 80 % is beyond any unbiased estimator for G 0.5 (and close to
    # the bound for the faster changes): the bound's sd exceeds 10 % at VAF 80 % for every G
    for G, vaf in CASES:
        bound = identified[G, vaf][1]["crb"]
        if vaf == 80.0:
            assert bound > 0.10, (G, bound)
        if G == 0.5:
            assert bound > 0.10, (G, vaf, bound)


@pytest.mark.parametrize("G", [0.5, 100.0])
def test_Kp_levels_without_remnant(tmp_path, G):
    # the transition fit has no bias of its own: with no remnant both levels come back
    # within 2 %
    sim = tv_sim.simulate(G, M=M, dM=DM, vaf=100.0, seed=3)
    res = identify_record_tv(tv_sim.write(tmp_path / "a.h5", sim, G, M, PRESS), TVOptions())
    m = tv_sim.metrics(res, sim)
    assert abs(m["before_level_rel"]) <= 0.02 and abs(m["after_rel"]) <= 0.02, m
    assert res.roi["transition"] == 1.0
    assert res.roi["Ke_after"] == pytest.approx(tv_sim.PILOT2[1], rel=0.02)
    # the pilot's own sigmoid: centre M + DM, 95 % point ln 19 / G after it
    assert res.roi["t_half_s"] == pytest.approx(M + DM, abs=0.2)
    assert res.roi["after_from_s"] == pytest.approx(M + DM + math.log(19) / G, abs=0.3)
    assert res.roi["noise_ar_order"] >= 0 and res.roi["dbic"] < 0


@pytest.mark.parametrize(("G", "vaf"), [c for c in CASES if c[1] >= 80])
def test_data_roi_start(identified, G, vaf):
    res, m, true_start = identified[G, vaf]
    if math.isnan(true_start):
        # the truth never reaches 15 deg before the press: neither may the estimate
        assert math.isnan(m["roi_start_s"]), (m, res.roi)
        return
    assert abs(m["roi_start_s"] - true_start) <= 2.0, (m, true_start)
    assert res.roi["roi_end_s"] == pytest.approx(PRESS)
    assert res.roi["phim_min_deg"] <= 15.0


def test_rows_and_step(identified):
    res, _, _ = identified[2.94, 80.0]
    t = np.array([r["t_s"] for r in res.rows])
    np.testing.assert_allclose(np.diff(t), 0.5)
    assert set(TV_COLUMNS) <= set(res.rows[0])
    for r in res.rows:
        assert r["K_p_se"] > 0 and r["tau_L_s"] == pytest.approx(r["K_e"] / r["K_p"])


@pytest.mark.parametrize("vaf", [95.0, 80.0, 65.0])
def test_constant_pilot_is_constant(tmp_path, vaf):
    sim = tv_sim.simulate(0.0, vaf=vaf, seed=5, constant=True)
    path = tv_sim.write(tmp_path / "const.h5", sim, 0.0, M, math.nan)
    res = identify_record_tv(path, TVOptions())
    assert res.ok, res.message
    m = tv_sim.metrics(res, sim)
    t = np.array([r["t_s"] for r in res.rows])
    kp = np.array([r["K_p"] for r in res.rows])
    se = np.median([r["K_p_se"] for r in res.rows])
    # the sliding windows' K_p before and after the would-be change agree within the band
    before, after = np.median(kp[(t > 5) & (t < 30)]), np.median(kp[t > 35])
    assert abs(after - before) < 2 * se, (before, after, se)
    assert abs(m["before_rel"]) <= 0.10
    assert math.isnan(res.roi["roi_start_s"])
    assert res.roi["phim_min_deg"] > 15.0
    # the transition fit prefers the constant pilot (BIC): no change is reported
    assert res.roi["transition"] == 0.0, res.roi
    # no early dip either: the smallest margin over the run stays well above the limit from
    # the first step on (the first 5 s included)
    first = np.array([r["phim_deg"] for r in res.rows if r["t_s"] <= 5.0])
    assert first.size >= 6 and np.all(first > 15.0), first


def test_cli_time_varying(tmp_path, identified):
    d = tmp_path / "recs"
    d.mkdir()
    sim = tv_sim.simulate(2.94, M=M, dM=DM, vaf=80.0, seed=7)
    tv_sim.write(d / "a.h5", sim, 2.94, M, PRESS)
    (d / "bad.h5").write_bytes(b"not hdf5")
    out = tmp_path / "out"
    p = cli("identify", str(d), "--time-varying", "--out", str(out), "--jobs", "1", timeout=300)
    assert "identified 1 of 2 records" in p.stdout
    assert "K_p " in p.stdout and " -> " in p.stdout and "centred at 37." in p.stdout
    assert "bad.h5" in p.stderr and "Traceback" not in p.stderr
    with (out / "roi_tv.csv").open(newline="") as f:
        rows = {Path(r["record"]).name: r for r in csv.DictReader(f)}
    assert rows["bad.h5"]["status"] == "error"
    assert abs(float(rows["a.h5"]["roi_start_s"]) - tv_sim.true_roi_start(sim, PRESS)) <= 2.0
    with (out / "identification_tv.csv").open(newline="") as f:
        tv = list(csv.DictReader(f))
    assert {r["record"] for r in tv} == {str(d / "a.h5")}
    assert (out / "tv_a.png").stat().st_size > 10_000


def test_cli_no_record_identified(tmp_path):
    bad = tmp_path / "bad.h5"
    bad.write_bytes(b"not hdf5")
    p = cli("identify", str(bad), "--time-varying", "--out", str(tmp_path / "o"), check=False)
    assert p.returncode == 2
    assert "no record could be identified" in p.stderr and "Traceback" not in p.stderr


def test_first_crossover_matches_the_scalar_one():
    Kc = np.array([15.0, 2.0, 2.0, 15.0, 8.0])
    wb = np.array([20.0, 0.2, 0.2, 20.0, 5.0])
    Kp = np.array([2.96, 2.96, 0.9, 4.0, 1e-4])
    Ke = np.array([0.592, 0.592, 0.9, 0.4, 0.0])
    wc, pm = first_crossover(Kc, wb, Kp, Ke, 0.24, 12.37, 0.36)
    for i in range(4):
        w0, p0 = model_crossover(Kp[i], Ke[i] / Kp[i], 0.24, 12.37, 0.36, Kc[i], wb[i])
        assert wc[i] == pytest.approx(w0, rel=1e-9) and pm[i] == pytest.approx(p0, abs=1e-6)
    assert np.isnan(wc[4]) and np.isnan(pm[4])  # |H_OL| < 1 everywhere: no crossover


@pytest.mark.slow
def test_bias_and_spread_over_seeds(tmp_path):
    # over 10 seeds per case: the after level is unbiased within 10 % wherever 10 seeds can
    # resolve that (the bound's sd / sqrt(10) <= 5 %), else within 2.5 standard errors of
    # the mean; its spread is at most 1.5 times the Cramer-Rao bound (efficient), and its
    # reported standard error says how far it scatters (mean z^2 near 1)
    from concurrent.futures import ProcessPoolExecutor

    work = [(G, vaf, s, str(tmp_path)) for G in (0.5, 2.94, 100.0) for vaf in (95.0, 80.0)
            for s in range(1, 11)]  # fmt: skip
    with ProcessPoolExecutor(2) as pool:
        rows = list(pool.map(tv_sim.known_answer, *zip(*work, strict=True)))
    assert all(r["ok"] for r in rows), [r for r in rows if not r["ok"]]
    for G in (0.5, 2.94, 100.0):
        for vaf in (95.0, 80.0):
            rs = [r for r in rows if r["G"] == G and r["vaf"] == vaf]
            err = np.array([r["after"] for r in rs])
            bound = float(np.median([r["crb"] for r in rs]))
            z2 = np.mean((err / np.array([r["after_se"] for r in rs])) ** 2)
            mean, sd, n = err.mean(), err.std(ddof=1), err.size
            tol = 10.0 if bound / math.sqrt(n) <= 5.0 else 2.5 * sd / math.sqrt(n)
            assert abs(mean) <= tol, (G, vaf, mean, sd, tol)
            assert sd <= 1.5 * bound, (G, vaf, sd, bound)
            assert 0.4 <= z2 <= 2.0, (G, vaf, z2)
            before = np.array([r["before"] for r in rs])
            assert abs(before.mean()) <= 5.0, (G, vaf, before)
