"""Vectorised closed-loop kernel: many cases of one frequency-domain case in lock-step.

The compensatory loop of the seed's Fig. 1 at the study step ``dt``, every block by its exact
zero-order-hold discretisation with the parameters of the current tick:

- pilot: ``x_p[k+1] = Ad_p[k] x_p[k] + Bd_p[k] e_in[k]``, ``u[k] = C_p[k] x_p[k] + n[k]``
  (``e_in = e`` for the Pade pilot, whose delay lives in its states; ``e`` delayed by
  ``d[k]`` samples with linear interpolation for the exact delay);
- remnant: unit-intensity white noise held over the step through ``1 / (tau_n s + 1)^2``,
  times ``K_n[k]`` (``n = K_n r_2``);
- controlled element: ``app.dynamics.controlled_element.zoh_matrices_batch`` per tick,
  ``y[k] = y_gain[k] x_2[k]`` (``y_gain = K_c`` when the gain is on the output, Eq. A.3).

The tick coefficients are shared by every case of a batch (they depend only on the
frequency-domain case); cases differ only in their forcing function and noise, so a tick is a
fixed, short sequence of elementwise numpy operations on arrays over cases. Elementwise
operations (no BLAS) make every case's result independent of the batch it is computed in.

Two implementations of the same arithmetic:

- :func:`simulate_batch_reference`, the per-tick numpy loop (about 65 numpy calls per tick,
  whose Python overhead is most of a chunk's time);
- a compiled loop (numba, optional dependency, ``pip install trackexp[fast]``) that performs,
  for every case, the very same IEEE operations in the very same order (no ``fastmath``, so
  no reassociation and no fused multiply-add): its results are bit-identical to the reference.

:func:`simulate_batch` uses the compiled loop when numba imports and falls back to the
reference otherwise; ``method`` picks one explicitly.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import cache
from typing import Any, Literal

import numpy as np

from app.jit import LOOP_METHODS, choose_loop, compile_loop

__all__ = ["KERNEL_METHODS", "LoopCoefficients", "simulate_batch", "simulate_batch_reference"]

#: Values of ``simulate_batch(method=...)``.
KERNEL_METHODS: tuple[str, ...] = LOOP_METHODS


@dataclass(frozen=True)
class LoopCoefficients:
    """Per-tick coefficients of the discretised loop, shared by a batch of cases.

    Attributes
    ----------
    pilot_Ad : ndarray, shape (T, n, n)
    pilot_Bd : ndarray, shape (T, n)
    pilot_C : ndarray, shape (T, n)
        Pilot state-space per tick (output matrix already includes ``K_p x``).
    delay_steps : ndarray, shape (T,), or None
        Input delay of the pilot in samples (exact-delay pilot); None for the Pade pilot.
    ce_Ad : ndarray, shape (T, 2, 2)
    ce_Bd : ndarray, shape (T, 2)
        CE ZOH matrices per tick (state ``(y', y)`` up to ``y_gain``).
    y_gain : ndarray, shape (T,)
        Output gain of the CE per tick.
    rem_Ad : ndarray, shape (2, 2)
    rem_Bd : ndarray, shape (2,)
        Remnant filter ZOH matrices (time-invariant).
    Kn : ndarray, shape (T,)
        Remnant gain per tick for unit per-case scale.
    """

    pilot_Ad: np.ndarray
    pilot_Bd: np.ndarray
    pilot_C: np.ndarray
    delay_steps: np.ndarray | None
    ce_Ad: np.ndarray
    ce_Bd: np.ndarray
    y_gain: np.ndarray
    rem_Ad: np.ndarray
    rem_Bd: np.ndarray
    Kn: np.ndarray

    @property
    def n_steps(self) -> int:
        """Number of ticks T."""
        return int(self.y_gain.shape[0])


def simulate_batch_reference(
    coef: LoopCoefficients, forcing: np.ndarray, noise: np.ndarray
) -> np.ndarray:
    """The per-tick numpy loop: :func:`simulate_batch` with ``method="reference"``.

    Parameters
    ----------
    coef : LoopCoefficients
    forcing : ndarray, shape (T, N)
        Forcing function per tick and case [deg].
    noise : ndarray, shape (T, N)
        Remnant input per tick and case: white noise already scaled to unit intensity
        (``/ sqrt(dt)``) and by the case's remnant scale.

    Returns
    -------
    ndarray, shape (T, N)
        Error ``e = f_t - y`` at every tick [deg]. All states start at rest.
    """
    T = coef.n_steps
    if forcing.shape != noise.shape or forcing.shape[0] != T:
        raise ValueError("forcing and noise must both have shape (T, N)")
    N = forcing.shape[1]
    n = coef.pilot_Ad.shape[1]
    Ad = coef.pilot_Ad.tolist()
    Bd = coef.pilot_Bd.tolist()
    Cp = coef.pilot_C.tolist()
    ceA = coef.ce_Ad.tolist()
    ceB = coef.ce_Bd.tolist()
    yg = coef.y_gain.tolist()
    Kn = coef.Kn.tolist()
    (ra11, ra12), (ra21, ra22) = coef.rem_Ad.tolist()
    rb1, rb2 = coef.rem_Bd.tolist()
    delay = None if coef.delay_steps is None else coef.delay_steps.tolist()

    E = np.empty((T, N))
    p = [np.zeros(N) for _ in range(n)]
    x1 = np.zeros(N)
    x2 = np.zeros(N)
    r1 = np.zeros(N)
    r2 = np.zeros(N)
    zero = np.zeros(N)
    rng = range(n)
    for k in range(T):
        e = forcing[k] - yg[k] * x2
        E[k] = e
        if delay is None:
            ein = e
        else:
            d = delay[k]
            kd = int(d)
            fr = d - kd
            i0 = k - kd
            e0 = E[i0] if i0 >= 0 else zero
            e1 = E[i0 - 1] if i0 - 1 >= 0 else zero
            ein = e0 + fr * (e1 - e0)
        c = Cp[k]
        A = Ad[k]
        b = Bd[k]
        if n == 4:
            # Unrolled (the Pade pilot): same left-to-right order as the general branch, so
            # both give identical numbers.
            p0, p1, p2, p3 = p
            u = Kn[k] * r2 + c[0] * p0 + c[1] * p1 + c[2] * p2 + c[3] * p3
            a0, a1, a2, a3 = A
            p = [
                b[0] * ein + a0[0] * p0 + a0[1] * p1 + a0[2] * p2 + a0[3] * p3,
                b[1] * ein + a1[0] * p0 + a1[1] * p1 + a1[2] * p2 + a1[3] * p3,
                b[2] * ein + a2[0] * p0 + a2[1] * p1 + a2[2] * p2 + a2[3] * p3,
                b[3] * ein + a3[0] * p0 + a3[1] * p1 + a3[2] * p2 + a3[3] * p3,
            ]
        else:
            u = Kn[k] * r2
            for j in rng:
                u = u + c[j] * p[j]
            p = [sum((A[i][j] * p[j] for j in rng), b[i] * ein) for i in rng]
        (a11, _a12), (a21, _a22) = ceA[k]
        b1, b2 = ceB[k]
        x1, x2 = a11 * x1 + b1 * u, x2 + a21 * x1 + b2 * u
        w = noise[k]
        r1, r2 = ra11 * r1 + ra12 * r2 + rb1 * w, ra21 * r1 + ra22 * r2 + rb2 * w
    return E


def _compiled_loop(
    pA: np.ndarray,
    pB: np.ndarray,
    pC: np.ndarray,
    delay: np.ndarray,
    has_delay: bool,
    ceA: np.ndarray,
    ceB: np.ndarray,
    yg: np.ndarray,
    remA: np.ndarray,
    remB: np.ndarray,
    Kn: np.ndarray,
    F: np.ndarray,
    W: np.ndarray,
    Et: np.ndarray,
) -> None:
    # Every expression below is the reference's, term for term and left to right; the
    # reference's unrolled n == 4 branch has the same order as this general one. The error
    # is written case-major (Et is (N, T)): the chunk's reductions want one row per case.
    # Why blocks: F, W and Et are case-major, so one tick of 400 cases touches 1,200
    # pages, and a tick at a time spent its time in TLB misses. A block of ticks is moved
    # to and from tick-major buffers once, a contiguous run per case. Inside a block each
    # step is a loop over the cases on contiguous arrays (SIMD lanes are cases: every
    # case's arithmetic stays the same operations in the same order).
    T, N = F.shape
    n = pA.shape[1]
    BK = 32
    Fb = np.empty((BK, N))
    Wb = np.empty((BK, N))
    Eb = np.empty((BK, N))
    p = np.zeros((n, N))
    pn = np.empty((n, N))
    x1 = np.zeros(N)
    x2 = np.zeros(N)
    r1 = np.zeros(N)
    r2 = np.zeros(N)
    ein = np.empty(N)
    u = np.empty(N)
    ra11 = remA[0, 0]
    ra12 = remA[0, 1]
    ra21 = remA[1, 0]
    ra22 = remA[1, 1]
    rb1 = remB[0]
    rb2 = remB[1]
    for k0 in range(0, T, BK):
        nb = min(BK, T - k0)
        for j in range(N):
            for kk in range(nb):
                Fb[kk, j] = F[k0 + kk, j]
                Wb[kk, j] = W[k0 + kk, j]
        for kk in range(nb):
            k = k0 + kk
            ygk = yg[k]
            knk = Kn[k]
            a11 = ceA[k, 0, 0]
            a21 = ceA[k, 1, 0]
            b1 = ceB[k, 0]
            b2 = ceB[k, 1]
            for j in range(N):
                Eb[kk, j] = Fb[kk, j] - ygk * x2[j]
            if has_delay:
                d = delay[k]
                kd = int(d)
                fr = d - kd
                i0 = k - kd
                for j in range(N):
                    # the error kd and kd + 1 ticks ago: in this block's buffer, or written out
                    if i0 >= k0:
                        e0 = Eb[i0 - k0, j]
                    elif i0 >= 0:
                        e0 = Et[j, i0]
                    else:
                        e0 = 0.0
                    if i0 - 1 >= k0:
                        e1 = Eb[i0 - 1 - k0, j]
                    elif i0 - 1 >= 0:
                        e1 = Et[j, i0 - 1]
                    else:
                        e1 = 0.0
                    ein[j] = e0 + fr * (e1 - e0)
            else:
                for j in range(N):
                    ein[j] = Eb[kk, j]
            for j in range(N):
                u[j] = knk * r2[j]
            for i in range(n):
                c = pC[k, i]
                for j in range(N):
                    u[j] = u[j] + c * p[i, j]
            for i in range(n):
                b = pB[k, i]
                for j in range(N):
                    pn[i, j] = b * ein[j]
                for m in range(n):
                    a = pA[k, i, m]
                    for j in range(N):
                        pn[i, j] = pn[i, j] + a * p[m, j]
            for i in range(n):
                for j in range(N):
                    p[i, j] = pn[i, j]
            for j in range(N):
                x1o = x1[j]
                x1[j] = a11 * x1o + b1 * u[j]
                x2[j] = x2[j] + a21 * x1o + b2 * u[j]
            for j in range(N):
                w = Wb[kk, j]
                r1o = r1[j]
                r2o = r2[j]
                r1[j] = ra11 * r1o + ra12 * r2o + rb1 * w
                r2[j] = ra21 * r1o + ra22 * r2o + rb2 * w
        for j in range(N):
            for kk in range(nb):
                Et[j, k0 + kk] = Eb[kk, j]


@cache
def _compiled() -> Callable[..., Any] | None:
    """The numba-compiled loop, or None without numba (compiled once per process)."""
    return compile_loop(_compiled_loop)


def simulate_batch(
    coef: LoopCoefficients,
    forcing: np.ndarray,
    noise: np.ndarray,
    method: Literal["auto", "compiled", "reference"] = "auto",
) -> np.ndarray:
    """Run a batch of cases through the loop and return their tracking error.

    Parameters
    ----------
    coef : LoopCoefficients
    forcing : ndarray, shape (T, N)
        Forcing function per tick and case [deg].
    noise : ndarray, shape (T, N)
        Remnant input per tick and case: white noise already scaled to unit intensity
        (``/ sqrt(dt)``) and by the case's remnant scale.
    method : {"auto", "compiled", "reference"}
        ``compiled`` needs numba; ``auto`` uses it when it imports, else the reference.
        Both give bit-identical results (module docstring).

    Returns
    -------
    ndarray, shape (T, N)
        Error ``e = f_t - y`` at every tick [deg]. All states start at rest. The compiled
        loop returns the transpose of a C-contiguous ``(N, T)`` array.
    """
    loop = choose_loop(method, _compiled)
    if loop is None:
        return simulate_batch_reference(coef, forcing, noise)
    T = coef.n_steps
    if forcing.shape != noise.shape or forcing.shape[0] != T:
        raise ValueError("forcing and noise must both have shape (T, N)")
    f64 = np.float64
    # Case-major storage; the (T, N) result is its transpose (a view, no copy).
    Et = np.empty(forcing.shape[::-1])
    delay = coef.delay_steps
    loop(
        np.ascontiguousarray(coef.pilot_Ad, dtype=f64),
        np.ascontiguousarray(coef.pilot_Bd, dtype=f64),
        np.ascontiguousarray(coef.pilot_C, dtype=f64),
        np.zeros(T) if delay is None else np.ascontiguousarray(delay, dtype=f64),
        delay is not None,
        np.ascontiguousarray(coef.ce_Ad, dtype=f64),
        np.ascontiguousarray(coef.ce_Bd, dtype=f64),
        np.ascontiguousarray(coef.y_gain, dtype=f64),
        np.ascontiguousarray(coef.rem_Ad, dtype=f64),
        np.ascontiguousarray(coef.rem_Bd, dtype=f64),
        np.ascontiguousarray(coef.Kn, dtype=f64),
        # Any strides: a transposed case-major input is read in place.
        np.asarray(forcing, dtype=f64),
        np.asarray(noise, dtype=f64),
        Et,
    )
    return Et.T
