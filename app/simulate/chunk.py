"""One chunk of the study: simulate its cases and reduce each to a few numbers.

The reductions make every later threshold sweep cheap: with the signal ``s`` (``e`` or
``de/dt``) normalised by its steady-state sigma, the first crossing of ``|s| > n`` happens
before the ROI exactly when ``pre_max > n``, inside it when ``pre_max <= n < roi_max``, and
the whole-scan maximum ``all_max`` decides runs without a ROI; so three maxima per signal give
the category for every ``n``.
"""

from __future__ import annotations

import math
from functools import lru_cache
from typing import Literal

import numpy as np

from app.dynamics.sigmoid import sigmoid_weight
from app.jit import choose_loop
from app.simulate.kernel import LoopCoefficients, simulate_batch
from app.simulate.loop import FCase, fcase, loop_coefficients, remnant_gains
from app.simulate.scan import compiled_scan, signal_window
from app.simulate.study import Study, case_table

__all__ = ["FDOMAIN_COLUMNS", "fdomain_case", "noise_for_cases", "run_chunk"]

#: Seed thresholds whose first-crossing time is kept per case (Section II.D.3).
SEED_THRESHOLDS: dict[str, float] = {"e": 3.3, "de": 3.7}

#: cases simulated and reduced together within a chunk (`run_chunk`)
BATCH_CASES = 100

FDOMAIN_COLUMNS: tuple[str, ...] = (
    "fcase_id",
    "G_ce",
    "G_pilot",
    "kp_mult",
    "dM",
    "M_pilot",
    "roi_start",
    "roi_end",
    "has_roi",
    "phi_m_dyn1",
    "phi_m_min",
    "t_phi_m_min",
)


def fdomain_case(study: Study, fcase_id: int) -> dict[str, float]:
    """Frozen-time phase margin along the run of one frequency-domain case and its ROI.

    The margin is evaluated at every tick from the start of the scan to ``M_pilot`` (the ROI
    cannot start later); the ROI starts at the first tick with ``phi_m <= roi_limit_deg``.
    """
    fc = fcase(study, fcase_id)
    M_pilot = study.M_ce + fc.dM
    k0 = round(study.scan_start / study.dt)
    k1 = round(M_pilot / study.dt)
    t = study.t[k0 : k1 + 1]
    from app.simulate.loop import fdomain_margins

    # Before either sigmoid has moved by 1e-12 the loop is DYN1's to rounding: one
    # evaluation stands for all those ticks.
    s_ce = sigmoid_weight(t, fc.G_ce, study.M_ce)
    s_p = sigmoid_weight(t, fc.G_pilot, M_pilot)
    moving = np.maximum(s_ce, s_p) >= 1e-12
    first = int(np.argmax(moving)) if moving.any() else t.size
    pm = np.empty(t.size)
    _, pm_still = fdomain_margins(study, fc, t[:1])
    pm[:first] = pm_still[0]
    if first < t.size:
        _, pm[first:] = fdomain_margins(study, fc, t[first:])
    low = np.flatnonzero(pm <= study.roi_limit_deg)
    has = bool(low.size)
    i_min = int(np.nanargmin(pm))
    gain: dict[str, float] = {}
    if study.roi_gain_deg is not None:
        # A ROI of increased stability (docs/studies.md): only where the loop never loses its
        # margin and ends more stable than it started.
        _, pm_end = fdomain_margins(study, fc, study.t[-1:])
        rise = np.flatnonzero(pm >= pm[0] + study.roi_gain_deg)
        is_gain = (not has) and float(pm_end[0]) > float(pm[0]) and bool(rise.size)
        if is_gain:
            low, has = rise, True
        gain = {"roi_gain": float(is_gain), "phi_m_end": float(pm_end[0])}
    return {
        "fcase_id": float(fcase_id),
        "G_ce": fc.G_ce,
        "G_pilot": fc.G_pilot,
        "kp_mult": fc.kp_mult,
        "dM": fc.dM,
        "M_pilot": M_pilot,
        "roi_start": float(t[low[0]]) if has else math.nan,
        "roi_end": M_pilot,
        "has_roi": float(has),
        "phi_m_dyn1": float(pm[0]),
        "phi_m_min": float(pm[i_min]),
        "t_phi_m_min": float(t[i_min]),
        **gain,
    }


def noise_for_cases(study: Study, seed: int, case_ids: np.ndarray) -> np.ndarray:
    """Unit-normal noise ``(T, N)``; case ``i`` draws from ``default_rng([seed, i])``.

    A case's noise depends only on the seed and its id, never on the chunk it is in.
    """
    return _noise_rows(study, seed, case_ids).T


@lru_cache(maxsize=64)
def _forcing_values(study: Study, realization: int) -> np.ndarray:
    """The forcing of one realization on the study's clock, read-only.

    Why cached: a worker computes many chunks with the same few realizations (0.06 s a
    chunk when evaluated each time).
    """
    v = study.forcing(realization).values(study.t)
    v.flags.writeable = False
    return v


def _noise_rows(study: Study, seed: int, case_ids: np.ndarray) -> np.ndarray:
    """The noise of :func:`noise_for_cases` case-major, ``(N, T)``: each case one row."""
    T = study.n_steps
    out = np.empty((len(case_ids), T))
    for j, cid in enumerate(np.asarray(case_ids, dtype=np.int64)):
        out[j] = np.random.default_rng([int(seed), int(cid)]).standard_normal(T)
    return out


def _first_cross_time(z: np.ndarray, n: float, k0: int, dt: float) -> np.ndarray:
    hit = z[:, k0:] > n
    any_hit = hit.any(axis=1)
    first = np.argmax(hit, axis=1)
    return np.where(any_hit, (first + k0) * dt, np.nan)


def _seg_max(z: np.ndarray, a: int, b: int) -> np.ndarray:
    """Row maxima of ``z[:, a:b]``; 0 for an empty segment (no crossing possible)."""
    if b <= a:
        return np.zeros(z.shape[0])
    return z[:, a:b].max(axis=1)


def run_chunk(
    study: Study,
    seed: int,
    case_ids: np.ndarray,
    roi_start: float,
    method: Literal["auto", "compiled", "reference"] = "auto",
    *,
    roi_gain: bool = False,
) -> dict[str, np.ndarray]:
    """Simulate ``case_ids`` (all of one frequency-domain case) and reduce them.

    Parameters
    ----------
    study : Study
    seed : int
        Study seed.
    case_ids : ndarray of int
        Cases of one frequency-domain case.
    roi_start : float
        ROI start [s] of that case from the frequency domain; nan when it has none.
    method : {"auto", "compiled", "reference"}
        Kernel implementation (``app.simulate.kernel.simulate_batch``); all bit-identical.
    roi_gain : bool
        The ROI is one of increased stability (``Study.roi_gain_deg``); kept per case as
        ``roi_gain`` when the study has such ROIs.

    Returns
    -------
    dict of ndarray
        Case parameters and reductions, one entry per case (module docstring).
    """
    ids = np.asarray(case_ids, dtype=np.int64)
    cases = case_table(study, ids)
    fc_ids = np.unique(cases["fcase_id"])
    if fc_ids.size != 1:
        raise ValueError("a chunk must hold cases of one frequency-domain case")
    fc = fcase(study, int(fc_ids[0]))
    coef = loop_coefficients(study, fc)
    reals = cases["realization"]
    forcing_r = {r: _forcing_values(study, int(r)) for r in np.unique(reals)}
    P = cases["P_n"]
    kn = np.array([remnant_gains(study, fc.kp_mult, float(p)) for p in P])
    q = np.sqrt(P / (1.0 - P))
    dt = study.dt
    M_pilot = study.M_ce + fc.dM
    kend = round(M_pilot / dt)
    has_roi = math.isfinite(roi_start)
    kr = round(roi_start / dt) if has_roi else kend + 1
    out: dict[str, np.ndarray] = dict(cases)
    out["noise_seed"] = np.full(ids.size, int(seed), dtype=np.int64)
    out["Kn1"] = kn[:, 0]
    out["Kn2"] = kn[:, 1]
    out["roi_start"] = np.full(ids.size, roi_start)
    out["roi_end"] = np.full(ids.size, M_pilot)
    out["has_roi"] = np.full(ids.size, has_roi)
    if study.roi_gain_deg is not None:
        out["roi_gain"] = np.full(ids.size, bool(roi_gain) and has_roi)
    # Cases go through in batches of BATCH_CASES: a batch's forcing, noise and error (3 x 9.6
    # MB at 100 cases) mostly stay in the caches, where a chunk's (3 x 38 MB) went to memory
    # and back. Two processes at once: 0.39 s a chunk in batches of 100 against 0.44-0.52 s
    # whole (16: 0.49 s, 50: 0.45-0.49 s, 200: 0.43 s). Each case is computed alone, so the
    # batch size changes no value.
    parts = [
        _batch(study, seed, ids[a : a + BATCH_CASES], coef, fc,
               [forcing_r[r] for r in reals[a : a + BATCH_CASES]], q[a : a + BATCH_CASES],
               (round(study.scan_start / dt), kr, kend, has_roi), method)
        for a in range(0, ids.size, BATCH_CASES)
    ]  # fmt: skip
    for key in parts[0]:
        out[key] = np.concatenate([part[key] for part in parts])
    return out


def _batch(
    study: Study,
    seed: int,
    ids: np.ndarray,
    coef: LoopCoefficients,
    fc: FCase,
    forcing: list[np.ndarray],
    q: np.ndarray,
    segments: tuple[int, int, int, bool],
    method: Literal["auto", "compiled", "reference"],
) -> dict[str, np.ndarray]:
    """The reductions of `run_chunk` for some of its cases, in the chunk's column order."""
    # Inputs built case-major (contiguous writes) and passed as (T, N) views.
    F = np.stack(forcing, axis=0).T
    W = _noise_rows(study, seed, ids)
    W *= (q / math.sqrt(study.dt))[:, None]  # in place: the same products, one array fewer
    W = W.T
    # One contiguous row per case: every reduction then sums a row in the same order
    # whatever the number of cases in the chunk (numpy reduces strided columns differently).
    E = np.ascontiguousarray(simulate_batch(coef, F, W, method).T)
    F_rows = F.T  # (N, T), contiguous: y = f_t - e for the models that threshold y
    del F, W
    dt = study.dt
    ks0 = round(study.sigma_window[0] / dt)
    ks1 = round(study.sigma_window[1] / dt)
    k0, kr, kend, has_roi = segments
    out: dict[str, np.ndarray] = {}
    weighted = [m for m in study.models if m.rule == "weighted"]
    keep_z: dict[str, np.ndarray] = {}
    need_z = {s for m in weighted for s in m.signals}
    scan = choose_loop(method, compiled_scan)
    for name in ("e", "de"):
        deriv = name == "de"
        sigma = signal_window(E, ks0, ks1, deriv, dt).std(axis=1, ddof=1)
        out[f"sigma_{name}"] = sigma
        if scan is not None and name not in need_z:  # one pass, |s| / sigma never stored
            got = [np.empty(ids.size) for _ in range(4)]
            scan(E, sigma, deriv, dt, k0, kr, kend, has_roi, SEED_THRESHOLDS[name], *got,
                 np.empty(E.shape[1]), np.empty(3))  # fmt: skip
            for key, v in zip(("pre_max", "roi_max", "all_max", "t_cross_seed"), got, strict=True):
                out[f"{name}_{key}"] = v
        else:
            Z = np.abs(signal_window(E, 0, E.shape[1], deriv, dt))
            Z /= sigma[:, None]
            if name in need_z:
                keep_z[name] = Z
            _maxima(out, name, Z, segments)
            out[f"{name}_t_cross_seed"] = _first_cross_time(Z, SEED_THRESHOLDS[name], k0, dt)
            del Z
        out[f"{name}_rms_roi"] = (
            np.sqrt(np.mean(signal_window(E, kr, kend + 1, deriv, dt) ** 2, axis=1))
            if has_roi
            else np.full(ids.size, np.nan)
        )
    for name in study.signals[2:]:
        X = _extra_signal(name, E, F_rows, dt, study.e_lowpass_hz)
        sigma = X[:, ks0:ks1].std(axis=1, ddof=1)
        Z = np.abs(X)
        Z /= sigma[:, None]
        out[f"sigma_{name}"] = sigma
        _maxima(out, name, Z, segments)
        if name in need_z:
            keep_z[name] = Z
        del X, Z
    for m in weighted:
        # sum_i w_i |x_i| / (n_i sigma_i) > s is the model at thresholds s n_i: one score
        # reduced here gives its trigger at every scale of the sweep.
        S = np.zeros_like(E)
        for w, sig, n in zip(m.weights_for(fc.G_ce), m.signals, m.n_sigma, strict=True):
            if w:
                S += w * np.nan_to_num(keep_z[sig] / n, nan=0.0, posinf=0.0)
        _maxima(out, f"w_{m.name}", S, segments)
    return out


def _maxima(
    out: dict[str, np.ndarray], key: str, Z: np.ndarray, segments: tuple[int, int, int, bool]
) -> None:
    """``{key}_pre_max``, ``_roi_max``, ``_all_max`` of ``Z`` (the module docstring's)."""
    k0, kr, kend, has_roi = segments
    pre = _seg_max(Z, k0, kr)
    out[f"{key}_pre_max"] = pre
    out[f"{key}_roi_max"] = _seg_max(Z, kr, kend + 1) if has_roi else np.zeros(Z.shape[0])
    # the whole scan is the part before the ROI and the rest: one pass over Z, not two
    # (Z >= 0 or NaN, so an empty part's 0 changes no maximum, and NaN stays NaN)
    out[f"{key}_all_max"] = np.maximum(pre, _seg_max(Z, max(k0, kr), Z.shape[1]))


def _extra_signal(
    name: str, E: np.ndarray, F: np.ndarray, dt: float, lowpass_hz: float
) -> np.ndarray:
    """Signal ``name`` of ``SIMULATED_SIGNALS`` beyond e and de/dt, one row per case."""
    if name == "e_lp":
        return lowpass_rows(E, lowpass_hz, 1.0 / dt)
    Y = F - E  # compensatory loop: e = f_t - y
    if name == "y":
        return Y
    if name == "dy":
        dY = np.empty_like(Y)
        dY[:, 0] = 0.0
        np.subtract(Y[:, 1:], Y[:, :-1], out=dY[:, 1:])
        dY[:, 1:] /= dt
        return dY
    raise ValueError(f"signal {name!r} is not simulated")


def lowpass_rows(X: np.ndarray, cutoff_hz: float, rate_hz: float) -> np.ndarray:
    """``app.analysis.models.lowpass`` applied to every row of a finite ``X`` at once.

    The same causal 2nd-order Butterworth, started in its steady state for the first sample.
    """
    from scipy import signal as sps

    if cutoff_hz >= rate_hz / 2:
        return X.copy()
    b, a = sps.butter(2, cutoff_hz, btype="low", fs=rate_hz)
    zi = sps.lfilter_zi(b, a)[None, :] * X[:, :1]
    y, _ = sps.lfilter(b, a, X, axis=1, zi=zi)
    return np.asarray(y)
