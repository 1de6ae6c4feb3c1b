"""``trackexp identify --time-varying``: the sliding-window identification of every record."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path

__all__ = ["run_tv"]


def run_tv(args: argparse.Namespace, records: Sequence[Path]) -> int:
    """Identify ``records`` along their runs; returns the exit status."""
    from app.identify.output_tv import run_tv_identification
    from app.identify.record import Window
    from app.identify.timevarying import TVOptions

    base = TVOptions()
    steady = Window(0.0, 30.0)
    if args.window:
        from app.identify.record import parse_window

        steady = parse_window(args.window[0])
    fit = replace(base.base.fit, max_iterations=args.max_iterations)
    options = replace(base, steady=steady, base=replace(base.base, fit=fit))
    out = run_tv_identification(records, args.out, options, jobs=args.jobs, plots=not args.no_plots)
    ok = 0
    for r in out.results:
        if r.ok:
            ok += 1
            roi = r.roi
            print(
                f"{r.record}: window {r.rows[0]['window_s']:g} s, data ROI "
                f"{roi['roi_start_s']:.1f} to {roi['roi_end_s']:.1f} s, "
                f"min phi_m {roi['phim_min_deg']:.1f} deg at {roi['t_phim_min_s']:.1f} s, "
                + _levels_text(roi)
            )
        else:
            print(f"trackexp identify: {r.message}", file=sys.stderr)
    print(f"identified {ok} of {len(out.results)} records along the run in {out.seconds:.1f} s")
    print(f"tables: {out.files['identification_tv']}, {out.files['roi_tv']}")
    if ok == 0:
        print("trackexp identify: error: no record could be identified", file=sys.stderr)
        return 2
    return 0


def _levels_text(roi: dict[str, float]) -> str:
    # the transition fit's verdict, in the words of the roi_tv.csv columns
    if roi["transition"] == 1.0:
        delay = (
            f", tau_e {roi['tau_e_before_s']:.3f} -> {roi['tau_e_after_s']:.3f} s"
            if roi["delay_changes"] == 1.0
            else ""
        )
        return (
            f"K_p {roi['Kp_before']:.2f} -> {roi['Kp_after']:.2f} "
            f"(+-{roi['Kp_after_se']:.2f}) centred at {roi['t_half_s']:.1f} s{delay}"
        )
    if roi["transition"] == 0.0:
        return f"no change of the pilot (K_p {roi['Kp_before']:.2f})"
    return "transition fit failed"
