"""Time-varying identification of the pilot of Eq. 3 along a run: a sliding-window fit.

Method (why this one, see docs/identify_tv.md): the forcing multisine's period is 30 s, so
describing functions (whole periods) cannot resolve a change that takes a second or two. The
time-domain output-error model of `app.identify.fit` can be fitted over any window, and with
``tau_e``, ``w_nm`` and ``zeta_nm`` held at the record's steady-state (pre-change) estimate it
is *linear* in the remaining two parameters:

``u_hat(t) = K_p x_d(t) + K_e x_d'(t)``, ``K_e = K_p tau_L``,

where ``x_d, x_d'`` are the measured error through the neuromuscular filter (and its
derivative), delayed by ``tau_e``, computed once over the whole record (so every window starts
in the state the measured history gives it, no warm-up per window). Each window is then an
ordinary least-squares fit of two coefficients, solved in closed form from running sums: a
whole record costs milliseconds beyond the one steady-state fit. The time-invariant parameters
are fixed because a window of a few seconds cannot separate a delay from a lead (their effects
on ``u`` are nearly collinear there); the seed keeps ``w_nm, zeta_nm`` constant across the
change and the delay moves little.

Standard errors are Newey-West (Bartlett lag ``se_lag_s``) on the window's residuals, as in
the time-invariant fit; ``tau_L``, ``w_c`` and ``phi_m`` get theirs by the delta method.

Window length (the variance / time-resolution trade-off) is chosen per record by a stated
rule, not by hand: the shortest of ``window_candidates_s`` whose median relative standard
error of ``K_p`` over the steps is at most ``max_rel_se``.

The levels before and after the change (roi_tv.csv) come from `app.identify.transition`, one
fit over the whole run; when it finds that the pilot's delay moved with its gains, the
windows are computed again on that moving delay.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy.signal import lfilter

from app.dynamics.sigmoid import sigmoid_weight
from app.errors import UserError
from app.identify.fit import _delay, _filter_coeffs
from app.identify.record import IdentifyOptions, Window, identify_record
from app.identify.transition import TransitionOptions, fit_transition
from app.record.hdf5 import read_record

__all__ = [
    "LEVEL_COLUMNS",
    "TV_COLUMNS",
    "TVOptions",
    "TVResult",
    "first_crossover",
    "identify_record_tv",
    "levels",
    "sliding_fit",
]

_PARAMS = ("K_p", "tau_L_s", "tau_e_s", "w_nm_rad_s", "zeta_nm", "wc_rad_s", "phim_deg")

#: the level columns of roi_tv.csv (`levels`)
LEVEL_COLUMNS: tuple[str, ...] = (
    "Kp_before",
    "Kp_before_se",
    "Ke_before",
    "Kp_after",
    "Kp_after_se",
    "Ke_after",
    "t_half_s",
    "after_from_s",
    "transition",
    "Ke_before_se",
    "Ke_after_se",
    "t_half_se_s",
    "rate_per_s",
    "tau_e_before_s",
    "tau_e_before_se_s",
    "tau_e_after_s",
    "tau_e_after_se_s",
    "delay_changes",
    "noise_ar_order",
    "dbic",
)

#: columns of identification_tv.csv
TV_COLUMNS: tuple[str, ...] = (
    "record",
    "t_s",
    *_PARAMS,
    *(f"{p}_se" for p in _PARAMS),
    "K_e",
    "K_e_se",
    "Kc",
    "wb",
    "window_s",
    "vaf_pct",
)


@dataclass(frozen=True)
class TVOptions:
    """Options of the time-varying identification.

    Attributes
    ----------
    step_s : float
        Time step of the estimates [s] (window centres).
    window_candidates_s : tuple of float
        Window lengths tried [s], shortest first.
    max_rel_se : float
        Window criterion: the shortest candidate whose median ``se(K_p) / K_p`` is at most this.
    se_lag_s : float
        Bartlett lag of the Newey-West standard errors [s].
    steady : Window
        The pre-change part in which ``tau_e, w_nm, zeta_nm`` are fitted (the seed's DYN1 part).
    limit_deg : float
        Reduced-stability limit of the data ROI [deg].
    base : IdentifyOptions
        The steady-state fit's options (bounds, starts, iterations).
    transition : TransitionOptions
        The levels before and after the change (`app.identify.transition`).
    """

    step_s: float = 0.5
    window_candidates_s: tuple[float, ...] = (2.0, 3.0, 4.0)
    max_rel_se: float = 0.10
    se_lag_s: float = 0.5
    steady: Window = field(default_factory=lambda: Window(0.0, 30.0))
    limit_deg: float = 15.0
    base: IdentifyOptions = field(default_factory=IdentifyOptions)
    transition: TransitionOptions = field(default_factory=TransitionOptions)


@dataclass(frozen=True)
class TVResult:
    """One record's time-varying identification.

    Attributes
    ----------
    record : str
    ok : bool
    message : str
        Why not identified (empty when ``ok``).
    rows : list of dict
        identification_tv.csv rows.
    roi : dict
        roi_tv.csv row.
    G, M_s, press_t : float
        The record's CE sigmoid rate and centre, and the first button press (nan if none).
    """

    record: str
    ok: bool
    message: str
    rows: list[dict[str, Any]]
    roi: dict[str, Any]
    G: float = math.nan
    M_s: float = math.nan
    press_t: float = math.nan


def sliding_fit(
    r1: np.ndarray,
    r2: np.ndarray,
    u: np.ndarray,
    centres: np.ndarray,
    half: int,
    lag: int,
    weights: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Least squares ``u ~ a r1 + b r2`` in windows ``[c - half, c + half)`` around samples.

    Parameters
    ----------
    r1, r2, u : ndarray
        Regressors and output, same length.
    centres : ndarray of int
        Window centres (sample indices); each window must lie inside the arrays.
    half : int
        Half window [samples].
    lag : int
        Newey-West lag [samples] (0: white residuals).
    weights : ndarray, optional
        Sample weights of a weighted least squares (default equal).

    Returns
    -------
    coef : ndarray, shape (n, 2)
    cov : ndarray, shape (n, 2, 2)
        Covariance of ``coef`` (Newey-West sandwich).
    vaf : ndarray, shape (n,)
        Variance accounted for in the window [%].
    """
    n = centres.size
    coef = np.full((n, 2), math.nan)
    cov = np.full((n, 2, 2), math.nan)
    vaf = np.full(n, math.nan)
    for k, c in enumerate(centres):
        sl = slice(int(c) - half, int(c) + half)
        X = np.column_stack((r1[sl], r2[sl]))
        y = u[sl]
        if weights is not None:
            sw = np.sqrt(weights[sl])
            X = X * sw[:, None]
            y = y * sw
        XtX = X.T @ X
        try:
            inv = np.linalg.inv(XtX)
        except np.linalg.LinAlgError:
            continue
        beta = inv @ (X.T @ y)
        res = y - X @ beta
        g = X * res[:, None]
        S = g.T @ g
        for j in range(1, min(lag, res.size - 1) + 1):
            G = g[j:].T @ g[:-j]
            S += (1.0 - j / (lag + 1.0)) * (G + G.T)
        coef[k] = beta
        cov[k] = inv @ S @ inv
        raw = u[sl] - np.column_stack((r1[sl], r2[sl])) @ beta
        vy = float(np.var(u[sl]))
        vaf[k] = (1.0 - float(np.var(raw)) / vy) * 100.0 if vy > 0 else math.nan
    return coef, cov, vaf


def _first_press(data: dict[str, np.ndarray]) -> float:
    press = np.asarray(data.get("events/button_press_t", []), dtype=float)
    press = press[np.isfinite(press)]
    return float(press[0]) if press.size else math.nan


def first_crossover(
    Kc: np.ndarray,
    wb: np.ndarray,
    Kp: np.ndarray,
    Ke: np.ndarray,
    tau_e: float | np.ndarray,
    w_nm: float,
    zeta: float,
    w_min: float = 1e-2,
    w_max: float = 1e3,
) -> tuple[np.ndarray, np.ndarray]:
    """First (lowest) gain crossover of Eq. 3 times ``K_c / (s (s + w_b))`` and its margin.

    Vectorised over the steps; the same definition as
    `app.identify.fourier.model_crossover` (why the first and not the smallest margin: a
    lightly damped neuromuscular peak can lift ``|H_OL|`` back above 1 near ``w_nm``, and the
    smallest margin would then jump by 100 deg or more from one step to the next). A log grid
    brackets the crossing, bisection in ``ln w`` refines it; the phase is summed from the
    factors (exactly unwrapped). ``tau_e`` is one delay or one per step.

    Returns
    -------
    w_c, phi_m_deg : ndarray
        nan where ``|H_OL|`` does not cross 1 in ``[w_min, w_max]``.
    """
    Kc, wb, Kp, Ke = (np.asarray(a, dtype=float)[:, None] for a in (Kc, wb, Kp, Ke))

    def logmag(w: np.ndarray) -> np.ndarray:
        s = 1j * w
        h = (Kp + Ke * s) * w_nm**2 / (s * s + 2 * zeta * w_nm * s + w_nm**2)
        with np.errstate(divide="ignore"):
            return np.log(np.abs(h * Kc / (s * (s + wb))))

    lg = np.linspace(math.log(w_min), math.log(w_max), 800)
    lm = logmag(np.exp(lg)[None, :])
    down = (lm[:, :-1] >= 0.0) & (lm[:, 1:] < 0.0)
    has = down.any(axis=1)
    k = np.argmax(down, axis=1)
    lo = lg[k].copy()
    hi = lg[np.minimum(k + 1, lg.size - 1)].copy()
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        above = logmag(np.exp(mid)[:, None])[:, 0] >= 0.0
        lo = np.where(above, mid, lo)
        hi = np.where(above, hi, mid)
    wc = np.exp(0.5 * (lo + hi))
    kp, ke = Kp[:, 0], Ke[:, 0]
    phase = (
        np.arctan2(ke * wc, kp)
        - wc * tau_e
        - np.arctan2(2 * zeta * w_nm * wc, w_nm**2 - wc**2)
        - math.pi / 2
        - np.arctan2(wc, wb[:, 0])
    )
    pm = 180.0 + np.degrees(phase)
    return np.where(has, wc, math.nan), np.where(has, pm, math.nan)


def _margins_with_se(
    Kc: np.ndarray,
    wb: np.ndarray,
    coef: np.ndarray,
    cov: np.ndarray,
    tau_e: float | np.ndarray,
    w_nm: float,
    zeta: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``w_c, phi_m`` of the identified pilot on the record's CE, with delta-method errors."""
    Kp = coef[:, 0]
    Ke = coef[:, 1]
    pos = Kp > 0

    def margins(kp: np.ndarray, ke: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        wc, pm = first_crossover(Kc, wb, np.where(pos, kp, 1.0), ke, tau_e, w_nm, zeta)
        return np.where(pos, wc, math.nan), np.where(pos, pm, math.nan)

    wc, pm = margins(Kp, Ke)
    h1 = 1e-4 * np.maximum(np.abs(Kp), 1e-6)
    h2 = 1e-4 * np.maximum(np.abs(Ke), 1e-6)
    wc1, pm1 = margins(Kp + h1, Ke)
    wc2, pm2 = margins(Kp, Ke + h2)
    se = []
    for base, a, b in ((wc, wc1, wc2), (pm, pm1, pm2)):
        g = np.column_stack(((a - base) / h1, (b - base) / h2))
        var = np.einsum("ni,nij,nj->n", g, cov, g)
        se.append(np.sqrt(np.clip(var, 0.0, None)))
    return wc, pm, se[0], se[1]


@dataclass(frozen=True)
class _Steps:
    window: float
    t: np.ndarray
    centres: np.ndarray
    coef: np.ndarray
    cov: np.ndarray
    vaf: np.ndarray
    tau: np.ndarray


def _windows(
    t: np.ndarray,
    e: np.ndarray,
    u: np.ndarray,
    tau: np.ndarray,
    w_nm: float,
    zeta: float,
    options: TVOptions,
    window: float | None = None,
) -> _Steps | None:
    """The sliding windows on regressors delayed by ``tau`` (per sample), window by the rule.

    ``window`` given: that length, no choice. None when the run is too short for any.
    """
    dt = float(np.median(np.diff(t)))
    num, den = _filter_coeffs(w_nm, zeta, dt)
    e0 = np.nan_to_num(e)
    if np.all(tau == tau[0]):
        r1 = _delay(lfilter(num[0], den, e0), float(tau[0]), dt)
        r2 = _delay(lfilter(num[1], den, e0), float(tau[0]), dt)
    else:
        r1 = np.interp(t - tau, t, lfilter(num[0], den, e0), left=0.0)
        r2 = np.interp(t - tau, t, lfilter(num[1], den, e0), left=0.0)
    lag = round(options.se_lag_s / dt)
    t_first = max(float(t[0]), 0.0)
    chosen = None
    for win in options.window_candidates_s if window is None else (window,):
        half = round(0.5 * win / dt)
        lo = t_first + 0.5 * win
        hi = float(t[-1]) - 0.5 * win + dt
        if hi <= lo:
            continue
        ks = np.arange(math.ceil(lo / options.step_s), math.floor(hi / options.step_s) + 1)
        tc = ks * options.step_s
        centres = np.searchsorted(t, tc - 0.5 * dt)
        coef, cov, vaf = sliding_fit(r1, r2, u, centres, half, lag)
        rel = np.sqrt(cov[:, 0, 0]) / np.abs(coef[:, 0])
        chosen = _Steps(win, tc, centres, coef, cov, vaf, tau)
        if float(np.nanmedian(rel)) <= options.max_rel_se:
            break
    return chosen


def identify_record_tv(path: str | os.PathLike[str], options: TVOptions) -> TVResult:
    """Identify the pilot along one record.

    Never raises for bad data: an unreadable record, too short a run or a steady-state fit
    that fails gives ``ok = False`` and the reason.

    Parameters
    ----------
    path : path-like
    options : TVOptions

    Returns
    -------
    TVResult
    """
    p = Path(path)
    roi: dict[str, Any] = {
        "record": str(p),
        "roi_start_s": math.nan,
        "roi_end_s": math.nan,
        "phim_min_deg": math.nan,
        "t_phim_min_s": math.nan,
        **dict.fromkeys(LEVEL_COLUMNS, math.nan),
    }

    def fail(msg: str, **kw: float) -> TVResult:
        return TVResult(str(p), False, f"{p}: {msg}", [], roi, **kw)

    try:
        rec = read_record(p, datasets=("t", "e", "u", "Kc", "wb", "events/button_press_t"))
    except UserError as exc:
        return fail(str(exc))
    attrs, data = rec.attrs, rec.data
    G = float(attrs.get("G", math.nan))
    M = float(attrs.get("M_s", math.nan))
    press = _first_press(data)
    info = {"G": G, "M_s": M, "press_t": press}
    # the steady-state fit: tau_e, w_nm, zeta_nm (and the starting K_p, tau_L)
    steady = identify_record(p, IdentifyOptions(windows=(options.steady,), fit=options.base.fit))[0]
    if not steady.ok:
        return fail(f"steady-state fit {options.steady.label} s: {steady.row['message']}", **info)
    tau_e = float(steady.row["tau_e_s"])
    w_nm = float(steady.row["w_nm_rad_s"])
    zeta = float(steady.row["zeta_nm"])
    se_fixed = {c: float(steady.row[f"{c}_se"]) for c in ("tau_e_s", "w_nm_rad_s", "zeta_nm")}
    t = np.asarray(data["t"], dtype=float)
    e = np.asarray(data["e"], dtype=float)
    u = np.asarray(data["u"], dtype=float)
    Kc_all = np.asarray(data["Kc"], dtype=float)
    wb_all = np.asarray(data["wb"], dtype=float)
    steps = _windows(t, e, u, np.full_like(t, tau_e), w_nm, zeta, options)
    if steps is None:
        return fail(
            f"run too short for a {options.window_candidates_s[-1]:g} s window "
            f"(samples from {t[0]:.2f} to {t[-1]:.2f} s)",
            **info,
        )
    start = (float(steady.row["K_p"]), float(steady.row["K_p"]) * float(steady.row["tau_L_s"]),
             tau_e, w_nm, zeta)  # fmt: skip
    lv = levels(t, e, u, start, steps.t, steps.coef[:, 0], np.sqrt(steps.cov[:, 0, 0]), G,
                options)  # fmt: skip
    tau_se = np.full(steps.t.size, se_fixed["tau_e_s"])
    if lv["delay_changes"] == 1.0:
        # the pilot's delay moved with its gains: the windows follow it (with the steady delay
        # after the change they overstate K_p by half and the margin by w_c d tau, ~20 deg),
        # shifted by the transition fit's change on its sigmoid; before the change they are
        # as they were
        shift = (lv["tau_e_after_s"] - lv["tau_e_before_s"]) * sigmoid_weight(
            t, lv["rate_per_s"], lv["t_half_s"]
        )
        moved = _windows(t, e, u, tau_e + shift, w_nm, zeta, options, steps.window)
        if moved is not None:
            steps = moved
            frac = shift[steps.centres] / (lv["tau_e_after_s"] - lv["tau_e_before_s"])
            tau_se = np.hypot(se_fixed["tau_e_s"], frac * lv["tau_e_after_se_s"])
    win, tc, centres, coef, cov, vaf = (steps.window, steps.t, steps.centres, steps.coef,
                                        steps.cov, steps.vaf)  # fmt: skip
    tau_c = steps.tau[centres]
    Kc = Kc_all[centres]
    wb = wb_all[centres]
    wc, pm, wc_se, pm_se = _margins_with_se(Kc, wb, coef, cov, tau_c, w_nm, zeta)
    Kp, Ke = coef[:, 0], coef[:, 1]
    with np.errstate(divide="ignore", invalid="ignore"):
        tauL = Ke / Kp
        # delta method for Ke / Kp
        g = np.column_stack((-Ke / Kp**2, 1.0 / Kp))
        tauL_se = np.sqrt(np.clip(np.einsum("ni,nij,nj->n", g, cov, g), 0.0, None))
    rows = []
    for k in range(tc.size):
        rows.append(
            {
                "record": str(p),
                "t_s": float(tc[k]),
                "K_p": float(Kp[k]),
                "tau_L_s": float(tauL[k]),
                "tau_e_s": float(tau_c[k]),
                "w_nm_rad_s": w_nm,
                "zeta_nm": zeta,
                "wc_rad_s": float(wc[k]),
                "phim_deg": float(pm[k]),
                "K_p_se": float(math.sqrt(max(cov[k, 0, 0], 0.0))),
                "tau_L_s_se": float(tauL_se[k]),
                "tau_e_s_se": float(tau_se[k]),
                "w_nm_rad_s_se": se_fixed["w_nm_rad_s"],
                "zeta_nm_se": se_fixed["zeta_nm"],
                "wc_rad_s_se": float(wc_se[k]),
                "phim_deg_se": float(pm_se[k]),
                "K_e": float(Ke[k]),
                "K_e_se": float(math.sqrt(max(cov[k, 1, 1], 0.0))),
                "Kc": float(Kc[k]),
                "wb": float(wb[k]),
                "window_s": win,
                "vaf_pct": float(vaf[k]),
            }
        )
    roi.update(data_roi(tc, pm, press, options.limit_deg))
    roi.update(lv)
    return TVResult(str(p), True, "", rows, roi, **info)


def data_roi(
    t: np.ndarray, phim: np.ndarray, press_t: float, limit_deg: float = 15.0
) -> dict[str, float]:
    """The data ROI: from the first ``phi_m <= limit_deg`` up to the press.

    Without a press the ROI runs to the last estimate. ``phim_min_deg`` and its time are
    taken over the same span (up to the press).

    Parameters
    ----------
    t, phim : ndarray
        Estimate times [s] and phase margins [deg].
    press_t : float
        First button press [s]; nan if none.
    limit_deg : float

    Returns
    -------
    dict
        ``roi_start_s, roi_end_s, phim_min_deg, t_phim_min_s`` (nan where none).
    """
    end = press_t if math.isfinite(press_t) else float(t[-1])
    span = (t <= end) & np.isfinite(phim)
    out = {
        "roi_start_s": math.nan,
        "roi_end_s": math.nan,
        "phim_min_deg": math.nan,
        "t_phim_min_s": math.nan,
    }
    if not np.any(span):
        return out
    ts, ps = t[span], phim[span]
    i = int(np.argmin(ps))
    out.update(phim_min_deg=float(ps[i]), t_phim_min_s=float(ts[i]))
    low = np.flatnonzero(ps <= limit_deg)
    if low.size:
        out.update(roi_start_s=float(ts[low[0]]), roi_end_s=float(end))
    return out


def _sigmoid_end(t: np.ndarray, kp: np.ndarray, se: np.ndarray) -> tuple[float, float]:
    """Centre and 95 % point of a sigmoid fitted to the sliding ``K_p(t)`` (nan if none)."""
    from scipy.optimize import curve_fit

    def f(x: np.ndarray, a: float, b: float, c: float, r: float) -> np.ndarray:
        return a + (b - a) / (1 + np.exp(-np.clip(r * (x - c), -50, 50)))

    m = np.isfinite(kp) & np.isfinite(se) & (se > 0)
    if m.sum() < 8:
        return math.nan, math.nan
    x, y = t[m], kp[m]
    half = y.size // 2
    p0 = [float(np.median(y[:half])), float(np.median(y[half:])), float(np.median(x)), 1.0]
    try:
        p, _ = curve_fit(f, x, y, p0=p0, sigma=se[m], maxfev=5000,
                         bounds=([-np.inf, -np.inf, x[0], 0.05], [np.inf, np.inf, x[-1], 50.0]))  # fmt: skip
    except (RuntimeError, ValueError):
        return math.nan, math.nan
    return float(p[2]), float(p[2] + math.log(19.0) / p[3])


def levels(
    t: np.ndarray,
    e: np.ndarray,
    u: np.ndarray,
    start: tuple[float, float, float, float, float],
    steps_t: np.ndarray,
    steps_kp: np.ndarray,
    steps_se: np.ndarray,
    G: float,
    options: TVOptions,
) -> dict[str, float]:
    """The pilot's ``K_p, K_e`` before and after the change: `fit_transition` over the run.

    The sigmoid fitted to the sliding-window ``K_p(t)`` (else the CE's rate ``G`` and the
    middle of the allowed span) starts the pilot's centre and rate; the steady fit starts
    the rest. When BIC prefers the constant pilot, before and after are its level,
    ``transition = 0`` and the change's times are nan.

    Returns
    -------
    dict
        The `LEVEL_COLUMNS`: ``t_half_s`` the pilot's centre ``c``, ``after_from_s`` its 95 %
        point ``c + ln 19 / r`` (at most the record's end), ``transition`` 1.0 when the
        sigmoid pilot has the lower BIC, ``dbic`` = BIC(change) - BIC(constant),
        ``delay_changes`` 1.0 when BIC lets the delay move with the gains (``tau_e before,
        after``; equal otherwise); all nan when the fit failed.
    """
    out: dict[str, float] = dict.fromkeys(LEVEL_COLUMNS, math.nan)
    centre, end95 = _sigmoid_end(steps_t, steps_kp, steps_se)
    rate = math.log(19.0) / (end95 - centre) if end95 > centre else G
    fit = fit_transition(t, e, u, start, centre, rate, options.transition)
    if not fit.ok:
        return out
    p, se = fit.params, fit.se
    out.update(noise_ar_order=float(fit.ar_order), dbic=fit.bic_change - fit.bic_constant)
    if not fit.changed:
        c = fit.constant
        for name in ("before", "after"):
            out.update({f"Kp_{name}": c["K_p"], f"Kp_{name}_se": c["K_p_se"],
                        f"Ke_{name}": c["K_e"], f"Ke_{name}_se": c["K_e_se"],
                        f"tau_e_{name}_s": c["tau_e_s"],
                        f"tau_e_{name}_se_s": c["tau_e_s_se"]})  # fmt: skip
        out.update(transition=0.0, delay_changes=0.0)
        return out
    for k in ("Kp_before", "Kp_after", "Ke_before", "Ke_after"):
        out[k] = p[k]
        out[f"{k}_se"] = se[k]
    for k in ("before", "after"):
        out[f"tau_e_{k}_s"] = p[f"tau_e_{k}_s"]
        out[f"tau_e_{k}_se_s"] = se[f"tau_e_{k}_s"]
    out.update(
        t_half_s=p["centre_s"], t_half_se_s=se["centre_s"], rate_per_s=p["rate_per_s"],
        after_from_s=min(p["centre_s"] + math.log(19.0) / p["rate_per_s"], float(t[-1])),
        transition=1.0, delay_changes=float(fit.delay_changes),
    )  # fmt: skip
    return out
