"""The ``--lsl`` flags of ``run``, ``session`` and ``train``, and opening the sink they ask for."""

from __future__ import annotations

import argparse
import time
from typing import Any

from app.errors import UserError

__all__ = ["add_lsl_args", "check_lsl_args", "session_start", "sink_from_args"]


def add_lsl_args(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("Lab Streaming Layer")
    g.add_argument(
        "--lsl",
        action="store_true",
        help="send markers (session_start, run_start, measurement_start, press, release, "
        "fault, run_end) on an LSL outlet 'trackexp' of type Markers",
    )
    g.add_argument(
        "--lsl-state",
        action="store_true",
        help="also stream t, f_t, u, y, e, button at the loop rate (outlet 'trackexp-state', "
        "type Tracking); implies --lsl",
    )
    g.add_argument(
        "--lsl-source-id",
        metavar="ID",
        default=None,
        help="LSL source_id of the outlets (default trackexp@<host>; keep it stable so "
        "recorders re-attach)",
    )


def check_lsl_args(args: argparse.Namespace) -> None:
    """Refuse flags that cannot go together (called before anything is created)."""
    wanted = getattr(args, "lsl", False) or getattr(args, "lsl_state", False)
    if wanted and getattr(args, "fast", False):
        raise UserError(
            "--lsl with --fast: a --fast run is on a virtual clock that other recorders "
            "cannot share; drop one of the two"
        )


def sink_from_args(args: argparse.Namespace, rate_hz: float) -> Any | None:
    """The LSL sink the flags ask for, or None (its outlets close with the process)."""
    want_state = bool(getattr(args, "lsl_state", False))
    if not (getattr(args, "lsl", False) or want_state):
        return None
    check_lsl_args(args)
    from app.markers.lsl import LslSink

    return LslSink(getattr(args, "lsl_source_id", None), rate_hz if want_state else None)


def session_start(sink: Any | None, **words: Any) -> None:
    """Send ``session_start`` now (a session has no recorded instant of its own)."""
    if sink is not None:
        text = " ".join(["session_start", *(f"{k}={v}" for k, v in words.items())])
        sink.marker("session_start", time.monotonic_ns(), text)
