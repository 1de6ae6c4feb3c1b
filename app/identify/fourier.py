"""Non-parametric identification at the forcing frequencies (describing functions).

The multisine excites only the frequencies ``w_k = n_k 2 pi / T``; over a whole number of
periods ``T`` the discrete Fourier transform of a sampled signal at those frequencies is free of
leakage from the other forcing lines, so ``H_p(j w_k) = U(w_k) / E(w_k)`` and
``H_OL(j w_k) = Y(w_k) / E(w_k)`` are the classical describing-function estimates.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = [
    "DescribingFunctions",
    "crossover_from_points",
    "describing_functions",
    "fourier_coefficients",
    "whole_periods",
]


def whole_periods(t: np.ndarray, t0: float, t1: float, period_s: float) -> tuple[int, int, int]:
    """Samples ``[i0, i1)`` that span the largest whole number of periods from ``t0`` in ``[t0, t1)``.

    Parameters
    ----------
    t : ndarray
        Sample times [s], increasing, on a uniform grid.
    t0, t1 : float
        Window [s].
    period_s : float
        Period of the multisine [s].

    Returns
    -------
    i0, i1 : int
        Sample indices; ``i1 - i0`` is ``periods * period_s * rate``.
    periods : int
        Number of whole periods (0 if the window is shorter than one period).
    """
    periods = math.floor((t1 - t0) / period_s + 1e-9)
    dt = float(t[1] - t[0])
    i0 = int(np.searchsorted(t, t0 - 0.5 * dt))
    n = round(periods * period_s / dt)
    return i0, i0 + n, periods


def fourier_coefficients(x: np.ndarray, t: np.ndarray, omega: np.ndarray) -> np.ndarray:
    """Complex amplitudes ``X_k = (2/N) sum_n x[n] exp(-j w_k t_n)``.

    For ``x = A sin(w_k t + phi)`` sampled over whole periods this is ``A exp(j (phi - pi/2))``,
    i.e. the phasor whose imaginary-axis convention matches ``H(j w)``.

    Parameters
    ----------
    x, t : ndarray
        Samples and their times [s] (whole periods of every ``w_k``).
    omega : ndarray
        Frequencies [rad/s].

    Returns
    -------
    ndarray of complex, shape ``omega.shape``
    """
    x = np.asarray(x, dtype=float)
    t = np.asarray(t, dtype=float)
    w = np.asarray(omega, dtype=float)
    basis = np.exp(-1j * np.outer(w, t))
    return (2.0 / x.size) * (basis @ x)


@dataclass(frozen=True)
class DescribingFunctions:
    """Describing functions at the forcing frequencies.

    Attributes
    ----------
    omega : ndarray
        Forcing frequencies [rad/s].
    E, U, Y : ndarray of complex
        Fourier coefficients of e, u, y [deg].
    periods : int
        Whole periods used.
    """

    omega: np.ndarray
    E: np.ndarray
    U: np.ndarray
    Y: np.ndarray
    periods: int

    @property
    def Hp(self) -> np.ndarray:
        """Pilot describing function ``U / E``."""
        return self.U / self.E

    @property
    def Hol(self) -> np.ndarray:
        """Open-loop describing function ``Y / E``."""
        return self.Y / self.E


def describing_functions(
    t: np.ndarray,
    e: np.ndarray,
    u: np.ndarray,
    y: np.ndarray,
    omega: np.ndarray,
    i0: int,
    i1: int,
    periods: int,
) -> DescribingFunctions:
    """Fourier coefficients of e, u, y over samples ``[i0, i1)`` (whole periods)."""
    sl = slice(i0, i1)
    w = np.asarray(omega, dtype=float)
    return DescribingFunctions(
        omega=w,
        E=fourier_coefficients(e[sl], t[sl], w),
        U=fourier_coefficients(u[sl], t[sl], w),
        Y=fourier_coefficients(y[sl], t[sl], w),
        periods=periods,
    )


def unwrapped_phase_deg(H: np.ndarray) -> np.ndarray:
    """Phase [deg] unwrapped along frequency, the first point taken in (-270, 90].

    Why (-270, 90]: an open loop with an integrator starts near -90 deg at the lowest forcing
    frequency; any 360-degree branch there would shift the phase margin by a full turn.
    """
    ph = np.unwrap(np.angle(H))
    first = float(ph[0])
    target = -float(np.remainder(-first - 1.5 * np.pi, 2.0 * np.pi)) + 0.5 * np.pi
    return np.degrees(ph + (target - first))


def crossover_from_points(omega: np.ndarray, Hol: np.ndarray) -> tuple[float, float]:
    """Crossover and phase margin from open-loop points by interpolation.

    The first pair of neighbouring forcing frequencies where ``|H_OL|`` goes from >= 1 to < 1
    brackets the crossover; ``ln |H_OL|`` is interpolated linearly in ``ln w`` to find
    ``w_c`` (a straight line on the Bode magnitude plot), the unwrapped phase linearly in
    ``ln w`` at ``w_c``, and ``phi_m = 180 deg + phase(w_c)``.

    Parameters
    ----------
    omega : ndarray
        Forcing frequencies [rad/s], increasing.
    Hol : ndarray of complex
        Open-loop describing function at ``omega``.

    Returns
    -------
    w_c : float
        Crossover [rad/s]; nan if ``|H_OL|`` does not cross 1 between the forcing frequencies.
    phi_m_deg : float
        Phase margin [deg]; nan likewise.
    """
    lw = np.log(np.asarray(omega, dtype=float))
    lm = np.log(np.abs(Hol))
    ph = unwrapped_phase_deg(np.asarray(Hol))
    for k in range(lw.size - 1):
        if lm[k] >= 0.0 > lm[k + 1]:
            frac = lm[k] / (lm[k] - lm[k + 1])
            lwc = lw[k] + frac * (lw[k + 1] - lw[k])
            phase = ph[k] + frac * (ph[k + 1] - ph[k])
            return float(math.exp(lwc)), float(180.0 + phase)
    return math.nan, math.nan


def model_crossover(
    Kp: float,
    tau_L: float,
    tau_e: float,
    w_nm: float,
    zeta_nm: float,
    Kc: float,
    wb: float,
    w_min: float = 1e-2,
    w_max: float = 1e3,
) -> tuple[float, float]:
    """First (lowest) gain crossover of Eq. 3 times ``K_c / (s (s + w_b))`` and its margin.

    Why the first and not the smallest margin (`app.pilot.model.open_loop_margins`, MATLAB's
    ``margin``): a lightly damped neuromuscular peak (the seed's zeta_nm 0.28-0.36) can lift
    ``|H_OL|`` back above 1 near w_nm; the manual-control crossover, and the non-parametric
    one above, is where the loop gain first falls through 1. The phase is summed from the
    factors, so it is unwrapped exactly.

    Returns
    -------
    w_c : float
        [rad/s], nan if ``|H_OL|`` does not cross 1 in ``[w_min, w_max]``.
    phi_m_deg : float
    """
    from scipy.optimize import brentq

    def logmag(w: float) -> float:
        s = 1j * w
        h = Kp * (tau_L * s + 1.0) * w_nm**2 / (s * s + 2 * zeta_nm * w_nm * s + w_nm**2)
        return math.log(abs(h * Kc / (s * (s + wb))))

    grid = np.logspace(math.log10(w_min), math.log10(w_max), 1200)
    lm = np.array([logmag(float(w)) for w in grid])
    idx = np.nonzero((lm[:-1] >= 0.0) & (lm[1:] < 0.0))[0]
    if idx.size == 0:
        return math.nan, math.nan
    k = int(idx[0])
    wc = float(brentq(logmag, grid[k], grid[k + 1], xtol=1e-12, rtol=1e-12))
    phase = (
        math.atan(tau_L * wc)
        - wc * tau_e
        - math.atan2(2 * zeta_nm * w_nm * wc, w_nm**2 - wc**2)
        - math.pi / 2
        - math.atan2(wc, wb)
    )
    return wc, 180.0 + math.degrees(phase)
