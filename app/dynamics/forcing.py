"""Multisine forcing function of the seed (Section II.C.1, Eq. 6, Table 2, Table 6).

``f_t(t) = sum_k A_t[k] sin(n_t[k] w_m t + phi_t[k])`` with ``w_m = 2 pi / 30 s``, evaluated in
degrees on the measurement clock (``t = 0`` starts the measurement window, the run-in is
``t < 0``), faded in with a raised-cosine ramp from the run's first sample.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

# the seed's tables live in the leaf module; re-exported here for the dynamics' users
from app.seed_tables import (
    A_T_RAD,
    BASE_PERIOD_S,
    N_T,
    REALIZATION_PHASES,
    TRAINING_REALIZATION,
)

__all__ = [
    "A_T_RAD",
    "BASE_PERIOD_S",
    "N_T",
    "REALIZATION_PHASES",
    "TRAINING_REALIZATION",
    "ForcingFunction",
]


@dataclass(frozen=True)
class ForcingFunction:
    """Sum of sines in degrees with an optional raised-cosine fade-in.

    Parameters
    ----------
    n : tuple of int
        Frequency multiples of ``2 pi / base_period_s``.
    amp_deg : tuple of float
        Amplitudes [deg].
    phase_rad : tuple of float
        Phases [rad].
    base_period_s : float
        Period of the base frequency [s].
    fade_start_t : float
        Time [s] where the fade-in starts (weight 0 at and before it); ``-inf`` for none.
    fade_s : float
        Length of the raised-cosine ramp [s]; 0 means no fade.
    """

    n: tuple[int, ...]
    amp_deg: tuple[float, ...]
    phase_rad: tuple[float, ...]
    base_period_s: float = BASE_PERIOD_S
    fade_start_t: float = -math.inf
    fade_s: float = 0.0

    def __post_init__(self) -> None:
        if not (len(self.n) == len(self.amp_deg) == len(self.phase_rad)):
            raise ValueError("n, amp_deg and phase_rad must have the same length")
        if self.base_period_s <= 0.0:
            raise ValueError("base_period_s must be positive")
        if self.fade_s < 0.0:
            raise ValueError("fade_s must be >= 0")

    @classmethod
    def for_realization(
        cls,
        realization: int,
        run_in_s: float,
        fade_s: float = 2.0,
        n: tuple[int, ...] = N_T,
        amp_rad: tuple[float, ...] = A_T_RAD,
        phases: dict[int, tuple[float, ...]] = REALIZATION_PHASES,
        base_period_s: float = BASE_PERIOD_S,
    ) -> ForcingFunction:
        """Forcing function of one realization of Table 6, faded in over the run-in.

        Parameters
        ----------
        realization : int
            Key of ``phases`` (1..5 measurement, 6 training).
        run_in_s : float
            Run-in length [s]; the run's first sample is at ``t = -run_in_s``.
        fade_s : float
            Fade-in length [s], at most ``run_in_s`` so the measurement window is untouched.
        n, amp_rad, phases, base_period_s
            The multisine definition; default the seed's Table 2 and Table 6.

        Returns
        -------
        ForcingFunction
        """
        if realization not in phases:
            raise ValueError(
                f"unknown forcing-function realization {realization}; "
                f"expected one of {sorted(phases)}"
            )
        if run_in_s < 0.0:
            raise ValueError("run_in_s must be >= 0")
        if fade_s > run_in_s:
            raise ValueError(
                f"fade-in ({fade_s} s) longer than the run-in ({run_in_s} s) "
                "would alter the measurement window"
            )
        return cls(
            n=tuple(int(k) for k in n),
            amp_deg=tuple(math.degrees(a) for a in amp_rad),
            phase_rad=tuple(float(p) for p in phases[realization]),
            base_period_s=float(base_period_s),
            fade_start_t=-float(run_in_s),
            fade_s=float(fade_s),
        )

    @cached_property
    def omega_rad_s(self) -> tuple[float, ...]:
        """Angular frequencies ``n * 2 pi / base_period_s`` [rad/s]."""
        wm = 2.0 * math.pi / self.base_period_s
        return tuple(k * wm for k in self.n)

    @cached_property
    def _terms(self) -> tuple[tuple[float, float, float], ...]:
        return tuple(zip(self.amp_deg, self.omega_rad_s, self.phase_rad, strict=True))

    @cached_property
    def _arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return (
            np.asarray(self.amp_deg, dtype=float),
            np.asarray(self.omega_rad_s, dtype=float),
            np.asarray(self.phase_rad, dtype=float),
        )

    def fade(self, t: float) -> float:
        """Fade-in weight at ``t``: 0 up to ``fade_start_t``, 1 from ``fade_start_t + fade_s``."""
        if self.fade_s <= 0.0:
            return 1.0
        x = (t - self.fade_start_t) / self.fade_s
        if x >= 1.0:
            return 1.0
        if x <= 0.0:
            return 0.0
        return 0.5 - 0.5 * math.cos(math.pi * x)

    def value(self, t: float) -> float:
        """Forcing function [deg] at time ``t`` [s]; plain math, cheap enough for every tick."""
        s = 0.0
        for a, w, p in self._terms:
            s += a * math.sin(w * t + p)
        if self.fade_s > 0.0 and t < self.fade_start_t + self.fade_s:
            s *= self.fade(t)
        return s

    def values(self, t: np.ndarray) -> np.ndarray:
        """Forcing function [deg] at the times ``t`` [s] (any shape)."""
        t = np.asarray(t, dtype=float)
        a, w, p = self._arrays
        s = np.sin(t[..., None] * w + p) @ a
        if self.fade_s > 0.0:
            x = np.clip((t - self.fade_start_t) / self.fade_s, 0.0, 1.0)
            s = s * (0.5 - 0.5 * np.cos(np.pi * x))
        out: np.ndarray = s
        return out

    def rms_deg(self) -> float:
        """RMS [deg] of the full (unfaded) multisine: ``sqrt(sum A_k^2 / 2)``."""
        return math.sqrt(sum(a * a for a in self.amp_deg) / 2.0)
