#!/usr/bin/env python3
"""Does the simulated participant behave like the seed's participants?

Simulates the 12 participants' whole sessions (``trackexp session --fast``: both displays,
the seed's 80-run tables of Appendix H), analyses them with ``trackexp analyze`` and prints
our numbers beside the seed's (Section IV, Appendix E, Table 9, Appendix G), each with its
target:

- steady-state RMSE (0-30 s) per display: within 10 % of 0.77 / 0.66 deg;
- mean detection lag per G within 35 % of the seed's and decreasing with G, both displays;
- DYN1 crossover frequency and phase margin from the records: phase margin within 6 deg of
  64.19 / 60.61 deg (crossover 2.73 / 2.81 rad/s for reference);
- Table 9 row by row: model e, de/dt and combined accuracy and the participants' own
  accuracy, each within 15 percentage points;
- the participants' false alarms (DYN1 runs; and early presses in DYN12 runs) and misses per
  display within 3 points of the rates implied by Table 9's participant accuracy
  (DYN1: 100 - accuracy = FP; DYN12: 100 - mean accuracy = FP + FN);
- the RMSE-crossover correlation across participants (Pearson, seed line 1245: -0.812 /
  -0.979): negative and below -0.5 on both displays;
- Appendix G (seed lines 1677 and 1712): % of the CE transition completed at the
  participant's TP press and at the e and de/dt models' TP triggers, global means per G
  (reference, and the minimum at G 0.5).

``--participants N`` and ``--runs-per-display K`` (the first K runs of each display's
table, which the run tables order at random) make a reduced check for tuning.

Crossover and phase margin come from the first 30 s of every run (the seed identified its
pilots on that DYN1 part of all runs): the Fourier coefficients of ``u`` and ``e`` at the ten
forcing frequencies (30 s is one base period, so they are exact bins) give the open loop
``H_OL(j w_k) = U_k / E_k * H_CE1(j w_k)``; the crossover is where ``|H_OL|`` passes 1,
interpolated linearly in ``ln w`` between the two forcing frequencies around it (magnitude in
dB, unwrapped phase). Means are over runs per participant, then over participants, as the
seed's Fig. 16.

Usage: ``scripts/check_realism.py [--out DIR] [--jobs 2] [--participants N]
[--runs-per-display K] [--set experiment.pilot.KEY=VALUE ...]``.
It prints the machine's load average before and after: the machine may be shared.
"""

from __future__ import annotations

import argparse
import csv
import itertools
import math
import os
import resource
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from app.analysis.summary import (  # noqa: E402
    SEED_DETECTION_LAG_MEAN,
    SEED_RMSE_MEAN,
    SEED_TABLE9,
)
from app.record.hdf5 import read_record  # noqa: E402

#: Section IV.A, Fig. 16: mean DYN1 crossover [rad/s] and phase margin [deg] per display
SEED_CROSSOVER: dict[str, tuple[float, float]] = {
    "compensatory": (2.73, 64.19),
    "pursuit": (2.81, 60.61),
}
#: Section IV.A, line 1245: Pearson correlation of RMSE and crossover across participants
SEED_RMSE_WC_CORR: dict[str, float] = {"compensatory": -0.812, "pursuit": -0.979}
#: Appendix G (seed lines 1677, 1712): global mean % of the CE transition completed at the
#: participant's TP press and at the models' TP triggers, per G (0.5, 2.94, 5.88, 100)
SEED_PCT_TRANSITION: dict[tuple[str, str], tuple[float, float, float, float]] = {
    ("compensatory", "participant"): (94.02, 98.26, 99.99, 100.0),
    ("pursuit", "participant"): (94.85, 99.65, 99.99, 100.0),
    ("compensatory", "e"): (95.02, 99.60, 97.58, 100.0),
    ("pursuit", "e"): (87.73, 98.42, 99.80, 100.0),
    ("compensatory", "de"): (93.83, 99.77, 99.58, 100.0),
    ("pursuit", "de"): (92.29, 99.53, 99.80, 100.0),
}
#: Appendix G, line 1679: the lowest participant value, P2 compensatory at G 0.5
SEED_PCT_TRANSITION_MIN = 6.64
G_VALUES = (0.5, 2.94, 5.88, 100.0)
DISPLAYS = ("compensatory", "pursuit")


def _trackexp() -> list[str]:
    exe = Path(sys.executable).with_name("trackexp")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "app"]


def run_session(
    out: Path, participant: int, sets: list[str], seed: int, display: str = "", max_runs: int = 0
) -> tuple[int, float]:
    """One participant's session (one display's first ``max_runs`` runs if given), faster
    than real time; returns (exit status, s)."""
    if display:
        out = out / display
        out.mkdir(exist_ok=True)
    cmd = [
        *_trackexp(),
        "session",
        "--participant",
        str(participant),
        "--out",
        str(out),
        "--fast",
        "--auto",
        "--screen",
        "none",
        "--seed",
        str(seed),
    ]
    if display:
        cmd += ["--displays", display]
    if max_runs > 0:
        cmd += ["--max-runs", str(max_runs)]
    for s in sets:
        cmd += ["--set", s]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        sys.stderr.write(proc.stderr[-2000:])
    return proc.returncode, time.perf_counter() - t0


def read_csv(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def crossover_from_record(path: Path) -> tuple[str, str, float, float]:
    """(participant, display, w_c, phi_m) from the first 30 s of one record."""
    rec = read_record(path, ["t", "e", "u"])
    a = rec.attrs
    t = np.asarray(rec["t"], dtype=float)
    sel = (t >= 0.0) & (t < 30.0)
    e = np.asarray(rec["e"], dtype=float)[sel]
    u = np.asarray(rec["u"], dtype=float)[sel]
    cfg_n = (2, 5, 9, 13, 19, 27, 39, 51, 67, 83)
    n = e.size
    E = np.fft.rfft(e)
    U = np.fft.rfft(u)
    k = np.asarray(cfg_n)
    w = 2.0 * np.pi * k / (n / float(a["rate_hz"]))
    s = 1j * w
    Kc, wb = 15.0, 20.0
    hol = U[k] / E[k] * Kc / (s * (s + wb))
    mag_db = 20.0 * np.log10(np.abs(hol))
    phase = np.unwrap(np.angle(hol))
    # first downward crossing of 0 dB
    idx = np.flatnonzero((mag_db[:-1] > 0.0) & (mag_db[1:] <= 0.0))
    if idx.size == 0:
        return str(a["participant"]), str(a["display"]), math.nan, math.nan
    i = int(idx[0])
    lw = np.log(w)
    f = mag_db[i] / (mag_db[i] - mag_db[i + 1])
    lwc = lw[i] + f * (lw[i + 1] - lw[i])
    ph = phase[i] + f * (phase[i + 1] - phase[i])
    pm = math.degrees(ph) + 180.0
    pm = (pm + 180.0) % 360.0 - 180.0
    return str(a["participant"]), str(a["display"]), float(math.exp(lwc)), pm


def _mean_of_participant_means(values: dict[str, list[float]]) -> float:
    means = [float(np.nanmean(v)) for v in values.values() if np.isfinite(v).any()]
    return float(np.mean(means)) if means else math.nan


def _fmt(x: float, digits: int = 2) -> str:
    return "n/a" if not math.isfinite(x) else f"{x:.{digits}f}"


def _pct_transition(t: float, G: float, M: float) -> float:
    """% of the CE's sigmoid completed at ``t`` (Eq. 2's weight)."""
    x = G * (t - M)
    return 100.0 / (1.0 + math.exp(-x)) if x > -700 else 0.0


def _num(r: dict[str, str], key: str) -> float:
    try:
        return float(r.get(key) or "nan")
    except ValueError:
        return math.nan


def _pearson(x: list[float], y: list[float]) -> float:
    a = np.asarray(x, dtype=float)
    b = np.asarray(y, dtype=float)
    ok = np.isfinite(a) & np.isfinite(b)
    if ok.sum() < 3:
        return math.nan
    return float(np.corrcoef(a[ok], b[ok])[0, 1])


#: the participant's cues in the order docs/realism.md lists them
CUES = ("e", "de", "rms", "y", "u", "du")


def print_cues(runs: list[dict[str, str]], sessions: Path) -> None:
    """What the simulated participant's first detection came from (``sim_detect_cues``).

    Per display and kind of press: the runs whose dwell *began* with each cue (the cue that
    made it noticed), and the runs in which each cue was beyond its threshold at some tick
    of the dwell. Records without ``sim_*`` (older ones) are left out.
    """
    cues_of: dict[str, str] = {}
    for path in sessions.rglob("*.h5"):
        if "_train_" not in path.name:
            a = read_record(path, []).attrs
            if "sim_detect_cues" in a:
                cues_of["/".join(path.parts[-2:])] = str(a["sim_detect_cues"])
    if not cues_of:
        return
    print("\nWhat the participant noticed the change from (its first detection; runs):")
    print(f"  {'display / press':38s}  {'n':>3s}  first cue: " + " ".join(f"{c:>4s}" for c in CUES)
          + "   any cue in the dwell: " + " ".join(f"{c:>4s}" for c in CUES))  # fmt: skip
    for d in DISPLAYS:
        for label, keep in (
            ("TP press", lambda r: r["subject_category"] == "TP"),
            ("early press, DYN12 (FP)", lambda r: _num(r, "G") > 0 and r["subject_category"] == "FP"),
            ("press in a DYN1 run (FP)", lambda r: _num(r, "G") == 0 and r["subject_category"] == "FP"),
        ):  # fmt: skip
            # runs.csv names a record by participant folder and file, as its key here
            sel = [
                cues_of[key].split(",")
                for r in runs
                if r["display"] == d
                and keep(r)
                and cues_of.get(key := "/".join(Path(r["record"]).parts[-2:]))
            ]
            first = [sum(1 for c in sel if c[0] == q) for q in CUES]
            anyc = [sum(1 for c in sel if q in c) for q in CUES]
            print(f"  {d + ', ' + label:38s}  {len(sel):3d}  first cue: "
                  + " ".join(f"{n:4d}" for n in first)
                  + "   any cue in the dwell: " + " ".join(f"{n:4d}" for n in anyc))  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=None, help="work folder (default: a temp dir)")
    ap.add_argument("--participants", type=int, default=12, help="participants 1..N (12)")
    ap.add_argument(
        "--runs-per-display",
        type=int,
        default=0,
        metavar="K",
        help="only the first K runs of each display's table (default 0: all 40)",
    )
    ap.add_argument("--jobs", type=int, default=2, help="sessions in parallel (default 2)")
    ap.add_argument("--seed", type=int, default=0, help="session seed (default 0)")
    ap.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--markdown", action="store_true", help="print the table as Markdown")
    ap.add_argument(
        "--analyse-only",
        action="store_true",
        help="analyse the sessions already in --out instead of simulating them",
    )
    args = ap.parse_args(argv)

    work = args.out or Path(tempfile.mkdtemp(prefix="realism-"))
    sessions = work / "sessions"
    if sessions.exists() and not args.analyse_only:
        print(f"{sessions} exists: pass another --out (or --analyse-only)", file=sys.stderr)
        return 2
    load0 = os.getloadavg()
    t0 = time.perf_counter()
    split = args.runs_per_display > 0 or (sessions / DISPLAYS[0]).is_dir()
    if not args.analyse_only:
        sessions.mkdir(parents=True)
        if split:
            jobs_list = [(p, d) for p in range(1, args.participants + 1) for d in DISPLAYS]
        else:
            jobs_list = [(p, "") for p in range(1, args.participants + 1)]
        with ThreadPoolExecutor(max_workers=max(1, args.jobs)) as pool:
            results = list(
                pool.map(
                    lambda pd: run_session(
                        sessions, pd[0], args.sets, args.seed, pd[1], args.runs_per_display
                    ),
                    jobs_list,
                )
            )
        if any(rc != 0 for rc, _ in results):
            print("a session failed", file=sys.stderr)
            return 1
    t_sim = time.perf_counter() - t0
    # a reduced check runs each display as a session of its own; analyze takes one session
    # per participant, so each display is analysed on its own and the tables joined
    if split:
        sources = [(sessions / d, work / "report" / d) for d in DISPLAYS]
    else:
        sources = [(sessions, work / "report")]
    for src, report in sources:
        proc = subprocess.run(
            [*_trackexp(), "analyze", str(src), "--out", str(report), "--no-plots"],
            capture_output=True,
            text=True,
            check=False,
        )
        if proc.returncode != 0:
            sys.stderr.write(proc.stderr)
            return 1
    t_all = time.perf_counter() - t0
    load1 = os.getloadavg()
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu_s = ru.ru_utime + ru.ru_stime

    def joined(name: str) -> list[dict[str, str]]:
        return [r for _, report in sources for r in read_csv(report / name)]

    summary = {(r["display"], r["case"]): r for r in joined("summary.csv")}
    lags = {(r["display"], float(r["G"]), r["quantity"]): r for r in joined("lags.csv")}
    rmse = {r["display"]: r for r in joined("rmse_display.csv")}
    runs = [r for r in joined("runs.csv") if r.get("included", "").lower() == "true"]

    wc: dict[str, dict[str, list[float]]] = {d: {} for d in DISPLAYS}
    pm: dict[str, dict[str, list[float]]] = {d: {} for d in DISPLAYS}
    for path in sorted(sessions.rglob("*.h5")):
        if "_train_" in path.name:
            continue
        p, d, w, m = crossover_from_record(path)
        wc[d].setdefault(p, []).append(w)
        pm[d].setdefault(p, []).append(m)

    rows: list[tuple[str, str, str, str, str]] = []

    def check(name: str, ours: float, seed: float, ok: bool, target: str) -> None:
        rows.append((name, _fmt(ours), _fmt(seed), target, "yes" if ok else "NO"))

    def section(title: str) -> None:
        rows.append((f"-- {title}", "", "", "", ""))

    section("steady state")
    for d in DISPLAYS:
        ours = float(rmse.get(d, {}).get("rmse_mean_deg", "nan") or "nan")
        seed = SEED_RMSE_MEAN[d]
        check(f"RMSE 0-30 s, {d} [deg]", ours, seed, abs(ours - seed) <= 0.1 * seed, "+/-10 %")
    for d in DISPLAYS:
        ours_w = _mean_of_participant_means(wc[d])
        ours_m = _mean_of_participant_means(pm[d])
        seed_w, seed_m = SEED_CROSSOVER[d]
        check(f"DYN1 crossover, {d} [rad/s]", ours_w, seed_w, True, "(reference)")
        check(
            f"DYN1 phase margin, {d} [deg]", ours_m, seed_m, abs(ours_m - seed_m) <= 6.0, "+/-6 deg"
        )
    for d in DISPLAYS:
        parts = sorted(wc[d])
        rm = {
            p: [_num(r, "rmse_ss_deg") for r in runs if r["display"] == d and r["participant"] == p]
            for p in parts
        }
        x = [float(np.nanmean(rm[p])) if rm[p] else math.nan for p in parts]
        y = [float(np.nanmean(wc[d][p])) for p in parts]
        rho = _pearson(x, y)
        check(
            f"RMSE-crossover correlation, {d} (n = {len(parts)} participants)",
            rho,
            SEED_RMSE_WC_CORR[d],
            math.isfinite(rho) and rho < -0.5,
            "< -0.5",
        )

    section("detection lag (participant's TP presses)")
    for d in DISPLAYS:
        lag_d = []
        for G in G_VALUES:
            r = lags.get((d, G, "detection_lag_s"), {})
            ours = float(r.get("mean") or "nan")
            seed = SEED_DETECTION_LAG_MEAN[d][G]
            lag_d.append(ours)
            check(
                f"detection lag {d}, G = {G:g} [s] (n = {r.get('n', 0)})",
                ours,
                seed,
                abs(ours - seed) <= 0.35 * seed,
                "+/-35 %",
            )
        dec = all(a > b for a, b in itertools.pairwise(lag_d))
        rows.append(
            (f"{d} lag decreasing with G", "yes" if dec else "no", "yes", "decreasing",
             "yes" if dec else "NO")
        )  # fmt: skip

    section("Table 9: accuracy per case [%] (seed columns: participant, e, de/dt, combined)")
    for case, seed_row in SEED_TABLE9.items():
        d = "compensatory" if case.startswith("C") else "pursuit"
        r = summary.get((d, case), {})
        n = sum(1 for x in runs if x["display"] == d and x["case"] == case)
        for label, col, k in (
            ("participant", "subject_accuracy_pct", 0),
            ("model e", "e_accuracy_pct", 1),
            ("model de/dt", "de_accuracy_pct", 2),
            ("model combined", "combined_accuracy_pct", 3),
        ):
            ours = _num(r, col)
            check(
                f"{case} {label} (n = {n} runs)",
                ours,
                seed_row[k],
                abs(ours - seed_row[k]) <= 15.0,
                "+/-15 pp",
            )

    section("participant's errors per display [% of runs]")
    for d in DISPLAYS:
        dyn1 = [r for r in runs if r["display"] == d and _num(r, "G") == 0.0]
        dyn12 = [r for r in runs if r["display"] == d and _num(r, "G") > 0.0]
        c1 = "C1" if d == "compensatory" else "P1"
        seed_fp1 = 100.0 - SEED_TABLE9[c1][0]
        cases12 = [c for c in SEED_TABLE9 if c[0] == c1[0] and c != c1]
        seed_err12 = 100.0 - float(np.mean([SEED_TABLE9[c][0] for c in cases12]))

        def pct(sel: list[dict[str, str]], cat: str) -> float:
            if not sel:
                return math.nan
            return 100.0 * sum(1 for r in sel if r["subject_category"] == cat) / len(sel)

        fp1 = pct(dyn1, "FP")
        fp12 = pct(dyn12, "FP")
        fn12 = pct(dyn12, "FN")
        check(
            f"FP, DYN1 runs, {d} (n = {len(dyn1)})",
            fp1,
            seed_fp1,
            abs(fp1 - seed_fp1) <= 3,
            "+/-3 pp",
        )
        check(
            f"FP (early press), DYN12 runs, {d} (n = {len(dyn12)})",
            fp12,
            math.nan,
            True,
            "(in FP+FN)",
        )
        check(f"FN (no press), DYN12 runs, {d}", fn12, math.nan, True, "(in FP+FN)")
        err = fp12 + fn12
        check(f"FP + FN, DYN12 runs, {d}", err, seed_err12, abs(err - seed_err12) <= 3, "+/-3 pp")

    section("Appendix G: % of the CE transition completed at detection (TP runs)")
    for d in DISPLAYS:
        for who, tcol, ccol in (
            ("participant", "press_t", "subject_category"),
            ("e", "e_trigger_t", "e_category"),
            ("de", "de_trigger_t", "de_category"),
        ):
            for k, G in enumerate(G_VALUES):
                per: dict[str, list[float]] = {}
                for r in runs:
                    if r["display"] != d or _num(r, "G") != G or r.get(ccol) != "TP":
                        continue
                    t = _num(r, tcol)
                    if math.isfinite(t):
                        per.setdefault(r["participant"], []).append(
                            _pct_transition(t, G, _num(r, "M_s"))
                        )
                ours = _mean_of_participant_means(per)
                n = sum(len(v) for v in per.values())
                name = f"{who if who != 'de' else 'de/dt'} {d}, G = {G:g} (n = {n})"
                check(name, ours, SEED_PCT_TRANSITION[(d, who)][k], True, "(reference)")
                if who == "participant" and k == 0 and d == "compensatory":
                    low = min((v for vs in per.values() for v in vs), default=math.nan)
                    check(f"  minimum, {d}, G = 0.5", low, SEED_PCT_TRANSITION_MIN, True,
                          "(reference)")  # fmt: skip

    targets = [row for row in rows if row[3] and row[3] != "(reference)" and row[3][0] != "("]
    met = sum(row[4] == "yes" for row in targets)
    total = len(targets)
    header = ("quantity", "ours", "seed", "target", "met")
    if args.markdown:
        print("| " + " | ".join(header) + " |")
        print("|" + "---|" * len(header))
        for row in rows:
            print("| " + " | ".join(row) + " |")
    else:
        widths = [max(len(str(x[i])) for x in (*rows, header)) for i in range(5)]
        for row in (header, *rows):
            print("  ".join(str(c).ljust(widths[i]) for i, c in enumerate(row)))
    print_cues(runs, sessions)
    n_runs = sum(1 for p in sessions.rglob("*.h5") if "_train_" not in p.name)
    print(
        f"\n{met} of {total} targets met. {args.participants} participants, {n_runs} runs "
        f"simulated in {t_sim:.0f} s ({args.jobs} jobs), analysed, total {t_all:.0f} s wall, "
        f"{cpu_s:.0f} s CPU of the subprocesses. "
        f"Load average (1/5/15 min) before {load0[0]:.2f}/{load0[1]:.2f}/{load0[2]:.2f}, "
        f"after {load1[0]:.2f}/{load1[1]:.2f}/{load1[2]:.2f} on {os.cpu_count()} CPUs. "
        f"Records and report: {work}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
