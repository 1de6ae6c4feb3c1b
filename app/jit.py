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
from typing import Any, TypeVar

_Loop = TypeVar("_Loop")

__all__ = ["LOOP_METHODS", "choose_loop", "compile_loop"]

#: Values of a ``method`` argument that picks a compiled loop or its numpy version.
LOOP_METHODS: tuple[str, ...] = ("auto", "compiled", "reference")


def compile_loop(fn: Callable[..., Any]) -> Callable[..., Any] | None:
    """`fn` compiled by numba, or None without numba. Callers cache the result per process
    (compiling, or loading the cached code, takes about 1.5 s the first time)."""
    try:
        import numba
    except ImportError:
        return None
    return numba.njit(cache=True, fastmath=False, error_model="numpy")(fn)


def choose_loop(method: str, compiled: Callable[[], _Loop | None]) -> _Loop | None:
    """The compiled loop that ``method`` asks for, or None for the numpy version.

    Parameters
    ----------
    method : {"auto", "compiled", "reference"}
        ``auto``: the compiled loop where numba is installed; ``compiled``: that loop, or an
        error; ``reference``: the numpy version (None).
    compiled : callable
        Gives the compiled loop (or a tuple of loops), or None without numba (the caller's
        cached `compile_loop`).

    Raises
    ------
    ValueError
        An unknown ``method``.
    RuntimeError
        ``compiled`` without numba.
    """
    if method not in LOOP_METHODS:
        raise ValueError(f"method must be one of {LOOP_METHODS}, got {method!r}")
    if method == "reference":
        return None
    loop = compiled()
    if loop is None and method == "compiled":
        raise RuntimeError("method='compiled' needs numba (pip install numba)")
    return loop
