"""The Monte-Carlo study: definition against the seed, kernel golden checks, reductions."""

from __future__ import annotations

import dataclasses
import math

import control
import numpy as np
import pytest
from scipy.linalg import expm
from scipy.signal import cont2discrete

from app.dynamics.controlled_element import ControlledElement
from app.pilot.model import remnant_gain, var_pilot
from app.pilot.simulated import SimulatedPilot
from app.pilot.transition import pilot_elements, pilot_state_space
from app.simulate.chunk import fdomain_case, run_chunk
from app.simulate.expm import expm_batch
from app.simulate.kernel import simulate_batch
from app.simulate.loop import FCase, fcase, fdomain_margins, loop_coefficients, var_pilots
from app.simulate.outputs import fig9
from app.simulate.readings import Reading, distance, readings_table, seed_inconsistency
from app.simulate.reduce import Sweep, accuracy_by_fcase, best_n, categories, fcase_best, table5
from app.simulate.runner import plan_chunks
from app.simulate.study import MC_REALIZATION_PHASES, Study, case_table, select_cases

SEED = Study()


# --- the study definition is the seed's -------------------------------------------------


def test_grid_sizes_are_the_seeds_300_and_120000() -> None:
    assert SEED.n_fcases == 300
    assert SEED.n_cases == 120_000
    assert SEED.per_fcase == 400
    assert SEED.n_steps == 12_001  # 120 s at 0.01 s, both ends


def test_values_from_the_seed_text() -> None:
    # Section II.A.1, Table 1, Table 3, Section II.C.1, II.D.2
    assert SEED.dyn1 == (90.0, 20.0) and SEED.dyn2 == (30.0, 0.2)
    assert SEED.var1 == (3.17, 0.183) and SEED.var2 == (2.80, 0.323)
    assert (SEED.w_nm, SEED.z_nm) == (15.0, 0.7)
    assert SEED.G_ce == SEED.G_pilot == (0.5, 2.94, 5.88, 50.0, 100.0)
    assert SEED.kp_mult == (0.25, 0.5, 0.75, 1.0)
    assert SEED.dM == (0.0, 3.0, 6.0)
    assert SEED.P_n == (0.05, 0.10, 0.15, 0.20)
    assert (SEED.realizations, SEED.runs) == (10, 10)
    assert (SEED.duration_s, SEED.dt, SEED.run_in_s, SEED.M_ce) == (120.0, 0.01, 30.0, 75.0)
    assert SEED.tau_n == 0.06 and SEED.sigma_window == (30.0, 60.0)
    assert SEED.n_grid[0] == 2.0 and SEED.n_grid[-1] == 8.0 and len(SEED.n_grid) == 61
    # Table 4, a few entries by (phase k, realization)
    assert MC_REALIZATION_PHASES[1][0] == 2.8410 and MC_REALIZATION_PHASES[10][0] == 0.3979
    assert MC_REALIZATION_PHASES[2][1] == 4.9697 and MC_REALIZATION_PHASES[10][9] == 6.2330
    assert MC_REALIZATION_PHASES[7][4] == 6.2706 and MC_REALIZATION_PHASES[4][3] == 0.0782
    # realization 1 of Table 4 is Table 2's phase column
    assert MC_REALIZATION_PHASES[1] == (
        2.841, 3.319, 0.718, 0.768, 2.925, 5.145, 2.085, 0.383, 0.763, 3.247
    )  # fmt: skip


def test_case_numbering_and_run_major_subset() -> None:
    c = case_table(SEED, np.array([0, 1, 10, 399, 400, 119_999]))
    assert list(c["fcase_id"]) == [0, 0, 0, 0, 1, 299]
    assert list(c["run"]) == [1, 2, 1, 10, 1, 10]
    assert list(c["realization"]) == [1, 1, 2, 10, 1, 10]
    assert c["P_n"][0] == 0.05 and c["P_n"][3] == 0.20 and c["P_n"][5] == 0.20
    assert c["dM"][4] == 3.0 and c["G_ce"][5] == 100.0 and c["kp_mult"][5] == 1.0
    sub = select_cases(SEED, 12_000)
    assert sub.size == 12_000
    assert set(case_table(SEED, sub)["run"]) == {1}
    assert np.unique(sub // 400).size == 300


def test_subset_is_stratified_by_g_ce_across_the_grid() -> None:
    c = case_table(SEED, select_cases(SEED, 7))
    assert sorted(c["G_ce"].tolist()) == [0.5, 0.5, 2.94, 2.94, 5.88, 50.0, 100.0]
    c = case_table(SEED, select_cases(SEED, 30))
    for g in SEED.G_ce:
        mine = c["G_ce"] == g
        assert mine.sum() == 6
        # six different frequency-domain cases, every dM, several G_pilot and K_p multipliers
        assert np.unique(c["fcase_id"][mine]).size == 6
        assert set(c["dM"][mine]) == {0.0, 3.0, 6.0}
        assert np.unique(c["G_pilot"][mine]).size >= 4
        assert np.unique(c["kp_mult"][mine]).size >= 2
    sub = select_cases(SEED, 600)  # not all G_CE 0.5 any more
    assert np.bincount(case_table(SEED, sub)["fcase_id"] // 60).tolist() == [120] * 5
    # a prefix property: a larger subset holds every case of a smaller one
    assert np.isin(select_cases(SEED, 30), select_cases(SEED, 600)).all()
    assert np.array_equal(select_cases(SEED, None), np.arange(120_000))


def test_study_refuses_the_matrices_reading_without_the_pade_pilot() -> None:
    with pytest.raises(ValueError, match="pade2"):
        Study(tv_scheme="matrices", delay="exact")
    with pytest.raises(ValueError, match="tv_scheme"):
        Study(tv_scheme="both")
    assert Study(tv_scheme="matrices").tv_scheme == "matrices"


def test_chunks_never_span_a_frequency_domain_case() -> None:
    ids = select_cases(SEED, 1000)
    chunks = plan_chunks(SEED, ids, 7)
    assert np.array_equal(np.sort(np.concatenate(chunks)), ids)
    assert all(np.unique(c // 400).size == 1 and c.size <= 7 for c in chunks)


# --- kernel golden checks ---------------------------------------------------------------


def test_batched_expm_matches_scipy() -> None:
    rng = np.random.default_rng(3)
    M = rng.standard_normal((40, 5, 5)) * rng.uniform(0.01, 300.0, (40, 1, 1))
    M[:5] *= 1e-6  # no squaring at all
    got = expm_batch(M)
    for i in range(M.shape[0]):
        ref = expm(M[i])
        assert np.allclose(got[i], ref, rtol=1e-9, atol=1e-12 * np.abs(ref).max())


def _lti_study() -> Study:
    # The sigmoids centred far beyond the run: DYN1 throughout, time-invariant.
    return dataclasses.replace(SEED, M_ce=1e6, duration_s=20.0)


def test_kernel_matches_python_control_on_a_time_invariant_loop() -> None:
    st = _lti_study()
    fc = FCase(0, 0.5, 0.5, 1.0, 0.0)
    coef = loop_coefficients(st, fc)
    t = st.t
    f = st.forcing(3).values(t)
    w = np.random.default_rng(11).standard_normal(t.size) / math.sqrt(st.dt)
    E = simulate_batch(coef, f[:, None], w[:, None])[:, 0]

    # Independent loop: python-control blocks, ZOH-sampled, connected by signal names.
    p1 = var_pilot(90.0, 20.0, 3.17, 0.183)
    num, den = control.pade(0.183, 2)
    s = control.tf("s")
    Hp = p1.Kp * (p1.tau_L * s + 1) * control.tf(num, den) * 225.0 / (s**2 + 21.0 * s + 225.0)
    Hce = 90.0 / (s * (s + 20.0))
    Hn = 1.0 / (0.06 * s + 1) ** 2
    ff = st.forcing(1)
    Kn = remnant_gain(0.5, p1, 90.0, 20.0, ff.amp_deg, ff.omega_rad_s, 0.06, "pade2")
    assert coef.Kn[0] == pytest.approx(Kn, rel=1e-12)
    Pd = control.ss(control.sample_system(control.ss(Hp), st.dt, "zoh"), inputs="e", outputs="up")
    Cd = control.ss(control.sample_system(control.ss(Hce), st.dt, "zoh"), inputs="u", outputs="y")
    Rd = control.ss(
        control.sample_system(control.ss(Kn * Hn), st.dt, "zoh"), inputs="w", outputs="n"
    )
    sum_u = control.summing_junction(["up", "n"], "u", dt=st.dt)
    sum_e = control.summing_junction(["f", "-y"], "e", dt=st.dt)
    loop = control.interconnect([Pd, Cd, Rd, sum_u, sum_e], inputs=["f", "w"], outputs="e")
    ref = control.forced_response(loop, T=t, U=np.stack([f, w])).outputs
    assert np.max(np.abs(E - ref)) < 1e-8 * np.max(np.abs(ref))


def test_kernel_matches_the_applications_scalar_pilot_and_ce_with_exact_delay() -> None:
    st = dataclasses.replace(_lti_study(), delay="exact", ce_gain_on="input")
    fc = FCase(0, 0.5, 0.5, 0.75, 0.0)
    coef = loop_coefficients(st, fc)
    t = st.t
    f = st.forcing(2).values(t)
    seed = 5
    # SimulatedPilot draws blocks of unit normals from default_rng(seed), scaled by 1/sqrt(dt).
    w = np.random.default_rng(seed).standard_normal(t.size) / math.sqrt(st.dt)
    E = simulate_batch(coef, f[:, None], w[:, None])[:, 0]

    p1, p2 = var_pilots(st, 0.75)
    pilot = SimulatedPilot(p1, p2, coef.Kn[0], coef.Kn[0], 0.5, 1e6, False, st.dt, seed, 0.06, 1e9)
    ce = ControlledElement(st.dyn1, st.dyn2, 0.5, 1e6, gain_on="input")
    ref = np.empty(t.size)
    y = 0.0
    for k, tk in enumerate(t):
        e = f[k] - y
        ref[k] = e
        u = pilot.step(tk, e)
        y = ce.step(u, tk, st.dt)
    assert np.max(np.abs(E - ref)) < 1e-9 * np.max(np.abs(ref))


def test_kernel_follows_the_time_varying_elements_tick_by_tick() -> None:
    # A short run with both transitions inside: a per-tick scalar loop built from the
    # application's ControlledElement and scipy's cont2discrete of Eq. A.4 at every tick.
    st = dataclasses.replace(SEED, duration_s=6.0, M_ce=3.0)
    fc = FCase(0, 5.88, 2.94, 1.0, 0.5)
    coef = loop_coefficients(st, fc)
    t = st.t
    f = st.forcing(4).values(t)
    w = np.random.default_rng(2).standard_normal(t.size) / math.sqrt(st.dt)
    E = simulate_batch(coef, f[:, None], w[:, None])[:, 0]

    p1, p2 = var_pilots(st, 1.0)
    ff = st.forcing(1)
    kn = [
        remnant_gain(0.5, p, *d, ff.amp_deg, ff.omega_rad_s, 0.06, "pade2")
        for p, d in ((p1, st.dyn1), (p2, st.dyn2))
    ]
    ce = ControlledElement(st.dyn1, st.dyn2, fc.G_ce, st.M_ce, gain_on="output")
    Ar = np.array([[-1 / 0.06, 0.0], [1 / 0.06, -1 / 0.06]])
    rd = cont2discrete((Ar, np.array([[1 / 0.06], [0.0]]), np.eye(2), np.zeros((2, 1))), st.dt)
    xp = np.zeros(4)
    r = np.zeros(2)
    y = 0.0
    ref = np.empty(t.size)
    for k, tk in enumerate(t):
        el = pilot_elements(tk, p1, p2, fc.G_pilot, st.M_ce + fc.dM, kn[0], kn[1])
        A, B, C, D = pilot_state_space(el)
        Ad, Bd, *_ = cont2discrete((A, B, C, D), st.dt, method="zoh")
        e = f[k] - y
        ref[k] = e
        u = float(C[0] @ xp) + float(el.Kn) * r[1]
        xp = Ad @ xp + Bd[:, 0] * e
        r = rd[0] @ r + rd[1][:, 0] * w[k]
        y = ce.step(u, tk, st.dt)
    assert np.max(np.abs(E - ref)) < 1e-8 * np.max(np.abs(ref))


def test_kernel_follows_the_matrices_reading_tick_by_tick() -> None:
    # The second reading of Appendix A: each entry of A and C blended; a scalar loop with
    # scipy's ZOH of the blended matrices at every tick.
    st = dataclasses.replace(SEED, duration_s=6.0, M_ce=3.0, tv_scheme="matrices")
    fc = FCase(0, 5.88, 2.94, 0.5, 0.5)
    coef = loop_coefficients(st, fc)
    t = st.t
    f = st.forcing(4).values(t)
    w = np.zeros(t.size)
    E = simulate_batch(coef, f[:, None], w[:, None])[:, 0]
    p1, p2 = var_pilots(st, 0.5)
    mats = [pilot_state_space(pilot_elements(0.0, p, p, 0.0, 0.0)) for p in (p1, p2)]
    ce = ControlledElement(st.dyn1, st.dyn2, fc.G_ce, st.M_ce, gain_on="output")
    xp = np.zeros(4)
    y = 0.0
    ref = np.empty(t.size)
    for k, tk in enumerate(t):
        sp = 1.0 / (1.0 + math.exp(-fc.G_pilot * (tk - st.M_ce - fc.dM)))
        A, B, C, D = (m1 + (m2 - m1) * sp for m1, m2 in zip(*mats, strict=True))
        Ad, Bd, *_ = cont2discrete((A, B, C, D), st.dt, method="zoh")
        e = f[k] - y
        ref[k] = e
        u = float(C[0] @ xp)
        xp = Ad @ xp + Bd[:, 0] * e
        y = ce.step(u, tk, st.dt)
    assert np.max(np.abs(E - ref)) < 1e-8 * np.max(np.abs(ref))
    # and it is another loop than the first reading's
    other = loop_coefficients(dataclasses.replace(st, tv_scheme="parameters"), fc)
    assert not np.allclose(other.pilot_C, coef.pilot_C, rtol=1e-3)


# --- f-domain -----------------------------------------------------------------------------


def test_roi_starts_where_the_frozen_margin_first_reaches_15_deg() -> None:
    i = 4 * 60 + 59  # G_CE 100, G_pilot 100, K_p x 1, dM 6
    fd = fdomain_case(SEED, i)
    assert fd["has_roi"] and fd["roi_end"] == 81.0
    fc = fcase(SEED, i)
    a = fd["roi_start"]
    _, pm = fdomain_margins(SEED, fc, np.array([a - SEED.dt, a]))
    assert pm[0] > 15.0 >= pm[1]
    # python-control on the frozen-time system at the ROI start
    p1, p2 = var_pilots(SEED, 1.0)
    el = pilot_elements(a, p1, p2, 100.0, 81.0)
    A, B, C, D = pilot_state_space(el)
    w_ = 1.0 / (1.0 + math.exp(-100.0 * (a - 75.0)))
    Kc, wb = 90 + (30 - 90) * w_, 20 + (0.2 - 20) * w_
    s = control.tf("s")
    L = control.ss2tf(A, B, C, D) * Kc / (s * (s + wb))
    _, pm_ref, _, _ = control.margin(L)
    assert pm_ref == pytest.approx(pm[1], abs=1e-3) or pm_ref - 360 == pytest.approx(
        pm[1], abs=1e-3
    )
    # the lazy pilot keeps its margin: no ROI
    assert not fdomain_case(SEED, 0)["has_roi"]
    # the matrices reading: python-control on the blended Eq. A.4 at its own ROI start
    st = dataclasses.replace(SEED, tv_scheme="matrices")
    fd = fdomain_case(st, i)
    a = fd["roi_start"]
    _, pm = fdomain_margins(st, fc, np.array([a - st.dt, a]))
    assert pm[0] > 15.0 >= pm[1]
    sp = 1.0 / (1.0 + math.exp(-100.0 * (a - 81.0)))
    ends = [pilot_state_space(pilot_elements(0.0, p, p, 0.0, 0.0)) for p in (p1, p2)]
    A, B, C, D = (m1 + (m2 - m1) * sp for m1, m2 in zip(*ends, strict=True))
    w_ = 1.0 / (1.0 + math.exp(-100.0 * (a - 75.0)))
    Kc, wb = 90 + (30 - 90) * w_, 20 + (0.2 - 20) * w_
    L = control.ss2tf(A, B, C, D) * Kc / (s * (s + wb))
    pm_ref = control.margin(L)[1]
    assert pm_ref == pytest.approx(pm[1], abs=1e-3) or pm_ref - 360 == pytest.approx(
        pm[1], abs=1e-3
    )


# --- chunks are independent of the batch they run in --------------------------------------


def test_chunk_results_do_not_depend_on_the_chunking() -> None:
    st = dataclasses.replace(SEED, duration_s=70.0, M_ce=50.0)
    ids = np.arange(800 + 17, 800 + 23)
    whole = run_chunk(st, 9, ids, 50.5)
    parts = [run_chunk(st, 9, ids[:1], 50.5), run_chunk(st, 9, ids[1:3], 50.5)]
    parts.append(run_chunk(st, 9, ids[3:], 50.5))
    for key, v in whole.items():
        joined = np.concatenate([p[key] for p in parts])
        assert np.array_equal(v, joined, equal_nan=True), key
    other_seed = run_chunk(st, 10, ids, 50.5)
    assert not np.array_equal(whole["sigma_e"], other_seed["sigma_e"])


# --- reductions and sweep -------------------------------------------------------------------


def _cols(**kw: list[float]) -> dict[str, np.ndarray]:
    return {k: np.asarray(v) for k, v in kw.items()}


def test_categories_by_first_crossing() -> None:
    cols = _cols(
        e_pre_max=[3.0, 1.0, 1.0, 0.0],
        e_roi_max=[9.0, 5.0, 1.5, 0.0],
        e_all_max=[9.0, 5.0, 1.5, 4.0],
        has_roi=[1, 1, 1, 0],
    )
    grid = np.array([2.0, 3.0, 4.0, 6.0])
    cat = categories(cols, "e", grid, "dyn1")
    # codes: 0 TP, 1 TN, 2 FP, 3 FN
    assert cat[0].tolist() == [2, 0, 0, 0]  # crosses before the ROI at 2 sigma
    assert cat[1].tolist() == [0, 0, 0, 3]
    assert cat[2].tolist() == [3, 3, 3, 3]
    assert cat[3].tolist() == [2, 2, 1, 1]  # no ROI, scored as a DYN1 run
    assert categories(cols, "e", grid, "fn")[3].tolist() == [2, 2, 3, 3]
    assert categories(cols, "e", grid, "exclude")[3].tolist() == [-1] * 4


def test_mixed_rule_leaves_out_dm_0_and_scores_the_other_cases_without_roi_as_dyn1() -> None:
    cols = _cols(
        e_pre_max=[1.0, 0.0, 0.0],
        e_roi_max=[5.0, 0.0, 0.0],
        e_all_max=[5.0, 4.0, 4.0],
        has_roi=[1, 0, 0],
        dM=[6.0, 0.0, 3.0],
    )
    grid = np.array([2.0, 4.5])
    cat = categories(cols, "e", grid, "mixed")
    assert cat[0].tolist() == [0, 0]  # a ROI: scored as always
    assert cat[1].tolist() == [-1, -1]  # dM = 0: never a ROI, left out
    assert cat[2].tolist() == [2, 1]  # dM = 3 without a ROI: FP, then TN


def test_table5_and_best_n_from_hand_made_groups() -> None:
    # two f-cases of one G_CE, two cases each
    cols = _cols(
        fcase_id=[0, 0, 1, 1],
        G_ce=[0.5, 0.5, 0.5, 0.5],
        has_roi=[1, 1, 1, 1],
        e_pre_max=[2.5, 2.05, 3.55, 3.0],
        e_roi_max=[5.0, 5.0, 8.0, 8.0],
        e_all_max=[5.0, 5.0, 8.0, 8.0],
        de_pre_max=[0.0, 0.0, 0.0, 0.0],
        de_roi_max=[1.0, 1.0, 1.0, 1.0],
        de_all_max=[1.0, 1.0, 1.0, 1.0],
    )
    grid = np.round(np.arange(20, 81) / 10.0, 1)
    b = fcase_best(cols, "e", grid, "dyn1")
    # f-case 0: all TP from n = 2.5 to 4.9 -> first n 2.5; f-case 1: from 3.6 to 7.9
    assert b["accuracy_pct"].tolist() == [100.0, 100.0]
    assert b["trigger_n"].tolist() == [2.5, 3.6]
    rows = [r for r in table5(cols, grid, "dyn1", (0.5,)) if r["signal"] == "e"]
    assert rows[0]["accuracy_pct"] == 100.0 and rows[0]["trigger_n"] == pytest.approx(3.05)
    bn = next(r for r in best_n(cols, grid, "dyn1", (0.5,)) if r["signal"] == "e")
    assert bn["n"] == 3.6 and bn["accuracy_pct"] == 100.0
    de = next(r for r in table5(cols, grid, "dyn1", (0.5,)) if r["signal"] == "de")
    assert de["accuracy_pct"] == 0.0 and de["trigger_n"] == 2.0  # all FN: first n


@pytest.mark.parametrize("rule", ["dyn1", "fn", "exclude", "mixed"])
def test_accuracy_per_fcase_is_the_plain_count_in_any_row_order(rule: str) -> None:
    # 7 f-cases of unequal size, rows shuffled: each f-case's accuracy at each n is its
    # (TP + TN) / counted cases, counted one f-case at a time by a loop written here
    rng = np.random.default_rng(4)
    sizes = [3, 1, 5, 2, 4, 6, 2]
    fc = np.repeat(np.arange(len(sizes)) * 10 + 3, sizes)
    n = fc.size
    pre = rng.uniform(0, 5, n)
    pre[rng.random(n) < 0.2] = np.nan  # no scan before the ROI
    roi = rng.uniform(0, 8, n)
    cols = _cols(
        fcase_id=fc.tolist(),
        G_ce=np.where(fc < 40, 0.5, 100.0).tolist(),
        has_roi=(rng.random(n) < 0.6).tolist(),
        dM=rng.choice([0.0, 3.0], n).tolist(),
        e_pre_max=pre.tolist(),
        e_roi_max=roi.tolist(),
        e_all_max=np.fmax(pre, roi).tolist(),
    )
    order = rng.permutation(n)
    shuffled = {k: v[order] for k, v in cols.items()}
    grid = np.array([1.0, 2.5, 4.0, 6.0])
    ids, acc = accuracy_by_fcase(shuffled, "e", grid, rule)
    assert ids.tolist() == sorted(set(fc.tolist()))
    cat = categories(shuffled, "e", grid, rule)
    for row, f in enumerate(ids):
        mine = cat[shuffled["fcase_id"] == f]
        for j in range(grid.size):
            counted = [c for c in mine[:, j] if c >= 0]
            want = 100.0 * sum(c in (0, 1) for c in counted) / len(counted) if counted else None
            if want is None:
                assert np.isnan(acc[row, j])
            else:
                assert acc[row, j] == want
    # the sweep keeps what it computed, and gives the same as the functions
    sweep = Sweep(shuffled, grid)
    assert sweep.accuracy("e", rule) is sweep.accuracy("e", rule)
    assert np.array_equal(sweep.accuracy("e", rule), acc, equal_nan=True)
    assert sweep.g_of.tolist() == [0.5, 0.5, 0.5, 0.5, 100.0, 100.0, 100.0]


# --- Fig. 9 and the readings table ------------------------------------------------------------


def _fake_cases(study: Study) -> dict[str, np.ndarray]:
    ids = np.concatenate([np.arange(f * 400, f * 400 + 3) for f in range(0, study.n_fcases, 7)])
    c = case_table(study, ids)
    rng = np.random.default_rng(1)
    cols: dict[str, np.ndarray] = dict(c)
    cols["has_roi"] = c["dM"] > 0
    for sig in ("e", "de"):
        cols[f"{sig}_pre_max"] = rng.uniform(1.0, 4.0, ids.size)
        cols[f"{sig}_roi_max"] = cols[f"{sig}_pre_max"] + rng.uniform(0.0, 4.0, ids.size)
        cols[f"{sig}_all_max"] = cols[f"{sig}_roi_max"]
    return cols


@pytest.mark.parametrize("g_values", [(0.5, 2.94, 5.88, 50.0, 100.0), (0.5, 100.0), (7.0,)])
def test_fig9_panels_have_their_own_letters_for_any_number_of_g(g_values) -> None:
    import matplotlib.pyplot as plt

    st = dataclasses.replace(SEED, G_ce=g_values)
    fig = fig9(st, _fake_cases(st))
    try:
        titles = [ax.get_title() for ax in fig.axes]
        assert titles == ["(a) e(t)", "(b) de/dt", "(c) e(t)", "(d) de/dt"]
        assert [t.get_text() for t in fig.axes[2].get_xticklabels()] == [f"{g:g}" for g in g_values]
    finally:
        plt.close(fig)


def _reading(delta: float, rule: str = "exclude", scheme: str = "parameters") -> Reading:
    from app.simulate.outputs import SEED_G, SEED_TABLE5

    acc = {(s, g): SEED_TABLE5[s][i][0] + delta for s in ("e", "de") for i, g in enumerate(SEED_G)}
    return Reading(rule, scheme, acc, {k: 3.0 for k in acc})


def test_readings_distance_and_best() -> None:
    assert distance(_reading(0.0)) == (0.0, 0.0, 10)
    rms, mx, n = distance(_reading(-2.0))
    assert (rms, mx, n) == (pytest.approx(2.0), pytest.approx(2.0), 10)
    r = _reading(0.0)
    r.accuracy[("e", 100.0)] += 10.0
    assert distance(r)[0] == pytest.approx(np.sqrt(10.0))  # sqrt(100 / 10)
    assert distance(r, skip_g=(100.0,)) == (0.0, 0.0, 8)
    text = readings_table([_reading(3.0), _reading(1.0, "mixed")], ("exclude", "parameters"), 10)
    assert "Best reading: tn-rule `mixed`, tv-scheme `parameters`, RMS distance 1.00 pp" in text
    assert "against 3.00 pp for the default" in text
    assert "| `exclude` (default) | `parameters` | 70.25 |" in text


def test_the_seeds_g_100_column_contradicts_its_best_n() -> None:
    assert seed_inconsistency() == [
        "e(t) at G_CE 100: Table 5 93.88 % < best single n = 3.5 at 94.38 %",
        "de/dt at G_CE 100: Table 5 63.57 % < best single n = 8.0 at 70.89 %",
    ]
