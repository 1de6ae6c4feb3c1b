"""The sigmoid parameter function of the seed (Eq. 2).

``P(t) = P1 + (P2 - P1) / (1 + exp(-G (t - M)))``. ``G = 0`` is the convention of the run
tables for "no transition" and gives ``P1`` everywhere (not the mathematical midpoint).
"""

from __future__ import annotations

import math
from typing import overload

import numpy as np
from scipy.special import expit

__all__ = ["sigmoid", "sigmoid_weight", "transition_time"]


def _weight_scalar(t: float, G: float, M: float) -> float:
    if G == 0.0:
        return 0.0
    x = G * (t - M)
    # Split on the sign so that exp never overflows (G = 100, |t - M| = 50 gives x = -5000).
    if x >= 0.0:
        return 1.0 / (1.0 + math.exp(-x))
    ex = math.exp(x)
    return ex / (1.0 + ex)


@overload
def sigmoid_weight(t: float, G: float, M: float) -> float: ...
@overload
def sigmoid_weight(t: np.ndarray, G: float, M: float) -> np.ndarray: ...
def sigmoid_weight(t: float | np.ndarray, G: float, M: float) -> float | np.ndarray:
    """Fraction of the transition completed at time ``t`` (0 before, 1 after).

    Parameters
    ----------
    t : float or ndarray
        Time [s].
    G : float
        Rate of transition [1/s]; 0 means no transition (weight 0 everywhere).
    M : float
        Centre of the sigmoid, moment of maximum rate [s].

    Returns
    -------
    float or ndarray
        ``1 / (1 + exp(-G (t - M)))``, computed without overflow.
    """
    if isinstance(t, np.ndarray):
        if G == 0.0:
            return np.zeros_like(t, dtype=float)
        w: np.ndarray = expit(G * (t - M))
        return w
    return _weight_scalar(float(t), float(G), float(M))


@overload
def sigmoid(t: float, p1: float, p2: float, G: float, M: float) -> float: ...
@overload
def sigmoid(t: np.ndarray, p1: float, p2: float, G: float, M: float) -> np.ndarray: ...
def sigmoid(t: float | np.ndarray, p1: float, p2: float, G: float, M: float) -> float | np.ndarray:
    """Parameter value on the sigmoid from ``p1`` to ``p2`` (seed Eq. 2).

    Parameters
    ----------
    t : float or ndarray
        Time [s] (measurement clock).
    p1, p2 : float
        Initial and final values.
    G : float
        Rate of transition [1/s]; ``G == 0`` means no transition and returns ``p1``.
    M : float
        Centre of the transition [s]; ``P(M)`` is the midpoint ``(p1 + p2) / 2``.

    Returns
    -------
    float or ndarray
        ``P(t)``, same shape as ``t``.
    """
    w = sigmoid_weight(t, G, M)
    return p1 + (p2 - p1) * w


def transition_time(fraction: float, G: float, M: float) -> float:
    """Time at which the sigmoid has completed ``fraction`` of its transition.

    Parameters
    ----------
    fraction : float
        In (0, 1); e.g. 0.05 and 0.95 bound the seed's transition time ``T_tr``.
    G : float
        Rate of transition [1/s], non-zero.
    M : float
        Centre of the sigmoid [s].

    Returns
    -------
    float
        ``M + ln(fraction / (1 - fraction)) / G``.
    """
    if not 0.0 < fraction < 1.0:
        raise ValueError(f"fraction must be in (0, 1), got {fraction}")
    if G == 0.0:
        raise ValueError("G = 0 has no transition")
    return M + math.log(fraction / (1.0 - fraction)) / G
