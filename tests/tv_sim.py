"""Records of a known time-varying pilot, simulated independently of the application.

A plain discrete closed loop at 1 kHz (semi-implicit Euler), sampled at 100 Hz:
``e = f_t - y``; the pilot ``u = NMS[K_p(t) e(t - tau_e) + K_e(t) e'(t - tau_e)] + n``;
the CE ``y'' = -w_b(t) y' + K_c(t) u``. ``K_p`` and ``K_e = K_p tau_L`` each move on their own
sigmoid (centre ``M_p``, rate ``G_p``), the CE on the sigmoid ``(G, M)``. The loop is linear
in ``(f_t, n)``, so forcing and remnant are simulated separately and the remnant is scaled to
give the wanted VAF (``1 - var(u_n) / var(u)`` over the measurement). The true phase margin
is computed here on a dense frequency grid (at the first gain crossover).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from app.record.hdf5 import write_record

N_T = (2, 5, 9, 13, 19, 27, 39, 51, 67, 83)
A_T_RAD = (2.905e-2, 1.916e-2, 1.020e-2, 6.032e-3, 3.356e-3, 1.983e-3, 1.230e-3, 9.331e-4,
           7.541e-4, 6.674e-4)  # fmt: skip
PHASES_R1 = (2.8410, 3.3190, 0.7180, 0.7680, 2.9250, 5.1450, 2.0850, 0.3830, 0.7630, 3.2470)

DYN1 = (15.0, 20.0)
DYN2 = (2.0, 0.2)
#: pilot (K_p, K_e) before and after; tau_e, w_nm, zeta_nm constant
PILOT1 = (2.96, 2.96 * 0.20)
PILOT2 = (0.9, 0.9 * 1.0)
TAU_E, W_NM, Z_NM = 0.24, 12.37, 0.36


def sig(t: np.ndarray, G: float, M: float) -> np.ndarray:
    if G == 0.0:
        return np.zeros_like(t)
    return 1.0 / (1.0 + np.exp(-np.clip(G * (t - M), -500, 500)))


def truth(t: np.ndarray, G: float, M: float, dM: float) -> dict[str, np.ndarray]:
    """CE and pilot parameters along ``t`` (pilot rate = CE rate, centre ``M + dM``)."""
    s = sig(t, G, M)
    sp = sig(t, G, M + dM)
    return {
        "Kc": DYN1[0] + (DYN2[0] - DYN1[0]) * s,
        "wb": DYN1[1] + (DYN2[1] - DYN1[1]) * s,
        "Kp": PILOT1[0] + (PILOT2[0] - PILOT1[0]) * sp,
        "Ke": PILOT1[1] + (PILOT2[1] - PILOT1[1]) * sp,
    }


def true_phase_margin(Kc, wb, Kp, Ke) -> np.ndarray:
    """Phase margin [deg] at the first gain crossover of the frozen open loop (dense grid)."""
    w = np.logspace(-2, 2.5, 6000)
    s = 1j * w
    out = np.empty(np.size(Kc))
    for i, (kc, b, kp, ke) in enumerate(zip(Kc, wb, Kp, Ke, strict=True)):
        h = (kp + ke * s) * W_NM**2 / (s * s + 2 * Z_NM * W_NM * s + W_NM**2)
        h = h * kc / (s * (s + b))
        lm = np.log(np.abs(h))
        ph = np.unwrap(np.angle(h * np.exp(-s * TAU_E)))
        # the unwrapped phase starts near -90 deg (the integrator)
        ph = ph - 2 * np.pi * np.round((ph[0] + np.pi / 2) / (2 * np.pi))
        idx = np.flatnonzero((lm[:-1] >= 0) & (lm[1:] < 0))
        out[i] = 180 + math.degrees(ph[idx[0]]) if idx.size else math.nan
    return out


def simulate(
    G: float, M: float = 35.0, dM: float = 1.0, vaf: float = 100.0, seed: int = 1,
    run_in_s: float = 10.0, end_s: float = 50.0, constant: bool = False,
    tau_e_after: float = TAU_E,
) -> dict[str, np.ndarray]:  # fmt: skip
    """``t, ft, e, u, y, Kc, wb`` at 100 Hz and the truth at those samples.

    ``tau_e_after``: the delay after the change (it moves on the pilot's sigmoid, as the
    seed's VAR rules have it: longer for DYN2); the truth then has ``tau_e`` too.
    """
    fine = 10
    dt = 0.01 / fine
    n = round((run_in_s + end_s) / dt)
    t = -run_in_s + np.arange(n) * dt
    w = np.array(N_T) * 2 * math.pi / 30.0
    amp = np.degrees(np.array(A_T_RAD))
    fade = 0.5 - 0.5 * np.cos(np.pi * np.clip((t - t[0]) / 2.0, 0, 1))
    ph = w[:, None] * t[None, :] + np.array(PHASES_R1)[:, None]
    ft = fade * (amp[:, None] * np.sin(ph)).sum(0)
    tr = truth(t, 0.0 if constant else G, M, dM)
    if constant:
        tr["Kc"][:] = DYN1[0]
        tr["wb"][:] = DYN1[1]
    rng = np.random.default_rng(seed)
    white = rng.standard_normal(n // fine + 1)
    nz = np.repeat(white, fine)[:n]
    # remnant: white noise through 1 / (0.1 s + 1)^2 (discrete)
    a = math.exp(-dt / 0.1)
    n1 = np.zeros(n)
    n2 = np.zeros(n)
    for k in range(1, n):
        n1[k] = a * n1[k - 1] + (1 - a) * nz[k]
        n2[k] = a * n2[k - 1] + (1 - a) * n1[k]

    tau_t = TAU_E + (tau_e_after - TAU_E) * sig(t, 0.0 if constant else G, M + dM)
    delays = np.round(tau_t / dt).astype(int)

    def loop(f: np.ndarray, rem: np.ndarray) -> dict[str, np.ndarray]:
        e = np.zeros(n)
        ed = np.zeros(n)
        u = np.zeros(n)
        y = np.zeros(n)
        x = v = 0.0  # NMS state
        yy = yd = 0.0  # CE state
        fd = np.gradient(f, dt)
        Kp, Ke, Kc, wb = tr["Kp"], tr["Ke"], tr["Kc"], tr["wb"]
        for k in range(n):
            e[k] = f[k] - yy
            ed[k] = fd[k] - yd
            j = k - delays[k]
            inp = Kp[k] * e[j] + Ke[k] * ed[j] if j >= 0 else 0.0
            v += dt * (W_NM**2 * (inp - x) - 2 * Z_NM * W_NM * v)
            x += dt * v
            u[k] = x + rem[k]
            yd += dt * (-wb[k] * yd + Kc[k] * u[k])
            yy += dt * yd
            y[k] = yy
        return {"e": e, "u": u, "y": y}

    zero = np.zeros(n)
    of = loop(ft, zero)
    on = loop(zero, n2)
    meas = t >= 0
    if vaf < 100.0:
        pn = 1.0 - vaf / 100.0
        # var(s u_n) = pn var(u): the two parts are independent
        scale = math.sqrt(pn / (1 - pn) * np.var(of["u"][meas]) / np.var(on["u"][meas]))
    else:
        scale = 0.0
    out = {k: of[k] + scale * on[k] for k in of}
    sl = slice(0, n, fine)
    res = {k: v[sl] for k, v in out.items()}
    res["n"] = scale * n2[sl]  # the remnant added to u (for the Cramer-Rao bound)
    res.update(t=np.round(t[sl], 6), ft=ft[sl], **{k: v[sl] for k, v in tr.items()})
    res["tau_e"] = tau_t[sl]
    return res


def write(
    path: Path, sim: dict[str, np.ndarray], G: float, M: float, press_t: float, **over: object
) -> Path:
    """As a run record, with the project's record writer (``over``: attributes to change)."""
    n = sim["t"].size
    data = {
        "t": sim["t"],
        "ft": sim["ft"],
        "u": sim["u"],
        "y": sim["y"],
        "e": sim["e"],
        "Kc": sim["Kc"],
        "wb": sim["wb"],
        "button": np.zeros(n, np.uint8),
        "events/button_press_t": [press_t] if math.isfinite(press_t) else [],
    }
    attrs = {
        "participant": "S01",
        "display": "compensatory",
        "case": "C12",
        "G": G,
        "realization": 1,
        "run_in_s": 10.0,
        "M_s": M,
        "rate_hz": 100,
        "run_index": 1,
        "session": "",
        "training": False,
        "complete": True,
        "valid": True,
        "rmse_deg": float(np.sqrt(np.mean(sim["e"] ** 2))),
        "config_yaml": "",
        "software_version": "test",
        "start_time_utc": "2026-01-01T00:00:00+00:00",
        **over,
    }
    return write_record(path, attrs, data)


def true_roi_start(sim: dict[str, np.ndarray], press_t: float, limit_deg: float = 15.0) -> float:
    """First time (0.05 s grid) the true phase margin is at most the limit, before the press."""
    sl = slice(0, sim["t"].size, 5)
    t = sim["t"][sl]
    pm = true_phase_margin(sim["Kc"][sl], sim["wb"][sl], sim["Kp"][sl], sim["Ke"][sl])
    low = np.flatnonzero((pm <= limit_deg) & (t <= press_t))
    return float(t[low[0]]) if low.size else math.nan


def half_change_time(t: np.ndarray, kp: np.ndarray) -> tuple[float, float, float]:
    """``(before, after, centre)`` of a sigmoid least-squares fitted to ``K_p(t)`` estimates."""
    from scipy.optimize import curve_fit

    def f(t, a, b, c, r):
        return a + (b - a) / (1 + np.exp(-np.clip(r * (t - c), -50, 50)))

    m = np.isfinite(kp)
    p, _ = curve_fit(f, t[m], kp[m], p0=[3.0, 1.0, 35.0, 1.0], maxfev=5000)
    return float(p[0]), float(p[1]), float(p[2])


def metrics(result, sim: dict[str, np.ndarray]) -> dict[str, float]:
    """Known-answer errors of one time-varying identification (``TVResult``)."""
    t = np.array([r["t_s"] for r in result.rows])
    kp = np.array([r["K_p"] for r in result.rows])
    true_kp = np.interp(t, sim["t"], sim["Kp"])
    pre = (t >= 5) & (t <= 25)
    post = t >= 44
    try:
        centre = half_change_time(t, kp)[2]
    except RuntimeError:  # no sigmoid in the estimates (a constant pilot)
        centre = math.nan
    # the levels of the transition fit: the pilot's gain before and the one it ends at
    steady = (sim["t"] >= 0) & (sim["t"] < 30)
    return {
        "before_rel": float(np.median(kp[pre]) / np.median(true_kp[pre]) - 1),
        "after_rel": float(result.roi["Kp_after"] / sim["Kp"][-1] - 1),
        "after_se_rel": float(result.roi["Kp_after_se"] / sim["Kp"][-1]),
        "after_rel_sliding": float(np.median(kp[post]) / np.median(true_kp[post]) - 1),
        "before_level_rel": float(result.roi["Kp_before"] / np.median(sim["Kp"][steady]) - 1),
        "after_from_s": float(result.roi["after_from_s"]),
        "transition": float(result.roi["transition"]),
        "centre_s": centre,
        "roi_start_s": float(result.roi["roi_start_s"]),
        "window_s": float(result.rows[0]["window_s"]),
        "kp_se_median": float(np.median([r["K_p_se"] for r in result.rows])),
    }


def cramer_rao_after(sim: dict[str, np.ndarray], G: float, M: float, dM: float) -> float:
    """Cramer-Rao bound on ``sd(K_p after) / K_p after`` for one simulated record.

    The model is the transition fit's (four levels, the pilot's centre and rate, ``tau_e,
    w_nm, zeta_nm``), evaluated at the truth; the remnant's spectrum is the true one (an
    AR(12) fitted to the remnant actually added, ``sim["n"]``); the information is that of
    the prediction errors given the measured error (the direct approach in closed loop).
    Written here with scipy's FOH discretisation, independently of the application.
    """
    from scipy.signal import cont2discrete, lfilter

    fs = 100.0
    t, e = sim["t"], sim["e"]
    ed = np.gradient(e, 1 / fs)
    meas = t >= 0

    def model(th: np.ndarray) -> np.ndarray:
        kp0, kp1, ke0, ke1, c, lr, tau, w, z = th
        d = tau * fs
        k, f = int(d), d - int(d)
        s = 1 / (1 + np.exp(-np.clip(math.exp(lr) * (t - c), -500, 500)))

        def delay(x: np.ndarray) -> np.ndarray:
            out = np.zeros_like(x)
            out[k:] = (1 - f) * x[: x.size - k]
            out[k + 1 :] += f * x[: x.size - k - 1]
            return out

        inp = (kp0 + (kp1 - kp0) * s) * delay(e) + (ke0 + (ke1 - ke0) * s) * delay(ed)
        num, den, _ = cont2discrete(([w * w], [1, 2 * z * w, w * w]), 1 / fs, method="foh")
        return lfilter(np.ravel(num), den, inp)[meas]

    th = np.array([PILOT1[0], PILOT2[0], PILOT1[1], PILOT2[1], M + dM,
                   math.log(G), TAU_E, W_NM, Z_NM])  # fmt: skip
    noise = sim["n"][meas]
    p = 12
    lags = np.column_stack([noise[p - j - 1 : noise.size - j - 1] for j in range(p)])
    a = np.linalg.lstsq(lags, noise[p:], rcond=None)[0]
    A = np.concatenate(([1.0], -a))
    s2 = float(np.var(lfilter(A, [1.0], noise)[p:]))
    cols = []
    for i in range(th.size):
        h = 1e-5 * max(abs(th[i]), 1e-2)
        up, dn = th.copy(), th.copy()
        up[i] += h
        dn[i] -= h
        cols.append(lfilter(A, [1.0], (model(up) - model(dn)) / (2 * h))[p:])
    J = np.column_stack(cols)
    cov = np.linalg.inv(J.T @ J / s2)
    return float(math.sqrt(cov[1, 1]) / PILOT2[0])


def known_answer(
    G: float, vaf: float, seed: int, folder: str | Path, tau_e_after: float = TAU_E
) -> dict[str, float]:
    """One known-answer run of ``identify --time-varying``: simulate, write, identify, score.

    The tests' design (``M = 35 s``, the pilot's centre 2 s later, press at 42 s); errors of
    the half-change time [s], ``K_p`` before (sliding windows) and after (the transition
    fit) [%], the after level's standard error and Cramer-Rao bound [%], and the data ROI
    start against the true one [s]; whether BIC let the delay move and the delay after.
    """
    from app.identify.timevarying import TVOptions, identify_record_tv

    M, dM, press = 35.0, 2.0, 42.0
    sim = simulate(G, M=M, dM=dM, vaf=vaf, seed=seed, tau_e_after=tau_e_after)
    name = f"g{G:g}_v{vaf:g}_s{seed}_d{tau_e_after:g}.h5"
    path = write(Path(folder) / name, sim, G, M, press)
    res = identify_record_tv(path, TVOptions())
    if not res.ok:
        return {"G": G, "vaf": vaf, "ok": 0.0}
    m = metrics(res, sim)
    true_roi = true_roi_start(sim, press)
    return {
        "G": G,
        "vaf": vaf,
        "ok": 1.0,
        "dcentre": m["centre_s"] - (M + dM),
        "before": m["before_rel"] * 100,
        "after": m["after_rel"] * 100,
        "after_se": m["after_se_rel"] * 100,
        # the bound is the shared-delay model's
        "crb": cramer_rao_after(sim, G, M, dM) * 100
        if vaf < 100 and tau_e_after == TAU_E
        else math.nan,
        "after_sliding": m["after_rel_sliding"] * 100,
        "dhalf": float(res.roi["t_half_s"]) - (M + dM),
        "droi": m["roi_start_s"] - true_roi,
        "roi_both_none": float(math.isnan(true_roi) and math.isnan(m["roi_start_s"])),
        "window": m["window_s"],
        "delay_changes": float(res.roi["delay_changes"]),
        "tau_after": float(res.roi["tau_e_after_s"]),
    }
