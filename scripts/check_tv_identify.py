"""Known-answer spread of ``identify --time-varying``: bias and spread per G and VAF.

Simulates records of a known time-varying pilot with the tests' independent discrete closed
loop (tests/tv_sim.py), identifies them along the run and prints, per G and remnant level,
mean and standard deviation over the seeds of: the K_p half-change time minus the truth
(sliding windows) and the transition fit's centre minus the truth, K_p before (sliding
windows) and after (the transition fit; the sliding windows' median over t >= 44 s beside
it) relative to the truth, the after level's reported standard error and its Cramer-Rao
bound (median), how many records have K_p after within 10 %, the data ROI start minus the
true one, the chosen window, how many records BIC gave a delay that moves with the change
and the mean delay after it. ``--tau-e-after 0.38`` simulates a pilot whose delay grows with
the change (0.24 -> 0.38 s, as the seed's VAR rules and the app's participant have it).
Usage::

    python scripts/check_tv_identify.py [--seeds 10] [--jobs 2] [--tau-e-after S]
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

GS = (0.5, 2.94, 100.0)
VAFS = (95.0, 80.0, 65.0)


def one(args: tuple[float, float, int, str, float]) -> dict[str, float]:
    import tv_sim

    return tv_sim.known_answer(*args)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--tau-e-after", type=float, default=0.24)
    a = ap.parse_args()
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    load0, t0 = os.getloadavg()[0], time.monotonic()
    with tempfile.TemporaryDirectory() as d:
        work = [
            (G, vaf, s, d, a.tau_e_after) for G in GS for vaf in VAFS for s in range(1, a.seeds + 1)
        ]
        with ProcessPoolExecutor(a.jobs) as pool:
            rows = list(pool.map(one, work))
    print(
        f"seeds {a.seeds}; {time.monotonic() - t0:.0f} s; load average {load0:.1f} before, "
        f"{os.getloadavg()[0]:.1f} after; true centre M+dM = 37 s; delay 0.24 -> "
        f"{a.tau_e_after:g} s"
    )
    print(
        "| G | VAF % | ok | half-change - true [s] | centre - true [s] | K_p before [%] "
        "| K_p after [%] | se [%] | bound [%] | within 10 % | K_p after, sliding [%] "
        "| ROI start - true [s] | both no ROI | window [s] | delay moved | delay after [s] |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for G in GS:
        for vaf in VAFS:
            rs = [r for r in rows if r["G"] == G and r["vaf"] == vaf and r["ok"]]

            def vals(k: str, rs: list[dict[str, float]] = rs) -> np.ndarray:
                v = np.array([r[k] for r in rs], dtype=float)
                return v[np.isfinite(v)]

            def ms(k: str) -> str:
                v = vals(k)
                if v.size == 0:
                    return "-"
                return f"{v.mean():+.2f} +- {v.std(ddof=1) if v.size > 1 else 0:.2f} (n {v.size})"

            within = int(np.sum(np.abs(vals("after")) <= 10.0))
            both = sum(r["roi_both_none"] for r in rs)
            print(
                f"| {G:g} | {vaf:g} | {len(rs)} | {ms('dcentre')} | {ms('dhalf')} | "
                f"{ms('before')} | {ms('after')} | {np.median(vals('after_se')):.1f} | "
                f"{np.median(vals('crb')) if vals('crb').size else float('nan'):.1f} | {within} of {len(rs)} | {ms('after_sliding')} | "
                f"{ms('droi')} | {both:g} | {ms('window')} | "
                f"{int(vals('delay_changes').sum())} of {len(rs)} | {vals('tau_after').mean():.3f} |"
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
