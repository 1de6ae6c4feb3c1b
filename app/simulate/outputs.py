"""The study's result files: table5.csv, best_n.csv, Fig. 9-style box plots, report.md."""

from __future__ import annotations

import csv
import io
import json
import math
import os
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pyarrow as pa

from app.simulate.reduce import SIGNALS, Sweep
from app.simulate.study import TN_RULES, Study

if TYPE_CHECKING:
    from app.simulate.runner import RunOptions

__all__ = ["SEED_BEST_N", "SEED_TABLE5", "write_csv", "write_outputs"]

#: Seed Table 5: (accuracy %, mean trigger n) per G_CE 0.5, 2.94, 5.88, 50, 100.
SEED_TABLE5: dict[str, list[tuple[float, float]]] = {
    "e": [(67.25, 2.93), (96.99, 3.26), (98.16, 3.25), (98.25, 3.29), (93.88, 3.31)],
    "de": [(72.14, 3.27), (95.32, 4.55), (97.63, 4.53), (82.80, 7.14), (63.57, 5.57)],
}
#: Seed Section II.D.3: best single threshold n and its mean accuracy % per G_CE.
SEED_BEST_N: dict[str, list[tuple[float, float]]] = {
    "e": [(3.3, 63.85), (3.3, 87.84), (3.3, 92.37), (3.5, 94.19), (3.5, 94.38)],
    "de": [(3.7, 67.32), (3.7, 89.05), (3.9, 92.71), (7.5, 81.47), (8.0, 70.89)],
}
#: Seed Section II.D.2: mean steady-state sigma of e [deg] and de/dt [deg/s].
SEED_SIGMA = {"e": 0.87, "de": 2.08}
#: The G_CE values [1/s] of the seed's Table 5 columns, in order.
SEED_G: tuple[float, ...] = (0.5, 2.94, 5.88, 50.0, 100.0)


def seed_table5(signal: str, g: float) -> tuple[float, float]:
    """Seed Table 5 ``(accuracy %, trigger n)`` of ``signal`` at G_CE ``g``; nan if not a column."""
    return SEED_TABLE5[signal][SEED_G.index(g)] if g in SEED_G else (math.nan, math.nan)


def seed_best_n(signal: str, g: float) -> tuple[float, float]:
    """Seed best single ``(n, accuracy %)`` of ``signal`` at G_CE ``g``; nan if not a column."""
    return SEED_BEST_N[signal][SEED_G.index(g)] if g in SEED_G else (math.nan, math.nan)


SIGNAL_LABEL = {"e": "e(t)", "de": "de/dt"}


def write_csv(path: Path, rows: list[dict[str, Any]], fields: list[str]) -> None:
    """``rows`` as CSV with the columns ``fields`` (floats to 4 decimals), written atomically
    (a temporary file renamed over ``path``)."""
    tmp = path.with_name(path.name + ".tmp")
    with tmp.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=fields, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({k: (f"{v:.4f}" if isinstance(v, float) else v) for k, v in r.items()})
    os.replace(tmp, path)


def _cols(cases: pa.Table) -> dict[str, np.ndarray]:
    return {name: cases.column(name).to_numpy() for name in cases.column_names}


def fig9_data(study: Study, sweep: Sweep) -> dict[str, dict[str, np.ndarray]]:
    """What :func:`fig9` draws: per signal, each f-case's ``G_ce``, best accuracy and its n."""
    keys = ("G_ce", "accuracy_pct", "trigger_n")
    return {
        sig: {k: v for k, v in sweep.fcase_best(sig, study.tn_rule).items() if k in keys}
        for sig in SIGNALS
    }


def fig9(study: Study, cols: dict[str, np.ndarray], sweep: Sweep | None = None) -> Any:
    """Fig. 9 form: per G_CE, box of the per-f-case best accuracy and of its trigger n.

    Four panels, (a) e(t) and (b) de/dt accuracy above, (c) e(t) and (d) de/dt trigger n
    below; the seed's Table 5 means are marked at the G_CE values it has. ``sweep``: the
    sweep of ``cols`` if one is at hand (its accuracies are then not computed again).

    Returns
    -------
    matplotlib.figure.Figure
        Not registered with pyplot: nothing to close.
    """
    sweep = sweep if sweep is not None else Sweep(cols, np.asarray(study.n_grid))
    return fig9_figure(study.G_ce, fig9_data(study, sweep))


def fig9_figure(G_ce: tuple[float, ...], best: dict[str, dict[str, np.ndarray]]) -> Any:
    """:func:`fig9` from :func:`fig9_data` (small arrays: a worker process can draw it)."""
    # A Figure of its own, not pyplot's (whose import alone took 1 s of the outputs), with
    # fixed margins in place of tight_layout (one whole extra draw to measure the texts).
    from matplotlib.figure import Figure

    fig = Figure(figsize=(11, 7))
    fig.subplots_adjust(left=0.07, right=0.98, bottom=0.08, top=0.95, wspace=0.2, hspace=0.3)
    # not sharex: each boxplot sets its own ticks, and shared axes would pile them up
    axes = fig.subplots(2, 2, squeeze=False)
    labels = [f"{g:g}" for g in G_ce]
    x = list(range(1, len(G_ce) + 1))
    for j, sig in enumerate(SIGNALS):
        b = best[sig]
        for i, key in enumerate(("accuracy_pct", "trigger_n")):
            ax = axes[i][j]
            data = [b[key][(b["G_ce"] == g) & np.isfinite(b[key])] for g in G_ce]
            ax.boxplot(data, tick_labels=labels)
            ax.plot(
                x,
                [float(np.mean(d)) if d.size else np.nan for d in data],
                "ko",
                label="mean (ours)",
            )
            ax.plot(x, [seed_table5(sig, g)[i] for g in G_ce], "r^", label="seed Table 5")
            ax.set_ylabel("% accuracy" if i == 0 else "trigger value n")
            ax.set_title(f"({'abcd'[2 * i + j]}) {SIGNAL_LABEL[sig]}")
            if i == 1:
                ax.set_xlabel("G_CE [1/s]")
            ax.grid(alpha=0.3)
            ax.legend(fontsize=8)
    return fig


def fig9_png(G_ce: tuple[float, ...], best: dict[str, dict[str, np.ndarray]]) -> bytes:
    """:func:`fig9_figure` as PNG bytes: a worker draws it and the client writes the file
    (the worker may be on another machine)."""
    buf = io.BytesIO()
    fig9_figure(G_ce, best).savefig(buf, dpi=110, format="png")
    return buf.getvalue()


def boxplots(
    study: Study,
    cols: dict[str, np.ndarray],
    path: Path,
    sweep: Sweep | None = None,
    png: bytes | None = None,
) -> None:
    """Write :func:`fig9` to ``path`` (atomically); ``png``: the figure already drawn."""
    if png is None:
        sweep = sweep if sweep is not None else Sweep(cols, np.asarray(study.n_grid))
        png = fig9_png(study.G_ce, fig9_data(study, sweep))
    tmp = path.with_name(path.name + ".tmp.png")
    tmp.write_bytes(png)
    os.replace(tmp, path)


def _fmt(x: Any, nd: int = 2) -> str:
    return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.{nd}f}"


def write_outputs(
    study: Study,
    opts: RunOptions,
    cases: pa.Table,
    fcases: pa.Table,
    *,
    wall_s: float,
    chunks_computed: int,
    draw: Callable[..., Callable[[], bytes]] | None = None,
) -> None:
    """Write table5.csv, best_n.csv, fig9_boxplots.png and report.md into ``opts.out``.

    ``draw(fig9_png, G_ce, data)``: start drawing the figure elsewhere (a Dask worker) and
    give a function that waits for its PNG bytes, so that it is drawn while this process
    makes the tables and the report. Without it, or if that fails, it is drawn here.
    """
    out = opts.out
    cols = _cols(cases)
    sweep = Sweep(cols, np.asarray(study.n_grid))
    data = fig9_data(study, sweep)
    pending = draw(fig9_png, study.G_ce, data) if draw is not None else None
    t5 = sweep.table5(study.tn_rule, study.G_ce)
    bn = sweep.best_n(study.tn_rule, study.G_ce)
    write_csv(out / "table5.csv", t5, ["signal", "G_ce", "accuracy_pct", "trigger_n"])
    write_csv(out / "best_n.csv", bn, ["signal", "G_ce", "n", "accuracy_pct"])
    fc = {name: fcases.column(name).to_numpy() for name in fcases.column_names}
    lines = _report(study, opts, cols, sweep, fc, t5, bn, wall_s, chunks_computed)
    tmp = out / "report.md.tmp"
    tmp.write_text("\n".join(lines) + "\n")
    os.replace(tmp, out / "report.md")
    png = None
    if pending is not None:
        try:
            png = pending()
        except Exception:  # a lost worker, a timeout: the figure is drawn here instead
            png = None
    boxplots(study, cols, out / "fig9_boxplots.png", png=png or fig9_png(study.G_ce, data))


def _report(
    study: Study,
    opts: RunOptions,
    cols: dict[str, np.ndarray],
    sweep: Sweep,
    fc: dict[str, np.ndarray],
    t5: list[dict[str, Any]],
    bn: list[dict[str, Any]],
    wall_s: float,
    chunks_computed: int,
) -> list[str]:
    n_cases = int(cols["case_id"].size)
    L: list[str] = []
    L.append(f"# Monte-Carlo study `{study.name}` beside the seed (Part II, Section II.D)")
    L.append("")
    L.append(
        f"{n_cases} time-domain cases of {study.n_cases} (subset {opts.subset}), "
        f"{int(np.unique(cols['fcase_id']).size)} frequency-domain cases, seed {opts.seed}; "
        f"pilot delay `{study.delay}`, CE gain on the `{study.ce_gain_on}`, "
        f"no-ROI rule `{study.tn_rule}`, pilot transition `{study.tv_scheme}`; "
        f"wall time of this invocation {wall_s:.1f} s "
        f"({chunks_computed} chunks computed now)."
    )
    L.append("")
    history = _history(opts.out)
    if history:
        L.append("Invocations on this folder (runs.jsonl):")
        L.append("")
        for h in history:
            L.append(
                f"- {h.get('finished', '?')}: {h.get('chunks_computed', '?')} chunks computed, "
                f"wall {h.get('wall_s', float('nan')):.1f} s, scheduler "
                f"{h.get('scheduler') or 'LocalCluster'} ({h.get('workers') or 'cpu count'} "
                f"workers), load average {h.get('load_avg')}"
            )
        L.append("")
    L.append("## Table 5: mean accuracy and mean trigger value per G_CE")
    L.append("")
    L.append("| signal | G_CE [1/s] | accuracy % (ours) | seed | diff | trigger n (ours) | seed |")
    L.append("|---|---|---|---|---|---|---|")
    for r in t5:
        seed_a, seed_n = seed_table5(str(r["signal"]), float(r["G_ce"]))
        L.append(
            f"| {SIGNAL_LABEL[r['signal']]} | {r['G_ce']:g} | {_fmt(r['accuracy_pct'])} | "
            f"{seed_a:.2f} | {_fmt(r['accuracy_pct'] - seed_a)} | {_fmt(r['trigger_n'])} | "
            f"{seed_n:.2f} |"
        )
    L.append("")
    L.append("## Best single threshold per G_CE (Section II.D.3 paragraph)")
    L.append("")
    L.append("| signal | G_CE [1/s] | n (ours) | seed | accuracy % (ours) | seed |")
    L.append("|---|---|---|---|---|---|")
    for r in bn:
        seed_n, seed_a = seed_best_n(str(r["signal"]), float(r["G_ce"]))
        L.append(
            f"| {SIGNAL_LABEL[r['signal']]} | {r['G_ce']:g} | {_fmt(r['n'], 1)} | {seed_n:.1f} | "
            f"{_fmt(r['accuracy_pct'])} | {seed_a:.2f} |"
        )
    L.append("")
    L.append("## The same under the other no-ROI rules (accuracy % / trigger n; best n)")
    L.append("")
    L.append("| rule | signal | " + " | ".join(f"G_CE {g:g}" for g in study.G_ce) + " |")
    L.append("|---|---|" + "---|" * len(study.G_ce))
    for rule in TN_RULES:
        t5r = sweep.table5(rule, study.G_ce)
        bnr = sweep.best_n(rule, study.G_ce)
        for sig in SIGNALS:
            cells = [
                f"{_fmt(a['accuracy_pct'])} / {_fmt(a['trigger_n'])}; {_fmt(b['n'], 1)}"
                for a, b in zip(
                    (r for r in t5r if r["signal"] == sig),
                    (r for r in bnr if r["signal"] == sig),
                    strict=True,
                )
            ]
            mark = " (this run)" if rule == study.tn_rule else ""
            L.append(f"| `{rule}`{mark} | {SIGNAL_LABEL[sig]} | " + " | ".join(cells) + " |")
    for sig in SIGNALS:
        cells = [
            f"{seed_table5(sig, g)[0]:.2f} / {seed_table5(sig, g)[1]:.2f}; {seed_best_n(sig, g)[0]:.1f}"
            for g in study.G_ce
        ]
        L.append(f"| seed | {SIGNAL_LABEL[sig]} | " + " | ".join(cells) + " |")
    L.append("")
    L.append("## Other numbers beside the seed's")
    L.append("")
    for sig in SIGNALS:
        L.append(
            f"- mean steady-state sigma of {SIGNAL_LABEL[sig]}: "
            f"{float(np.mean(cols[f'sigma_{sig}'])):.3f} (seed {SEED_SIGMA[sig]:.2f}; "
            f"deg, deg/s)"
        )
    has = fc["has_roi"].astype(bool)
    L.append(
        f"- frequency-domain cases with a ROI (phi_m <= {study.roi_limit_deg:g} deg before "
        f"M_pilot): {int(has.sum())} of {has.size}; without: {int((~has).sum())} "
        f"(scored by the `{study.tn_rule}` rule)"
    )
    by_kp = ", ".join(
        f"K_p x {k:g}: {int(((fc['kp_mult'] == k) & ~has).sum())}" for k in study.kp_mult
    )
    L.append(f"- frequency-domain cases without a ROI by gain multiplier: {by_kp}")
    i1 = fc["kp_mult"] == 1.0
    if i1.any():
        L.append(
            f"- DYN1 phase margin at K_p x 1: {float(np.mean(fc['phi_m_dyn1'][i1])):.2f} deg "
            f"(seed Table 1: 39.14 deg, with its K_p = 0.7057)"
        )
    for sig in SIGNALS:
        thr = 3.3 if sig == "e" else 3.7
        t_cross = cols[f"{sig}_t_cross_seed"]
        L.append(
            f"- {SIGNAL_LABEL[sig]} at the seed's threshold {thr}: first crossing in "
            f"{100.0 * float(np.mean(np.isfinite(t_cross))):.1f} % of the cases"
        )
    L.append("")
    L.append("## Decisions the seed leaves open (this run)")
    L.append("")
    L.extend(f"- {d}" for d in decisions(study))
    L.append("")
    L.append("## Where we differ from the seed and why")
    L.append("")
    L.extend(f"- {d}" for d in differences())
    return L


def _history(out: Path) -> list[dict[str, Any]]:
    path = out / "runs.jsonl"
    if not path.exists():
        return []
    rows = []
    for line in path.read_text().splitlines():
        try:
            rows.append(json.loads(line))
        except ValueError:
            continue
    return rows


def decisions(study: Study) -> list[str]:
    """Every choice the seed does not make explicit, with the value this study uses."""
    return [
        "Cases whose frozen-time phase margin never reaches "
        f"{study.roi_limit_deg:g} deg before M_pilot have no ROI (all dM = 0 cases: the "
        "pilot adapts with the CE); the seed never says how they count, and its grid has no "
        f"DYN1 runs, so TN can only come from them. Here: `{study.tn_rule}` (`exclude`: left "
        "out, the seed's TP/FP/FN need a ROI; `dyn1`: scored as DYN1-like runs, a crossing "
        "is FP and none is TN; `fn`: a missed transition; `mixed`, the default: the dM = 0 "
        "cases, whose pilot adapts with the CE and never loses its margin, left out, the "
        "others as `dyn1` -- of these readings the closest to the seed's Table 5, see "
        "`simulate --readings`). The table above gives all four.",
        f"The pilot's transition: `{study.tv_scheme}` (`parameters`: K_p, K_e = K_p tau_L, the "
        "delay and its Pade coefficients each on its own sigmoid; `matrices`: each entry of "
        "Eq. A.4's A, B, C, D on it, Appendix A's second reading). `trackexp simulate "
        "--readings` compares both.",
        "Table 5 averages, over the 60 frequency-domain cases of a G_CE, each case's highest "
        "accuracy over n (its 400 time-domain cases) and the first n reaching it (MATLAB's "
        "max); the best single n is the argmax of the mean accuracy over those 60 cases.",
        "The categories use the first crossing of |s| > n sigma from the first analysed sample "
        f"(t = {study.scan_start:g} s, after the run-in); a first crossing after M_pilot is FN.",
        f"sigma over {study.sigma_window[0]:g} <= t < {study.sigma_window[1]:g} s on the "
        "simulation clock (the seed's '30s-60s window', right after the run-in), ddof = 1 "
        "(MATLAB's std).",
        "de/dt is the backward difference at the step (Section II.C).",
        "The remnant is added to the pilot's output (Appendix C, u = u_e + n); w(t) is "
        "unit-intensity white noise held over each step (variance 1/dt); K_n(t) follows the "
        "pilot's sigmoid between the Eq. C.8 values of the DYN1 and DYN2 pilots (computed with "
        f"the `{study.delay}` delay); each case draws its noise from (seed, case id).",
        f"K_c acts on the CE `{study.ce_gain_on}` (`output` is Eq. A.3 with C = [0 K_c], the "
        "seed's Simulink state space; its printed C = [1 K_c] is a typo).",
        "K_p is solved from |H_p H_CE(j w_c)| = 1 for the CE actually simulated, never copied "
        "(Table 1's DYN2 K_p = 0.0062 does not give w_c = 2.80 with K_c = 30).",
        "The forcing function is evaluated on the 120 s simulation clock with Table 4's phases "
        "at t = 0, without a fade-in; no stick limit is applied (the seed's Simulink model has "
        "none).",
        "Every block is discretised by exact ZOH at 0.01 s with the parameters of the tick "
        "(the seed's Simulink solver is not stated; it used a 0.01 s fixed step).",
    ]


def differences() -> list[str]:
    """Known reasons why our numbers can differ from the seed's."""
    return [
        "The seed's Table 5 and its best-n paragraph disagree with each other at G_CE = 100 "
        "under any reading in which Table 5 is the mean of per-case optima: a mean of maxima "
        "cannot be below the maximum of the means (e: 93.88 % < 94.38 %; de/dt: 63.57 % < "
        "70.89 %). Either the groups differ or one of the two numbers is misprinted.",
        "Table 1's K_p (0.7057 and 0.0062) are not reproduced: K_p is solved for the CE used "
        "(DYN1 0.7045, DYN2 0.0187 with K_c = 30); the seed's DYN2 pilot was therefore about 3x "
        "less aggressive than the VAR rule it states, which changes how deep phi_m falls and "
        "how loud e and de/dt get in the ROI.",
        "de/dt at G_CE = 50 and 100: with the gain on the CE output (Eq. A.3) y = K_c x2 drops "
        "by a third within about 0.05 s, and the drop starts a few ticks before phi_m reaches "
        "15 deg, so de/dt crosses before the ROI (FP) in most cases (77 % at 3.7 sigma for "
        "G_CE = 100 in our full run); the seed's de/dt accuracy falls there too (82.80, 63.57 %) "
        "and its best n runs to 7.5 and 8.0. How steep the fall is depends on how many ticks "
        "of the jump precede the ROI, i.e. on the solver and the margin's exact crossing.",
        "G_CE = 0.5: the slowest transition gives the lowest accuracy in both (the seed's "
        "explanation: the adapting pilot keeps e steady-state-like in the ROI); the level "
        "depends strongly on the no-ROI rule (see the table above), which the seed leaves "
        "open.",
        "The seed's mean steady-state sigma (0.87 deg, 2.08 deg/s) is over its whole grid; ours "
        "is listed above for comparison of the remnant level.",
    ]
