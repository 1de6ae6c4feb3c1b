"""``trackexp timing-check``: the real loop on this rig for N seconds, judged against the lab's limits.

Run it on the lab machine before a session (like Expyriment's test suite or
DUECA's timing view): the same loop process, stick and screen as a session,
a record kept of the check itself, and a verdict.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from app.cli.common import add_config_args, add_stick_args, load_configs

#: a short run-in, faded in over its whole length, so the check's window is nearly all of it
_RUN_IN_S = 2.0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "timing-check",
        help="check the loop's timing on this machine against the lab file's limits",
        description="Run the real-time loop for --seconds with the configured stick and screen, "
        "report lateness, missed ticks, work per tick, frame intervals, dropped frames and input "
        "age, and pass or fail against timing_limits of the lab file (exit 0 pass, 1 fail).",
    )
    p.add_argument("--seconds", type=float, default=20.0, help="length of the check (default 20 s)")
    p.add_argument(
        "--screen",
        choices=("offscreen", "none", "window", "fullscreen"),
        default=None,
        help="display during the check (default: the lab file's)",
    )
    p.add_argument("--monitor", type=int, default=None, help="monitor index for window/fullscreen")
    p.add_argument("--out", type=Path, default=None, help="keep the check's record in this folder")
    add_stick_args(p)
    add_config_args(p)
    p.set_defaults(func=run, auto=True, fast=False)


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from app.cli.common import check_finite, open_presenter
    from app.record.hdf5 import read_record
    from app.run.execute import RunOptions, execute_run
    from app.run.plan import RunPlan

    # the measurement window is at most an hour (experiment.measurement_s)
    check_finite(args.seconds, "--seconds", _RUN_IN_S + 1, 3600 + _RUN_IN_S, " s")
    args.set = [
        *args.set,
        f"experiment.measurement_s={args.seconds - _RUN_IN_S}",
        f"experiment.M_s={(args.seconds - _RUN_IN_S) / 2}",
        f"experiment.steady_state_s={(args.seconds - _RUN_IN_S) / 2}",
        f"experiment.forcing.fade_in_s={_RUN_IN_S}",
    ]
    exp, lab = load_configs(args)
    limits = lab.timing_limits
    plan = RunPlan("compensatory", exp.G_values[0], 1, _RUN_IN_S, participant="timing-check")
    opts = RunOptions(stick=lab.stick.source, fast=False, auto=True)
    with tempfile.TemporaryDirectory() as tmp:
        out = args.out or Path(tmp)
        with open_presenter(lab, plan.display) as presenter:
            res = execute_run(plan, exp, lab, out, opts, presenter, stem="timing_check")
        assert res.path is not None and res.timing is not None
        rec = read_record(res.path)
        kept = res.path if args.out else None
    st = res.timing
    period_us = 1e6 / lab.loop.rate_hz
    age = rec["input/age_s"]
    age = age[np.isfinite(age)] * 1e3
    print(
        f"timing check: {st.ticks} ticks at {lab.loop.rate_hz} Hz ({args.seconds:g} s), "
        f"stick {lab.stick.source}, screen {lab.screen.mode}"
    )
    print(
        f"  lateness    median {st.lateness_median_us:.1f} us  p99 {st.lateness_p99_us:.1f} us  "
        f"p99.9 {st.lateness_p999_us:.1f} us  max {st.lateness_max_us:.1f} us"
    )
    print(
        f"  late ticks  > 1 ms: {st.late_1ms}   > 1 period ({period_us:.0f} us): {st.late_period}   "
        f"missed: {st.missed}"
    )
    print(
        f"  work        median {st.work_median_us:.1f} us  p99 {st.work_p99_us:.1f} us  "
        f"max {st.work_max_us:.1f} us"
    )
    if age.size:
        print(f"  input age   median {np.median(age):.2f} ms  p99 {np.percentile(age, 99):.2f} ms")
    dropped_pct = 0.0
    if res.frame_summary:
        print(f"  frames      {res.frame_summary}")
        n_frames = len(rec["frames/flip_ns"])
        dropped_pct = 100.0 * res.dropped_frames / max(n_frames, 1)
    if res.steal_ms == res.steal_ms:  # NaN: the kernel does not say
        print(
            f"  host steal  {res.steal_ms:.0f} ms of CPU time taken by the hypervisor during the "
            "run (0 on a machine of its own; see docs/realtime.md)"
        )
    print("  real-time settings: " + ", ".join(f"{k} {v}" for k, v in res.realtime.items()))
    faults = [f for f in res.faults if f[1] != "recovered"]
    for t, kind, detail in res.faults:
        print(f"  input event at t = {t:.3f} s: {kind}: {detail}")
    checks = [
        (
            "p99 lateness",
            st.lateness_p99_us <= limits.p99_lateness_us,
            f"{st.lateness_p99_us:.1f} us <= {limits.p99_lateness_us:g} us",
        ),
        (
            "max lateness",
            st.lateness_max_us <= limits.max_lateness_ms * 1e3,
            f"{st.lateness_max_us / 1e3:.2f} ms <= {limits.max_lateness_ms:g} ms",
        ),
        (
            "missed ticks",
            st.missed <= limits.max_missed_ticks,
            f"{st.missed} <= {limits.max_missed_ticks}",
        ),
        (
            "dropped frames",
            dropped_pct <= limits.max_dropped_frames_pct,
            f"{dropped_pct:.2f} % <= {limits.max_dropped_frames_pct:g} %",
        ),
        (
            "input",
            not faults,
            "no input faults" if not faults else f"{len(faults)} faults",
        ),
    ]
    ok = True
    for name, passed, text in checks:
        ok &= passed
        print(f"  [{'PASS' if passed else 'FAIL'}] {name}: {text}")
    if kept:
        print(f"record: {kept}")
    print("PASS" if ok else "FAIL")
    return 0 if ok else 1
