"""``trackexp identify --time-varying``: identification_tv.csv, roi_tv.csv and a plot per record."""

from __future__ import annotations

import math
import multiprocessing
import os
import time
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from app.dynamics.sigmoid import sigmoid
from app.errors import UserError
from app.identify.batch import default_jobs, single_thread_blas
from app.identify.summary import write_table
from app.identify.timevarying import (
    LEVEL_COLUMNS,
    TV_COLUMNS,
    TVOptions,
    TVResult,
    identify_record_tv,
)

__all__ = ["ROI_COLUMNS", "TVOutput", "plot_tv", "run_tv_identification"]

#: columns of roi_tv.csv
ROI_COLUMNS: tuple[str, ...] = (
    "record",
    "roi_start_s",
    "roi_end_s",
    "phim_min_deg",
    "t_phim_min_s",
    "G",
    "M_s",
    "press_s",
    "model_roi_start_s",
    "status",
    "message",
    *LEVEL_COLUMNS,
)


@dataclass(frozen=True)
class TVOutput:
    """What `run_tv_identification` wrote: files, results, wall time [s]."""

    files: dict[str, Path]
    results: list[TVResult]
    seconds: float


def _model_roi_start(G: float, M: float) -> float:
    # the analysis's default ROI start: the CE sigmoid's half-point, M (none without change)
    return float(M) if G > 0 and math.isfinite(M) else math.nan


def plot_tv(res: TVResult, path: Path) -> Path:
    """K_p(t) and phi_m(t) with +-2 se bands, M, the press, the model ROI and the data ROI.

    The K_p panel also shows the transition fit's K_p(t) (its levels with +-2 se at the
    run's ends).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = np.array([r["t_s"] for r in res.rows])
    fig, axes = plt.subplots(2, 1, figsize=(8.0, 5.5), sharex=True, layout="constrained")
    for ax, col, label in (
        (axes[0], "K_p", "K_p [-]"),
        (axes[1], "phim_deg", "phase margin [deg]"),
    ):
        v = np.array([r[col] for r in res.rows])
        se = np.array([r[f"{col}_se"] for r in res.rows])
        ax.plot(t, v, color="C0", lw=1.4, label=col.replace("phim_deg", "phi_m"))
        ax.fill_between(t, v - 2 * se, v + 2 * se, color="C0", alpha=0.25, label="+-2 se")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
        if math.isfinite(res.M_s) and res.G > 0:
            ax.axvline(res.M_s, color="k", ls="--", lw=1, label="M (CE centre)")
        if math.isfinite(res.press_t):
            ax.axvline(res.press_t, color="C3", lw=1.2, label="press")
        m0 = _model_roi_start(res.G, res.M_s)
        end = res.press_t if math.isfinite(res.press_t) else float(t[-1])
        if math.isfinite(m0) and end > m0:
            ax.axvspan(m0, end, color="C2", alpha=0.15, label="model ROI")
        r0, r1 = res.roi["roi_start_s"], res.roi["roi_end_s"]
        if math.isfinite(r0) and math.isfinite(r1):
            ax.axvspan(r0, max(r1, r0 + 0.1), color="C1", alpha=0.2, label="data ROI")
    _plot_transition(axes[0], t, res.roi)
    axes[1].axhline(15.0, color="C1", ls=":", lw=1, label="15 deg")
    lo = np.nanpercentile([r["phim_deg"] for r in res.rows], 1)
    axes[1].set_ylim(max(lo - 10, -90), 100)
    axes[1].set_xlabel("t [s]")
    axes[0].legend(fontsize=7, ncol=3, loc="upper right")
    window = res.rows[0]["window_s"]
    fig.suptitle(f"{Path(res.record).name}: G={res.G:g}, window {window:g} s", fontsize=10)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def _plot_transition(ax: Any, t: np.ndarray, roi: dict[str, Any]) -> None:
    # the transition fit's K_p(t): its sigmoid, or the constant level; +-2 se at both ends
    a, b = roi["Kp_before"], roi["Kp_after"]
    if not (math.isfinite(a) and math.isfinite(b)):
        return
    if roi["transition"] == 1.0:
        k = sigmoid(t, a, b, roi["rate_per_s"], roi["t_half_s"])
    else:
        k = np.full_like(t, a)
    ax.plot(t, k, color="k", lw=1.2, ls="-.", label="transition fit")
    for v, se, tt in ((a, roi["Kp_before_se"], t[0]), (b, roi["Kp_after_se"], t[-1])):
        if math.isfinite(se):
            ax.errorbar([tt], [v], yerr=[2 * se], color="k", capsize=3, lw=1)


def _roi_row(res: TVResult) -> dict[str, Any]:
    return {
        **res.roi,
        "G": res.G,
        "M_s": res.M_s,
        "press_s": res.press_t,
        "model_roi_start_s": _model_roi_start(res.G, res.M_s),
        "status": "ok" if res.ok else "error",
        "message": res.message,
    }


def _identify_and_plot(path: str, options: TVOptions, plot_dir: Path | None) -> TVResult:
    # the plot is drawn in the worker: matplotlib costs as much as the fit
    res = identify_record_tv(path, options)
    if plot_dir is not None and res.ok:
        plot_tv(res, plot_dir / f"tv_{Path(res.record).stem}.png")
    return res


def run_tv_identification(
    records: Sequence[str | os.PathLike[str]],
    out_dir: Path,
    options: TVOptions,
    *,
    jobs: int = 0,
    plots: bool = True,
) -> TVOutput:
    """Identify every record along its run in worker processes and write the outputs.

    Parameters
    ----------
    records : sequence of path-like
    out_dir : Path
        Created if missing; existing files of the same names are replaced.
    options : TVOptions
    jobs : int
        Worker processes (0: one per CPU).
    plots : bool
        Write ``tv_<record>.png`` per identified record.

    Returns
    -------
    TVOutput
    """
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"{out_dir}: cannot create the output directory ({exc})") from None
    single_thread_blas()
    start = time.perf_counter()
    paths = [str(p) for p in records]
    n = min(jobs or default_jobs(), max(1, len(paths)))
    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=n, mp_context=ctx) as pool:
        results = list(
            pool.map(
                _identify_and_plot,
                paths,
                [options] * len(paths),
                [out_dir if plots else None] * len(paths),
            )
        )
    seconds = time.perf_counter() - start
    files = {
        "identification_tv": write_table(
            out_dir / "identification_tv.csv",
            TV_COLUMNS,
            [row for r in results for row in r.rows],
        ),
        "roi_tv": write_table(out_dir / "roi_tv.csv", ROI_COLUMNS, [_roi_row(r) for r in results]),
    }
    return TVOutput(files=files, results=results, seconds=seconds)
