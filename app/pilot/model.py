"""The seed's pilot model (Section II.A.3, Eq. 3-5) and its remnant gain (Appendix C).

``H_p(s) = K_p (tau_L s + 1) e^{-s tau_e} w_nm^2 / (s^2 + 2 z_nm w_nm s + w_nm^2)``.
Parameters follow McRuer's Verbal Adjustment Rules: ``tau_L = 1 / w_b``, crossover frequency
and effective delay from Table 1, and ``K_p`` solved from ``|H_p H_CE (j w_c)| = 1`` for the
CE actually configured (never copied: Table 1's DYN2 ``K_p`` belongs to ``K_c = 90``).

The delay is exact (``e^{-j w tau_e}``) unless ``delay="pade2"`` asks for the seed's
second-order Pade approximation.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from functools import cache
from typing import Any

import numpy as np
from numpy.typing import ArrayLike
from scipy.integrate import quad

from app.jit import choose_loop, compile_loop
from app.seed_tables import NMS_DAMPING, NMS_FREQ_RAD_S, VAR_DYN1, VAR_DYN2

__all__ = [
    "DELAY_MODELS",
    "NMS_DAMPING",
    "NMS_FREQ_RAD_S",
    "VAR_DYN1",
    "VAR_DYN2",
    "PilotParams",
    "ce_response",
    "closed_loop_u_responses",
    "crossover_and_margin",
    "open_loop_margins",
    "open_loop_response",
    "pilot_response",
    "remnant_gain",
    "remnant_gain_for_vaf",
    "remnant_variance_integral",
    "solve_pilot_gain",
    "var_pilot",
]

DELAY_MODELS: tuple[str, ...] = ("exact", "pade2")


@dataclass(frozen=True)
class PilotParams:
    """Parameters of the pilot model of Eq. 3.

    Parameters
    ----------
    Kp : float
        Pilot gain [deg stick / deg error].
    tau_L : float
        Lead time constant [s].
    tau_e : float
        Effective time delay [s].
    w_nm : float
        Neuromuscular natural frequency [rad/s].
    z_nm : float
        Neuromuscular damping ratio.
    """

    Kp: float
    tau_L: float
    tau_e: float
    w_nm: float = NMS_FREQ_RAD_S
    z_nm: float = NMS_DAMPING

    def __post_init__(self) -> None:
        if self.tau_L < 0.0 or self.tau_e < 0.0:
            raise ValueError("tau_L and tau_e must be >= 0")
        if self.w_nm <= 0.0 or self.z_nm <= 0.0:
            raise ValueError("w_nm and z_nm must be positive")


def _delay(w: np.ndarray, tau: float, delay: str) -> np.ndarray:
    if delay == "exact":
        return np.exp(-1j * w * tau)
    if delay == "pade2":
        s = 1j * w * tau
        return (1.0 - s / 2.0 + s * s / 12.0) / (1.0 + s / 2.0 + s * s / 12.0)
    raise ValueError(f"delay must be one of {DELAY_MODELS}, got {delay!r}")


def _nms(w: np.ndarray, w_nm: float, z_nm: float) -> np.ndarray:
    s = 1j * w
    return w_nm * w_nm / (s * s + 2.0 * z_nm * w_nm * s + w_nm * w_nm)


def pilot_response(w: np.ndarray | float, p: PilotParams, delay: str = "exact") -> np.ndarray:
    """Frequency response ``H_p(j w)`` of Eq. 3.

    Parameters
    ----------
    w : array_like
        Angular frequencies [rad/s].
    p : PilotParams
    delay : {"exact", "pade2"}
        Exact delay or the seed's 2nd-order Pade approximation.

    Returns
    -------
    ndarray of complex
    """
    w = np.asarray(w, dtype=float)
    return p.Kp * (p.tau_L * 1j * w + 1.0) * _delay(w, p.tau_e, delay) * _nms(w, p.w_nm, p.z_nm)


def ce_response(w: np.ndarray | float, Kc: float, wb: float) -> np.ndarray:
    """Frequency response ``K_c / (j w (j w + w_b))`` of the time-invariant CE.

    Parameters
    ----------
    w : array_like
        Angular frequencies [rad/s], non-zero.
    Kc, wb : float
        Gain and break frequency [rad/s]. (Where the CE's gain acts, input or output,
        changes only its transition, not this time-invariant response.)

    Returns
    -------
    ndarray of complex
    """
    s = 1j * np.asarray(w, dtype=float)
    return Kc / (s * (s + wb))


def open_loop_response(
    w: np.ndarray | float, p: PilotParams, Kc: float, wb: float, delay: str = "exact"
) -> np.ndarray:
    """Open-loop response ``H_p(j w) H_CE(j w)``."""
    return pilot_response(w, p, delay) * ce_response(w, Kc, wb)


def solve_pilot_gain(
    Kc: float,
    wb: float,
    w_c: float,
    tau_e: float,
    w_nm: float = NMS_FREQ_RAD_S,
    z_nm: float = NMS_DAMPING,
) -> float:
    """Pilot gain that puts the crossover at ``w_c`` (Eq. 4-5, ``tau_L = 1 / w_b``).

    ``|H_OL|`` is linear in ``K_p`` and the delay has unit magnitude, so the solution is
    ``K_p = 1 / |H_OL(j w_c; K_p = 1)|``.

    Parameters
    ----------
    Kc, wb : float
        CE gain and break frequency [rad/s] (``wb > 0``).
    w_c : float
        Required crossover frequency [rad/s].
    tau_e : float
        Effective delay [s] (does not change the magnitude; kept for the pilot it builds).
    w_nm, z_nm : float
        Neuromuscular parameters.

    Returns
    -------
    float
    """
    if wb <= 0.0:
        raise ValueError("wb must be > 0 for tau_L = 1 / wb")
    unit = PilotParams(1.0, 1.0 / wb, tau_e, w_nm, z_nm)
    return float(1.0 / abs(open_loop_response(w_c, unit, Kc, wb)))


def var_pilot(
    Kc: float,
    wb: float,
    w_c: float,
    tau_e: float,
    Kp_mult: float = 1.0,
    w_nm: float = NMS_FREQ_RAD_S,
    z_nm: float = NMS_DAMPING,
) -> PilotParams:
    """Pilot from the Verbal Adjustment Rules for the CE ``Kc / (s (s + wb))``.

    Parameters
    ----------
    Kc, wb : float
        CE gain and break frequency [rad/s].
    w_c, tau_e : float
        Crossover frequency [rad/s] and effective delay [s] (Table 1: ``VAR_DYN1``,
        ``VAR_DYN2``).
    Kp_mult : float
        Multiplier on the solved gain (the seed's ``K_p x``, lazy < 1 < aggressive).
    w_nm, z_nm : float
        Neuromuscular parameters.

    Returns
    -------
    PilotParams
    """
    Kp = solve_pilot_gain(Kc, wb, w_c, tau_e, w_nm, z_nm)
    return PilotParams(Kp * Kp_mult, 1.0 / wb, tau_e, w_nm, z_nm)


def closed_loop_u_responses(
    w: np.ndarray, p: PilotParams, Kc: float, wb: float, delay: str = "exact"
) -> tuple[np.ndarray, np.ndarray]:
    """``(u/f_t, u/n)`` for remnant ``n`` added to the pilot's output.

    Returns
    -------
    tuple of ndarray
        ``H_p / (1 + H_p H_CE)`` and ``1 / (1 + H_p H_CE)`` at ``w``.
    """
    hp = pilot_response(w, p, delay)
    sens = 1.0 / (1.0 + hp * ce_response(w, Kc, wb))
    return hp * sens, sens


def remnant_variance_integral(
    p: PilotParams, Kc: float, wb: float, tau_n: float = 0.06, delay: str = "exact"
) -> float:
    """``int_0^inf |1/(tau_n j w + 1)^2|^2 |1/(1 + H_p H_CE)|^2 dw`` (denominator of Eq. C.8).

    Integrated with ``scipy.integrate.quad``: a finite part up to ``200 / tau_n`` with the
    crossover region as break points, then the tail to infinity (integrand ~ w^-4).
    """

    def f(w: float) -> float:
        if w == 0.0:
            return 0.0
        sens = 1.0 / (1.0 + complex(open_loop_response(w, p, Kc, wb, delay)))
        x = tau_n * w
        return abs(sens) ** 2 / (1.0 + x * x) ** 2

    w_split = 200.0 / max(tau_n, 1e-3)
    points = [0.1, 1.0, 3.0, 10.0, 30.0, 100.0]
    finite, _ = quad(f, 0.0, w_split, points=[x for x in points if x < w_split], limit=500)
    tail, _ = quad(f, w_split, np.inf, limit=200)
    return float(finite + tail)


def _remnant_terms(
    pilot: PilotParams,
    Kc: float,
    wb: float,
    amp_deg: tuple[float, ...] | np.ndarray,
    w_rad: tuple[float, ...] | np.ndarray,
    tau_n: float,
    delay: str,
) -> tuple[float, float]:
    """``sigma_uft^2`` of the multisine in ``u`` and Eq. C.8's denominator integral."""
    amp = np.asarray(amp_deg, dtype=float)
    w = np.asarray(w_rad, dtype=float)
    u_ft, _ = closed_loop_u_responses(w, pilot, Kc, wb, delay)
    sigma_uft2 = float(np.sum(amp**2 / 2.0 * np.abs(u_ft) ** 2))
    return sigma_uft2, remnant_variance_integral(pilot, Kc, wb, tau_n, delay)


def remnant_gain(
    P_n: float,
    pilot: PilotParams,
    Kc: float,
    wb: float,
    amp_deg: tuple[float, ...] | np.ndarray,
    w_rad: tuple[float, ...] | np.ndarray,
    tau_n: float = 0.06,
    delay: str = "exact",
) -> float:
    """Remnant gain ``K_n`` for the power ratio ``P_n`` (seed Appendix C, Eq. C.8).

    ``K_n = sqrt(P_n / (1 - P_n) * pi sigma_uft^2 / int_0^inf |H_n'|^2 |1/(1 + H_OL)|^2 W dw)``
    with ``W = 1`` (unit-intensity white noise, two-sided PSD 1) and, for the multisine,
    ``sigma_uft^2 = sum_k A_k^2 / 2 |H_p / (1 + H_OL)(j w_k)|^2``. The remnant is added to the
    pilot's output, so ``P_n = sigma_un^2 / (sigma_un^2 + sigma_uft^2)`` in ``u``.

    Parameters
    ----------
    P_n : float
        Fraction of the control-input variance due to the remnant, in [0, 1).
    pilot : PilotParams
    Kc, wb : float
        CE parameters.
    amp_deg, w_rad : array_like
        Forcing-function amplitudes [deg] and frequencies [rad/s]; ``K_n`` is in deg.
    tau_n : float
        Remnant filter time constant [s].
    delay : {"exact", "pade2"}

    Returns
    -------
    float
    """
    if not 0.0 <= P_n < 1.0:
        raise ValueError(f"P_n must be in [0, 1), got {P_n}")
    sigma_uft2, integral = _remnant_terms(pilot, Kc, wb, amp_deg, w_rad, tau_n, delay)
    return math.sqrt(P_n / (1.0 - P_n) * math.pi * sigma_uft2 / integral)


def remnant_gain_for_vaf(
    vaf: float,
    pilot: PilotParams,
    Kc: float,
    wb: float,
    amp_deg: tuple[float, ...] | np.ndarray,
    w_rad: tuple[float, ...] | np.ndarray,
    tau_n: float = 0.06,
    delay: str = "exact",
) -> float:
    """Remnant gain ``K_n`` that gives the pilot model a variance accounted for ``vaf``.

    An identified linear pilot ``u_hat = H_p e`` accounts for everything in ``u`` except the
    remnant ``n`` added at the pilot's output, so ``1 - VAF = sigma_n^2 / sigma_u^2`` with
    ``sigma_n^2 = K_n^2 / (4 tau_n)`` (unit-intensity white noise through
    ``1 / (tau_n s + 1)^2``) and ``sigma_u^2 = sigma_uft^2 + K_n^2 I / pi``, ``I`` the integral
    of Eq. C.8's denominator. Solving for ``K_n``:

    ``K_n^2 (1 / (4 tau_n) - (1 - VAF) I / pi) = (1 - VAF) sigma_uft^2``.

    Parameters
    ----------
    vaf : float
        Variance accounted for, in (0, 1].
    pilot, Kc, wb, amp_deg, w_rad, tau_n, delay
        As in :func:`remnant_gain`.

    Returns
    -------
    float

    Raises
    ------
    ValueError
        If ``vaf`` is out of range or unreachable (the closed loop amplifies the remnant so
        much that no ``K_n`` gives it).
    """
    if not 0.0 < vaf <= 1.0:
        raise ValueError(f"vaf must be in (0, 1], got {vaf}")
    sigma_uft2, integral = _remnant_terms(pilot, Kc, wb, amp_deg, w_rad, tau_n, delay)
    rest = 1.0 - vaf
    denom = 1.0 / (4.0 * tau_n) - rest * integral / math.pi
    if denom <= 0.0:
        raise ValueError(f"a VAF of {vaf} cannot be reached with this pilot and CE")
    return math.sqrt(rest * sigma_uft2 / denom)


def _nms_parts(
    w: np.ndarray, w_nm: float, z_nm: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``w^2`` and the real and imaginary parts of the neuromuscular denominator
    ``w_nm^2 - w^2 + j 2 z_nm w_nm w`` (the same operations wherever they are needed, so the
    magnitude, its sign test and the phase see the same bits)."""
    w2 = w * w
    return w2, w_nm * w_nm - w2, 2.0 * z_nm * w_nm * w


def _log_mag(
    w: np.ndarray,
    Kc: np.ndarray,
    wb: np.ndarray,
    Kp: np.ndarray,
    tau_L: np.ndarray,
    w_nm: float,
    z_nm: float,
) -> np.ndarray:
    """``ln |H_OL|`` alone: what the crossing search and its bisection need (the phase, two
    thirds of the cost, is wanted only at the crossover)."""
    w2, nre, nim = _nms_parts(w, w_nm, z_nm)
    logmag: np.ndarray = (
        np.log(np.abs(Kp * Kc))
        + 0.5 * np.log1p((tau_L * w) ** 2)
        + np.log(w_nm * w_nm)
        - 0.5 * np.log(nre * nre + nim * nim)
        - np.log(w)
        - 0.5 * np.log(w2 + wb * wb)
    )
    return logmag


#: Relative distance of ``|H_OL|^2`` from 1 beyond which its products alone give the sign of
#: ``ln |H_OL|``: their rounding (a dozen operations, ~1e-15) and that of the logs' sum
#: (~1e-14 on terms of order 10) are far below it.
_SURE = 1e-9


def _log_mag_positive(
    w: np.ndarray,
    Kc: np.ndarray,
    wb: np.ndarray,
    Kp: np.ndarray,
    tau_L: np.ndarray,
    w_nm: float,
    z_nm: float,
) -> np.ndarray:
    """``_log_mag(...) > 0.0`` bit for bit, at a fraction of its cost.

    The crossing search wants only the sign of ``ln |H_OL|``, which is the sign of
    ``|H_OL|^2 - 1``: products and one division, no logarithm. Where that ratio is within
    `_SURE` of 1 (or is NaN) the sign is taken from `_log_mag` itself, so the answer is the
    logarithm's everywhere, and so are the brackets, the crossover and the margin.
    """
    w2, nre, nim = _nms_parts(w, w_nm, z_nm)
    gain = Kp * Kc * (w_nm * w_nm)
    tw = tau_L * w
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        ratio = (gain * gain) * (1.0 + tw * tw) / ((nre * nre + nim * nim) * w2 * (w2 + wb * wb))
    above = ratio > 1.0 + _SURE
    unsure = ~(above | (ratio < 1.0 - _SURE))
    if unsure.any():
        ww, kc, b, kp, tl = (a[unsure] for a in np.broadcast_arrays(w, Kc, wb, Kp, tau_L))
        with np.errstate(divide="ignore", invalid="ignore"):
            exact = _log_mag(ww, kc, b, kp, tl, w_nm, z_nm)
        above[unsure] = exact > 0.0
    return above


def _sign_codes_loop(
    w: np.ndarray,
    Kc: np.ndarray,
    wb: np.ndarray,
    Kp: np.ndarray,
    tau_L: np.ndarray,
    w_nm: float,
    z_nm: float,
    sure: float,
    out: np.ndarray,
) -> int:
    """`_log_mag_positive`'s ratio at every (row, grid point), fused: 1 above, 0 below, -1
    within ``sure`` of 1 or NaN (compiled by numba; its own rounding is inside ``sure``).
    Returns the number of -1 codes."""
    wn2 = w_nm * w_nm
    unsure = 0
    for i in range(Kc.shape[0]):
        g = Kp[i] * Kc[i] * wn2
        g2 = g * g
        t = tau_L[i]
        b2 = wb[i] * wb[i]
        for j in range(w.shape[0]):
            wj = w[j]
            w2 = wj * wj
            nre = wn2 - w2
            nim = 2.0 * z_nm * w_nm * wj
            tw = t * wj
            r = g2 * (1.0 + tw * tw) / ((nre * nre + nim * nim) * w2 * (w2 + b2))
            if r > 1.0 + sure:
                out[i, j] = 1
            elif r < 1.0 - sure:
                out[i, j] = 0
            else:
                out[i, j] = -1
                unsure += 1
    return unsure


def _sign_changes_loop(codes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``np.nonzero(codes[:, :-1] != codes[:, 1:])`` of 0/1 codes (compiled by numba)."""
    n, m = codes.shape
    count = 0
    for i in range(n):
        for j in range(m - 1):
            if codes[i, j] != codes[i, j + 1]:
                count += 1
    rows = np.empty(count, dtype=np.int64)
    cols = np.empty(count, dtype=np.int64)
    k = 0
    for i in range(n):
        for j in range(m - 1):
            if codes[i, j] != codes[i, j + 1]:
                rows[k] = i
                cols[k] = j
                k += 1
    return rows, cols


@cache
def _compiled_signs() -> tuple[Callable[..., Any], Callable[..., Any]] | None:
    """`_sign_codes_loop` and `_sign_changes_loop` compiled, or None without numba (once
    per process)."""
    codes = compile_loop(_sign_codes_loop)
    changes = compile_loop(_sign_changes_loop)
    return None if codes is None or changes is None else (codes, changes)


def _grid_crossings(
    w: np.ndarray,
    Kc: np.ndarray,
    wb: np.ndarray,
    Kp: np.ndarray,
    tau_L: np.ndarray,
    w_nm: float,
    z_nm: float,
    method: str = "auto",
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every cell of the grid ``w`` where ``_log_mag > 0`` changes, per row (1-D parameters).

    Returns ``rows, cols`` (the cell ``w[cols]..w[cols + 1]`` of row ``rows``) and whether
    ``ln |H_OL| > 0`` at its lower end. The compiled loops write sign codes and their
    changes without a temporary per operation; the unsure points take the logarithm's sign,
    so both ways give `_log_mag`'s answer exactly.
    """
    loops = choose_loop(method, _compiled_signs)
    if loops is None:
        above = _log_mag_positive(
            w[None, :], Kc[:, None], wb[:, None], Kp[:, None], tau_L[:, None], w_nm, z_nm
        )
        rows, cols = np.nonzero(above[:, :-1] != above[:, 1:])
        return rows, cols, above[rows, cols]
    signs, changes = loops
    codes = np.empty((Kc.size, w.size), dtype=np.int8)
    # contiguous copies: one machine code for every caller (a broadcast row is strided)
    flat = (np.ascontiguousarray(a, dtype=float) for a in (w, Kc, wb, Kp, tau_L))
    if signs(*flat, float(w_nm), float(z_nm), _SURE, codes):
        r, c = np.nonzero(codes < 0)
        with np.errstate(divide="ignore", invalid="ignore"):
            exact = _log_mag(w[c], Kc[r], wb[r], Kp[r], tau_L[r], w_nm, z_nm)
        codes[r, c] = exact > 0.0
    rows, cols = changes(codes)
    return rows, cols, codes[rows, cols] == 1


def _log_mag_phase(
    w: np.ndarray,
    Kc: np.ndarray,
    wb: np.ndarray,
    Kp: np.ndarray,
    tau_L: np.ndarray,
    tau_e: np.ndarray,
    w_nm: float,
    z_nm: float,
    delay: str,
    c1: np.ndarray | None = None,
    c2: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """``ln |H_OL|`` and the unwrapped phase [rad] from the factors, all real arithmetic.

    ``c1, c2`` are the Pade all-pass coefficients ``(c2 s^2 - c1 s + 1) / (c2 s^2 + c1 s + 1)``
    for ``delay="pade2"``; by default ``tau_e / 2`` and ``tau_e^2 / 12``.
    """
    logmag = _log_mag(w, Kc, wb, Kp, tau_L, w_nm, z_nm)
    w2, nre, nim = _nms_parts(w, w_nm, z_nm)
    x = w * tau_e
    if delay == "exact":
        delay_phase = -x
    elif delay == "pade2":
        if c1 is None or c2 is None:
            delay_phase = -2.0 * np.arctan2(x / 2.0, 1.0 - x * x / 12.0)
        else:
            delay_phase = -2.0 * np.arctan2(c1 * w, 1.0 - c2 * w2)
    else:
        raise ValueError(f"delay must be one of {DELAY_MODELS}, got {delay!r}")
    phase = (
        np.arctan(tau_L * w)
        + delay_phase
        - np.arctan2(nim, nre)
        - np.pi / 2.0
        - np.arctan2(w, wb)
        + np.where(Kp * Kc < 0.0, np.pi, 0.0)
    )
    return logmag, phase


def open_loop_margins(
    Kc: ArrayLike,
    wb: ArrayLike,
    Kp: ArrayLike,
    tau_L: ArrayLike,
    tau_e: ArrayLike,
    w_nm: float = NMS_FREQ_RAD_S,
    z_nm: float = NMS_DAMPING,
    delay: str = "exact",
    grid: np.ndarray | None = None,
    iterations: int = 60,
    wrap: bool = False,
    pade: tuple[ArrayLike, ArrayLike] | None = None,
    method: str = "auto",
) -> tuple[np.ndarray, np.ndarray]:
    """Crossover frequency and phase margin of ``H_p H_CE`` for many parameter sets at once.

    Every sign change of ``ln |H_OL|`` on a log grid (default 400 points, 1e-3..1e3 rad/s) is
    refined by vectorised bisection in ``ln w`` (``iterations`` halvings: 60 give the crossover
    to rounding). With several crossings the smallest phase margin wins, as in MATLAB's
    ``margin``. The phase is unwrapped analytically from the factors and the margin is
    ``180 + phase`` [deg], continuous in the parameters: it goes below -180 deg when the delay
    adds more than a turn of lag (e.g. a half-adapted pilot with a large ``K_p tau_L``).
    ``wrap=True`` folds it into [-180, 180) as python-control's ``stability_margins`` does.

    Parameters
    ----------
    Kc, wb, Kp, tau_L, tau_e : array_like
        Parameters per sample, broadcast to one shape.
    w_nm, z_nm : float
        Neuromuscular parameters (time-invariant).
    delay : {"exact", "pade2"}
    grid : ndarray, optional
        Frequencies [rad/s] for the crossing search.
    iterations : int
        Bisection steps.
    wrap : bool
        Fold the margin into [-180, 180) deg.
    pade : tuple of array_like, optional
        ``(c1, c2)`` of the all-pass ``(c2 s^2 - c1 s + 1) / (c2 s^2 + c1 s + 1)`` used for
        ``delay="pade2"`` instead of ``(tau_e / 2, tau_e^2 / 12)``: the Appendix A pilot
        moves each coefficient on its own sigmoid (``app.pilot.transition``).
    method : {"auto", "compiled", "reference"}
        How the grid's signs are found: a numba loop (``auto`` where numba imports) or
        numpy. Both give the signs of ``ln |H_OL|`` as numpy computes it, so the crossover
        and margin are the same bits either way (``app.jit``).

    Returns
    -------
    w_c : ndarray
        Crossover [rad/s], nan where ``|H_OL|`` does not cross 1 on the grid.
    phi_m_deg : ndarray
        Phase margin [deg], nan likewise.
    """
    c1_in, c2_in = (tau_e, tau_e) if pade is None else pade
    Kc, wb, Kp, tau_L, tau_e, c1, c2 = (
        np.asarray(a, dtype=float)
        for a in np.broadcast_arrays(Kc, wb, Kp, tau_L, tau_e, c1_in, c2_in)
    )
    shape = Kc.shape
    Kc, wb, Kp, tau_L, tau_e, c1, c2 = (a.reshape(-1) for a in (Kc, wb, Kp, tau_L, tau_e, c1, c2))
    if pade is None:
        c1 = 0.5 * tau_e
        c2 = tau_e * tau_e / 12.0
    if grid is None:
        grid = np.logspace(-3.0, 3.0, 400)
    lw = np.log(np.asarray(grid, dtype=float))
    if delay not in DELAY_MODELS:
        raise ValueError(f"delay must be one of {DELAY_MODELS}, got {delay!r}")
    rows, cols, lo_above = _grid_crossings(np.exp(lw), Kc, wb, Kp, tau_L, w_nm, z_nm, method)
    wc = np.full(Kc.size, np.nan)
    pm = np.full(Kc.size, np.nan)
    if rows.size == 0:
        return wc.reshape(shape), pm.reshape(shape)
    lo = lw[cols].copy()
    hi = lw[cols + 1].copy()
    par = (Kc[rows], wb[rows], Kp[rows], tau_L[rows], tau_e[rows])
    cr = (c1[rows], c2[rows])
    for _ in range(iterations):
        mid = 0.5 * (lo + hi)
        m = _log_mag(np.exp(mid), *par[:4], w_nm, z_nm)
        same = (m > 0.0) == lo_above
        lo = np.where(same, mid, lo)
        hi = np.where(same, hi, mid)
    w_cross = np.exp(0.5 * (lo + hi))
    _, ph = _log_mag_phase(w_cross, *par, w_nm, z_nm, delay, *cr)
    if wrap:
        margin = np.remainder(np.degrees(ph), 360.0) - 180.0
    else:
        margin = np.degrees(ph) + 180.0
    # Smallest margin per sample: sort by (row, margin) and keep each row's first entry.
    order = np.lexsort((margin, rows))
    first = np.ones(order.size, dtype=bool)
    first[1:] = rows[order][1:] != rows[order][:-1]
    keep = order[first]
    wc[rows[keep]] = w_cross[keep]
    pm[rows[keep]] = margin[keep]
    return wc.reshape(shape), pm.reshape(shape)


def crossover_and_margin(
    pilot: PilotParams, Kc: float, wb: float, delay: str = "exact", wrap: bool = False
) -> tuple[float, float]:
    """Gain-crossover frequency and phase margin of ``H_p H_CE`` for one parameter set.

    Parameters
    ----------
    pilot : PilotParams
    Kc, wb : float
        CE parameters.
    delay : {"exact", "pade2"}
    wrap : bool
        Fold the margin into [-180, 180) deg (``open_loop_margins``).

    Returns
    -------
    w_c : float
        Crossover [rad/s] where ``|H_OL(j w_c)| = 1`` (nan if none).
    phi_m_deg : float
        Phase margin [deg] (nan if none); the smallest one if there are several crossings.
    """
    wc, pm = open_loop_margins(
        Kc, wb, pilot.Kp, pilot.tau_L, pilot.tau_e, pilot.w_nm, pilot.z_nm, delay, wrap=wrap
    )
    return float(wc), float(pm)
