"""Matrix exponential of many small matrices at once (Higham 2005, scaling and squaring).

``scipy.linalg.expm`` loops over a batch in Python (about 1 ms per 5x5 matrix); the study needs
one exponential per tick and pilot sigmoid (12,001 x 15). This is the same [13/13] Pade
approximant with scaling and squaring, written with batched ``matmul`` and ``solve``; the
scaling is chosen per matrix, so each result is what the unbatched algorithm would give.
"""

from __future__ import annotations

import numpy as np

__all__ = ["expm_batch"]

_THETA13 = 5.371920351148152
_B13 = (
    64764752532480000.0,
    32382376266240000.0,
    7771770303897600.0,
    1187353796428800.0,
    129060195264000.0,
    10559470521600.0,
    670442572800.0,
    33522128640.0,
    1323241920.0,
    40840800.0,
    960960.0,
    16380.0,
    182.0,
    1.0,
)


def _pade13(A: np.ndarray) -> np.ndarray:
    b = _B13
    ident = np.broadcast_to(np.eye(A.shape[-1]), A.shape)
    A2 = A @ A
    A4 = A2 @ A2
    A6 = A4 @ A2
    U = A @ (
        A6 @ (b[13] * A6 + b[11] * A4 + b[9] * A2)
        + b[7] * A6
        + b[5] * A4
        + b[3] * A2
        + b[1] * ident
    )
    V = (
        A6 @ (b[12] * A6 + b[10] * A4 + b[8] * A2)
        + b[6] * A6
        + b[4] * A4
        + b[2] * A2
        + b[0] * ident
    )
    return np.linalg.solve(V - U, V + U)


def expm_batch(M: np.ndarray) -> np.ndarray:
    """``exp(M[i])`` for every matrix of a batch.

    Parameters
    ----------
    M : ndarray, shape (K, n, n)

    Returns
    -------
    ndarray, shape (K, n, n)
    """
    M = np.asarray(M, dtype=float)
    out = np.empty_like(M)
    norm1 = np.abs(M).sum(axis=-2).max(axis=-1)
    with np.errstate(divide="ignore"):
        s = np.maximum(0, np.ceil(np.log2(norm1 / _THETA13))).astype(int)
    for sv in np.unique(s):
        sel = s == sv
        R = _pade13(M[sel] / 2.0 ** int(sv))
        for _ in range(int(sv)):
            R = R @ R
        out[sel] = R
    return out
