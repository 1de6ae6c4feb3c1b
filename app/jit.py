"""The optional numba compiler, for the few loops that numpy cannot do without many passes.

Each compiled loop has a numpy version that gives the same values bit for bit, and
`compile_loop` returns None where numba is not installed (``pip install trackexp[fast]``),
so that the caller runs that version. The settings are those the bit-for-bit tests rely on:
``fastmath`` off (no reassociated sum, no contracted multiply-add), numpy's error model (a
division by zero gives inf or NaN, as in numpy, not an exception) and the machine code
cached on disk beside the loop's module.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

__all__ = ["compile_loop"]


def compile_loop(fn: Callable[..., Any]) -> Callable[..., Any] | None:
    """`fn` compiled by numba, or None without numba. Callers cache the result per process
    (compiling, or loading the cached code, takes about 1.5 s the first time)."""
    try:
        import numba
    except ImportError:
        return None
    return numba.njit(cache=True, fastmath=False, error_model="numpy")(fn)
