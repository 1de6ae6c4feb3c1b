"""The scan reductions of a chunk in one pass per signal, compiled (numba, optional).

`run_chunk`'s numpy path builds ``Z = |s| / sigma`` for every tick of every case (400 x
12,001 doubles, 38 MB) and passes over it seven times: the division, three segment maxima,
the seed threshold's comparison, its ``any`` and its ``argmax``; for de/dt it also builds
the derivative first. Here each case's row is read once, ``z`` is formed tick by tick with
the same operations (``(e[k] - e[k-1]) / dt``, ``|x| / sigma``) and the maxima and the
first crossing are kept as it goes. A maximum does not depend on the order it is taken in,
NaN propagates as in ``ndarray.max``, and the crossing tick is the first, as ``argmax`` of
the comparison gives it; so the results are the numpy path's bit for bit
(``tests/test_simulate_speed.py``). The steady-state sigma and the ROI's RMS stay in numpy,
on the windows they need: their sums are numpy's pairwise ones.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from functools import cache
from typing import Any

import numpy as np

from app.jit import compile_loop

__all__ = ["compiled_scan", "signal_window"]


def _scan_loop(
    E: np.ndarray,
    sigma: np.ndarray,
    deriv: bool,
    dt: float,
    k0: int,
    kr: int,
    kend: int,
    has_roi: bool,
    n_seed: float,
    pre: np.ndarray,
    roi: np.ndarray,
    whole: np.ndarray,
    t_cross: np.ndarray,
    z: np.ndarray,
    mm: np.ndarray,
) -> None:
    """Per case j: the maxima before the ROI, in it and over the whole scan, and the first
    tick from ``k0`` with ``z > n_seed`` (as a time; NaN when none), as `run_chunk` has them.

    ``z`` is a buffer of one row (T): each case's ``|x| / sigma`` is formed there once and
    stays in the cache while the segments are reduced; ``mm`` one of 3, their maxima.
    """
    N, T = E.shape
    lo = min(k0, kr)
    for j in range(N):
        s = sigma[j]
        row = E[j]
        # Loops over slices from index 0, whose indices the compiler knows are not
        # negative: it then vectorises them (lanes are ticks; each element is computed
        # alone, nothing is summed). Indexing from a runtime start was 4x slower.
        if deriv:
            first = max(lo, 1)
            if lo == 0:
                z[0] = abs(0.0) / s
            cur, prev, out = row[first:], row[first - 1 : T - 1], z[first:]
            for k in range(out.size):
                out[k] = abs((cur[k] - prev[k]) / dt) / s
        else:
            cur, out = row[lo:], z[lo:]
            for k in range(out.size):
                out[k] = abs(cur[k]) / s
        # the segments before the ROI, in it and from the later of both starts to the end;
        # z >= 0 or NaN, so a maximum started at 0 is ndarray.max's (0 for an empty one)
        for i in range(3):
            if i == 0:
                a, b = k0, kr
            elif i == 1:
                a, b = (kr, kend + 1) if has_roi else (0, 0)
            else:
                a, b = max(k0, kr), T
            seg = z[a:b] if b > a else z[:0]
            m = 0.0
            nan = False
            for k in range(seg.size):
                v = seg[k]
                nan |= v != v
                m = v if v > m else m
            mm[i] = math.nan if nan else m
        pre[j] = mm[0]
        roi[j] = mm[1]
        whole[j] = mm[0] if (mm[0] > mm[2] or mm[0] != mm[0]) else mm[2]  # np.maximum
        t_cross[j] = math.nan
        scan = z[k0:]
        for k in range(scan.size):
            if scan[k] > n_seed:
                t_cross[j] = (k + k0) * dt
                break


@cache
def compiled_scan() -> Callable[..., Any] | None:
    """The compiled `_scan_loop`, or None without numba (compiled once, cached on disk)."""
    return compile_loop(_scan_loop)


def signal_window(E: np.ndarray, a: int, b: int, deriv: bool, dt: float) -> np.ndarray:
    """Columns ``a:b`` of e, or of de/dt as `run_chunk` forms it (0 at tick 0, else
    ``(e[k] - e[k-1]) / dt``), without forming the whole derivative."""
    if not deriv:
        return E[:, a:b]
    D = np.empty((E.shape[0], max(0, b - a)))
    lo = max(a, 1)
    if b > lo:
        np.subtract(E[:, lo:b], E[:, lo - 1 : b - 1], out=D[:, lo - a :])
        D[:, lo - a :] /= dt
    if a == 0 and b > 0:
        D[:, 0] = 0.0
    return D
