"""The pilot's state-space elements along a run, for arrays of ticks (Appendix A, Eq. A.4).

PROVISIONAL: this adapter evaluates the Appendix A scheme itself until ``app.pilot.transition``
(issue 10) lands; then it only forwards to that module.

Appendix A transitions *each element* of the pilot's state-space matrices on the pilot's
sigmoid. With the 2nd-order Pade approximation ``(s^2 - 6/tau s + 12/tau^2) /
(s^2 + 6/tau s + 12/tau^2)`` the controllable canonical form of Eq. A.4 has the denominator
row ``a = (D2 + 2 z w, w^2 + 2 D2 z w + D3, D2 w^2 + 2 D3 z w, D3 w^2)`` and the output row
``c = w^2 (K_e, N2 K_e + K_p, N3 K_e + N2 K_p, N3 K_p)`` with ``K_e = K_p tau_L``; every
``a_i`` and ``c_i`` goes from its DYN1 to its DYN2 value on the sigmoid. With the exact delay
``K_p``, ``K_e`` and ``tau_e`` each follow the sigmoid.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from app.dynamics.sigmoid import sigmoid_weight
from app.pilot.model import PilotParams, open_loop_margins, var_pilot
from app.simulate.study import Study

__all__ = ["PilotTrajectory", "margins", "trajectory"]


@dataclass(frozen=True)
class PilotTrajectory:
    """The pilot's elements at each tick.

    Attributes
    ----------
    A : ndarray, shape (T, 4, 4), or None
        State matrix of the Pade pilot (None for the exact delay).
    B : ndarray, shape (T, 4) or (T, 2)
        Input matrix.
    C : ndarray, shape (T, 4) or (T, 2)
        Output row (gains included); for the exact delay ``(K_p, K_e)`` acting on the
        neuromuscular states ``(x, x')``.
    tau_e : ndarray, shape (T,), or None
        Delay [s] for the exact-delay pilot.
    num, den : ndarray, shape (T, 4) and (T, 5), or None
        Transfer-function coefficients (highest power first) of the Pade pilot.
    """

    A: np.ndarray | None
    B: np.ndarray
    C: np.ndarray
    tau_e: np.ndarray | None
    num: np.ndarray | None
    den: np.ndarray | None


def _rows(p: PilotParams) -> tuple[np.ndarray, np.ndarray]:
    w2 = p.w_nm * p.w_nm
    zw = p.z_nm * p.w_nm
    D2, D3 = 6.0 / p.tau_e, 12.0 / p.tau_e**2
    N2, N3 = -D2, D3
    Ke = p.Kp * p.tau_L
    a = np.array([D2 + 2.0 * zw, w2 + 2.0 * D2 * zw + D3, D2 * w2 + 2.0 * D3 * zw, D3 * w2])
    c = w2 * np.array([Ke, N2 * Ke + p.Kp, N3 * Ke + N2 * p.Kp, N3 * p.Kp])
    return a, c


def trajectory(
    study: Study, kp_mult: float, G_pilot: float, M_pilot: float, t: np.ndarray
) -> PilotTrajectory:
    """Pilot elements at ``t`` for the study's VAR pilots, gain multiplier and sigmoid."""
    p1 = var_pilot(*study.dyn1, *study.var1, kp_mult, w_nm=study.w_nm, z_nm=study.z_nm)
    p2 = var_pilot(*study.dyn2, *study.var2, kp_mult, w_nm=study.w_nm, z_nm=study.z_nm)
    s = sigmoid_weight(np.asarray(t, dtype=float), G_pilot, M_pilot)[:, None]
    T = s.shape[0]
    if study.delay == "pade2":
        a1, c1 = _rows(p1)
        a2, c2 = _rows(p2)
        a = a1 + (a2 - a1) * s
        c = c1 + (c2 - c1) * s
        A = np.zeros((T, 4, 4))
        A[:, 0, :] = -a
        A[:, 1, 0] = A[:, 2, 1] = A[:, 3, 2] = 1.0
        B = np.zeros((T, 4))
        B[:, 0] = 1.0
        den = np.concatenate([np.ones((T, 1)), a], axis=1)
        return PilotTrajectory(A, B, c, None, c, den)
    k1 = np.array([p1.Kp, p1.Kp * p1.tau_L, p1.tau_e])
    k2 = np.array([p2.Kp, p2.Kp * p2.tau_L, p2.tau_e])
    k = k1 + (k2 - k1) * s
    return PilotTrajectory(None, np.zeros((T, 2)), k[:, :2].copy(), k[:, 2].copy(), None, None)


def _roots(coeffs: np.ndarray) -> np.ndarray:
    """Roots of many polynomials (rows, highest power first) via batched companion eigvals."""
    c = coeffs / coeffs[:, :1]
    n = c.shape[1] - 1
    comp = np.zeros((c.shape[0], n, n))
    comp[:, 0, :] = -c[:, 1:]
    for i in range(1, n):
        comp[:, i, i - 1] = 1.0
    return np.linalg.eigvals(comp)


def margins(
    study: Study,
    traj: PilotTrajectory,
    Kc: np.ndarray,
    wb: np.ndarray,
    grid: np.ndarray | None = None,
    iterations: int = 50,
) -> tuple[np.ndarray, np.ndarray]:
    """Crossover [rad/s] and phase margin [deg] of the frozen-time ``H_p H_CE`` per tick."""
    if traj.num is None or traj.den is None:
        assert traj.tau_e is not None
        Kp, Ke = traj.C[:, 0], traj.C[:, 1]
        return open_loop_margins(
            Kc, wb, Kp, Ke / Kp, traj.tau_e, study.w_nm, study.z_nm, delay="exact"
        )
    zeros = _roots(traj.num)
    poles = _roots(traj.den)
    lead = traj.num[:, 0]

    def logmag_phase(w: np.ndarray, rows: np.ndarray | slice) -> tuple[np.ndarray, np.ndarray]:
        z = zeros[rows]
        p = poles[rows]
        jw = 1j * w
        lm = (
            np.log(np.abs(lead[rows] * Kc[rows]))
            + np.sum(np.log(np.abs(jw[..., None] - z)), axis=-1)
            - np.sum(np.log(np.abs(jw[..., None] - p)), axis=-1)
            - np.log(w)
            - 0.5 * np.log(w * w + wb[rows] ** 2)
        )
        ph = (
            np.sum(np.arctan2(w[..., None] - z.imag, -z.real), axis=-1)
            - np.sum(np.arctan2(w[..., None] - p.imag, -p.real), axis=-1)
            - np.pi / 2.0
            - np.arctan2(w, wb[rows])
        )
        return lm, ph

    if grid is None:
        grid = np.logspace(-2.0, 2.5, 120)
    lw = np.log(grid)
    T = Kc.shape[0]
    allrows = np.arange(T)
    lm, _ = logmag_phase(
        np.broadcast_to(grid, (T, grid.size)),
        (allrows[:, None]),  # type: ignore[arg-type]
    )
    above = lm > 0.0
    rows, cols = np.nonzero(above[:, :-1] != above[:, 1:])
    wc = np.full(T, np.nan)
    pm = np.full(T, np.nan)
    if rows.size == 0:
        return wc, pm
    lo, hi = lw[cols].copy(), lw[cols + 1].copy()
    lo_above = above[rows, cols]
    for _ in range(iterations):
        mid = 0.5 * (lo + hi)
        m, _ = logmag_phase(np.exp(mid), rows)
        same = (m > 0.0) == lo_above
        lo = np.where(same, mid, lo)
        hi = np.where(same, hi, mid)
    w_cross = np.exp(0.5 * (lo + hi))
    _, ph = logmag_phase(w_cross, rows)
    margin = np.degrees(ph) + 180.0
    order = np.lexsort((margin, rows))
    first = np.ones(order.size, dtype=bool)
    first[1:] = rows[order][1:] != rows[order][:-1]
    keep = order[first]
    wc[rows[keep]] = w_cross[keep]
    pm[rows[keep]] = margin[keep]
    return wc, pm
