"""Known-answer tests: closed-loop records simulated with known pilot parameters and remnant
(independently of app.identify: scipy.signal on the continuous loop with a Pade delay, see
identify_sim.py), written as real HDF5 records, identified back.

Stated tolerances (the spread measured over 20 seeds is in the README):
- P_n 0: every parameter within 0.5 %, tau_e within 1 ms, VAF > 99 %, the describing
  function within 1 % / 1 deg of H_p(j w_k), the margins within 2 % / 2 deg.
- P_n 10 %: mean over 10 records K_p within 5 %, tau_e within 10 ms; every record K_p within
  12 %, tau_e within 25 ms; the fit's VAF at least that of the true parameters.
- P_n 20 %: mean K_p within 7.5 %, tau_e within 15 ms; every record K_p within 18 %, tau_e
  within 35 ms.
"""

from __future__ import annotations

import numpy as np
import pytest
from identify_sim import simulate_closed_loop, write_sim_record

from app.identify.record import IdentifyOptions, identify_record
from app.pilot.model import PilotParams, crossover_and_margin, pilot_response

COMP = (2.96, 0.20, 0.24, 12.37, 0.36)  # the seed's compensatory means (Appendix E)
PURS = (3.31, 0.15, 0.23, 12.24, 0.28)  # pursuit
COLS = ("K_p", "tau_L_s", "tau_e_s", "w_nm_rad_s", "zeta_nm")


def _identify(tmp_path, params, P_n, seed):
    sim = simulate_closed_loop(params, P_n=P_n, seed=seed)
    path = write_sim_record(tmp_path / f"sim_{P_n}_{seed}.h5", sim)
    (res,) = identify_record(path, IdentifyOptions())
    win = (sim["t"] >= 0) & (sim["t"] < 30)
    vaf_true = (1 - np.var(sim["n"][win]) / np.var(sim["u"][win])) * 100
    return res, vaf_true


@pytest.mark.parametrize("params", [COMP, PURS], ids=["compensatory", "pursuit"])
def test_no_remnant_is_identified_exactly(tmp_path, params):
    res, _ = _identify(tmp_path, params, 0.0, 1)
    r = res.row
    assert r["status"] == "ok", r["message"]
    got = np.array([r[c] for c in COLS])
    np.testing.assert_allclose(got, params, rtol=5e-3)
    assert abs(r["tau_e_s"] - params[2]) < 1e-3
    assert r["vaf_pct"] > 99.0
    # non-parametric: the describing function is the pilot's frequency response
    true_hp = pilot_response(res.omega, PilotParams(*params))
    np.testing.assert_allclose(np.abs(res.Hp), np.abs(true_hp), rtol=0.01)
    dphase = np.degrees(np.angle(res.Hp / true_hp))
    assert np.max(np.abs(dphase)) < 1.0
    wc, pm = crossover_and_margin(PilotParams(*params), 15.0, 20.0)
    assert r["wc_rad_s"] == pytest.approx(wc, rel=0.005)
    assert r["phim_deg"] == pytest.approx(pm, abs=0.5)
    # interpolation between forcing frequencies: looser
    assert r["wc_np_rad_s"] == pytest.approx(wc, rel=0.02)
    assert r["phim_np_deg"] == pytest.approx(pm, abs=2.0)


@pytest.mark.parametrize(
    ("P_n", "mean_kp", "mean_tau", "each_kp", "each_tau"),
    [(0.10, 0.05, 0.010, 0.12, 0.025), (0.20, 0.075, 0.015, 0.18, 0.035)],
)
def test_remnant_is_identified_within_tolerances(
    tmp_path, P_n, mean_kp, mean_tau, each_kp, each_tau
):
    kp, tau, ses, spread = [], [], [], []
    for seed in range(1, 11):
        res, vaf_true = _identify(tmp_path, COMP, P_n, seed)
        r = res.row
        assert r["status"] == "ok", r["message"]
        assert abs(r["K_p"] / COMP[0] - 1) < each_kp, (seed, r["K_p"])
        assert abs(r["tau_e_s"] - COMP[2]) < each_tau, (seed, r["tau_e_s"])
        # least squares: the fit explains at least as much as the true parameters do
        assert r["vaf_pct"] >= vaf_true - 0.05
        assert r["vaf_pct"] < vaf_true + 3.0
        kp.append(r["K_p"])
        tau.append(r["tau_e_s"])
        ses.append(r["K_p_se"])
        spread.append(r["K_p"])
    assert abs(np.mean(kp) / COMP[0] - 1) < mean_kp
    assert abs(np.mean(tau) - COMP[2]) < mean_tau
    # the Newey-West standard errors describe the real spread (within a factor of 2.5)
    ratio = np.std(spread, ddof=1) / np.mean(ses)
    assert 0.4 < ratio < 2.5, ratio
