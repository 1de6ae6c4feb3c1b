"""The onset of decreased accuracy along the transition time, and the study's model outputs.

Definition (docs/studies.md): order a model's accuracy by transition time ``T_tr``, shortest
first. The *plateau* at ``T`` is the highest accuracy at any transition time up to and
including ``T`` (the running maximum from the fastest transition). The *onset* is the first
``T`` whose accuracy is at least ``drop`` points (default 5) below the plateau at ``T``;
none when the accuracy never falls that far. Transition times without an accuracy (no case
counted) are skipped.

Outputs of a study (next to ``table5.csv``): ``table5_models.csv`` (Table 5 per model, with
the accuracy at the model's own thresholds), ``onset.csv`` and ``onset.md``, and
``accuracy_vs_transition.png``.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from app.simulate.outputs import write_csv

__all__ = [
    "Onset",
    "find_onset",
    "model_rows",
    "plot_accuracy",
    "write_onset_tables",
    "write_study_outputs",
]

#: the accuracies the onset is found on: at the model's own thresholds, and Table 5's
MEASURES: dict[str, str] = {
    "accuracy_fixed_pct": "at the model's thresholds",
    "accuracy_pct": "Table 5 (best n per f-case)",
}


@dataclass(frozen=True)
class Onset:
    """Where a model's accuracy first falls ``drop`` points below its plateau.

    Attributes
    ----------
    transition_s : float
        The onset's transition time [s]; nan when there is none.
    accuracy_pct : float
        The accuracy there; nan when there is no onset.
    plateau_pct : float
        The plateau at the onset (or, without an onset, the highest accuracy).
    """

    transition_s: float
    accuracy_pct: float
    plateau_pct: float

    @property
    def found(self) -> bool:
        """Whether the accuracy fell that far."""
        return math.isfinite(self.transition_s)


def find_onset(
    transition_s: Sequence[float], accuracy_pct: Sequence[float], drop: float = 5.0
) -> Onset:
    """The onset of decreased accuracy (module docstring).

    Parameters
    ----------
    transition_s : sequence of float
        Transition times [s], any order.
    accuracy_pct : sequence of float
        Accuracy [%] at each; nan is skipped.
    drop : float
        Points below the plateau that mark the onset.

    Returns
    -------
    Onset
    """
    T = np.asarray(transition_s, dtype=float)
    a = np.asarray(accuracy_pct, dtype=float)
    if T.shape != a.shape:
        raise ValueError("transition_s and accuracy_pct must have the same length")
    keep = np.isfinite(T) & np.isfinite(a)
    order = np.argsort(T[keep], kind="stable")
    T, a = T[keep][order], a[keep][order]
    if a.size == 0:
        return Onset(math.nan, math.nan, math.nan)
    plateau = np.maximum.accumulate(a)
    below = np.flatnonzero(a <= plateau - drop)
    if below.size == 0:
        return Onset(math.nan, math.nan, float(plateau[-1]))
    i = int(below[0])
    return Onset(float(T[i]), float(a[i]), float(plateau[i]))


def _fmt(x: Any, nd: int = 2) -> str:
    if isinstance(x, float) and math.isnan(x):
        return "-"
    return f"{x:.{nd}f}" if isinstance(x, float) else str(x)


def onset_rows(rows: list[dict[str, Any]], drop: float) -> list[dict[str, Any]]:
    """One onset row per (part, model, measure) of ``table5_models`` rows."""
    out: list[dict[str, Any]] = []
    for part, model in dict.fromkeys((str(r["part"]), str(r["model"])) for r in rows):
        mine = [r for r in rows if r["part"] == part and r["model"] == model]
        for measure in MEASURES:
            o = find_onset([r["T_tr_s"] for r in mine], [r[measure] for r in mine], drop)
            out.append(
                {
                    "part": part,
                    "model": model,
                    "measure": measure,
                    "onset_T_tr_s": o.transition_s,
                    "onset_accuracy_pct": o.accuracy_pct,
                    "plateau_pct": o.plateau_pct,
                    "drop_pct": float(drop),
                }
            )
    return out


def write_onset_tables(out: Path, rows: list[dict[str, Any]], drop: float, title: str) -> str:
    """Write ``table5_models.csv``, ``onset.csv`` and ``onset.md`` into ``out``.

    Returns
    -------
    str
        The markdown of ``onset.md``.
    """
    write_csv(
        out / "table5_models.csv",
        rows,
        [
            "part",
            "model",
            "G_ce",
            "T_tr_s",
            "accuracy_pct",
            "trigger_n",
            "accuracy_fixed_pct",
            "n_fcases",
        ],
    )
    on = onset_rows(rows, drop)
    write_csv(out / "onset.csv", on, list(on[0]) if on else ["part", "model"])
    L = [f"# {title}: accuracy against transition time, per model", ""]
    L.append(
        f"Onset: the first transition time whose accuracy is at least {drop:g} points below "
        "the plateau (the highest accuracy at any shorter transition time); `-`: none."
    )
    L.append("")
    for part in dict.fromkeys(str(r["part"]) for r in rows):
        mine = [r for r in rows if r["part"] == part]
        models = list(dict.fromkeys(str(r["model"]) for r in mine))
        Ts = sorted({float(r["T_tr_s"]) for r in mine})
        L.append(f"## `{part}`: accuracy % at the model's thresholds (Table 5's in brackets)")
        L.append("")
        L.append(
            "| model | " + " | ".join(f"{t:.2f} s" for t in Ts) + " | onset | onset (Table 5) |"
        )
        L.append("|---|" + "---|" * (len(Ts) + 2))
        for m in models:
            by_t = {float(r["T_tr_s"]): r for r in mine if r["model"] == m}
            cells = [
                f"{_fmt(by_t[t]['accuracy_fixed_pct'], 1)} ({_fmt(by_t[t]['accuracy_pct'], 1)})"
                if t in by_t
                else "-"
                for t in Ts
            ]
            o = {r["measure"]: r for r in on if r["part"] == part and r["model"] == m}
            of = o["accuracy_fixed_pct"]["onset_T_tr_s"]
            ob = o["accuracy_pct"]["onset_T_tr_s"]
            L.append(
                f"| `{m}` | "
                + " | ".join(cells)
                + f" | {_fmt(of)} s | {_fmt(ob)} s |".replace("- s", "-")
            )
        L.append("")
    text = "\n".join(L) + "\n"
    tmp = out / "onset.md.tmp"
    tmp.write_text(text)
    os.replace(tmp, out / "onset.md")
    return text


def plot_accuracy(path: Path, rows: list[dict[str, Any]], drop: float, title: str) -> None:
    """Accuracy against transition time per model, one panel per part, onsets marked."""
    from matplotlib.figure import Figure  # not pyplot: see app.simulate.outputs.fig9

    parts = list(dict.fromkeys(str(r["part"]) for r in rows))
    width, height = 6.5 * len(parts), 5.2
    fig = Figure(figsize=(width, height))
    # the legend below the panels, where it covers no line and no onset label
    fig.subplots_adjust(
        left=0.7 / width, right=1.0 - 0.2 / width, bottom=1.2 / height, top=0.92, wspace=0.25
    )
    axes = fig.subplots(1, len(parts), squeeze=False)
    for ax, part in zip(axes[0], parts, strict=True):
        mine = [r for r in rows if r["part"] == part]
        for j, m in enumerate(dict.fromkeys(str(r["model"]) for r in mine)):
            rs = sorted((r for r in mine if r["model"] == m), key=lambda r: float(r["T_tr_s"]))
            T = [float(r["T_tr_s"]) for r in rs]
            a = [float(r["accuracy_fixed_pct"]) for r in rs]
            (line,) = ax.plot(T, a, "o-", color=f"C{j}", label=f"{m}")
            ax.plot(T, [float(r["accuracy_pct"]) for r in rs], ":", color=f"C{j}", alpha=0.6)
            o = find_onset(T, a, drop)
            if o.found:
                # the label on the side of the onset away from the nearer edge of the axes
                right = o.transition_s > 0.5 * (min(T) + max(T))
                ax.axvline(o.transition_s, color=line.get_color(), ls="--", alpha=0.7)
                ax.plot([o.transition_s], [o.accuracy_pct], "v", ms=11, color=line.get_color())
                ax.annotate(
                    f"onset {o.transition_s:g} s",
                    (o.transition_s, o.accuracy_pct),
                    textcoords="offset points",
                    xytext=(-4 if right else 4, 8 + 10 * j),
                    ha="right" if right else "left",
                    fontsize=8,
                    color=line.get_color(),
                )
        ax.set_xlabel("transition time T_tr (5 % to 95 %) [s]")
        ax.set_ylabel("accuracy %")
        ax.set_title(f"{title}: {part}" if part else title)
        ax.grid(alpha=0.3)
    handles: dict[str, Any] = {}
    for ax in axes[0]:
        for h, label in zip(*ax.get_legend_handles_labels(), strict=True):
            handles.setdefault(label, h)
    if handles:
        fig.legend(
            list(handles.values()),
            list(handles),
            loc="lower center",
            ncols=min(len(handles), 8),
            fontsize=8,
            title=f"solid: model's thresholds; dotted: Table 5; v: onset ({drop:g} pt)",
            title_fontsize=7,
        )
    tmp = path.with_name(path.name + ".tmp.png")
    fig.savefig(tmp, dpi=110, format="png")
    os.replace(tmp, path)


def model_rows(part: str, study: Any, cols: dict[str, np.ndarray]) -> list[dict[str, Any]]:
    """Table 5 of every model of ``study`` (``app.simulate.scoring.model_table5``), by part."""
    from app.simulate.scoring import model_table5

    grid = np.asarray(study.n_grid, dtype=float)
    rows: list[dict[str, Any]] = []
    for m in study.models:
        for r in model_table5(cols, m, grid, study.tn_rule, study.G_ce):
            rows.append({"part": part, **r})
    return rows


def write_study_outputs(out: Path, rows: list[dict[str, Any]], drop: float, title: str) -> str:
    """``table5_models.csv``, ``onset.csv``, ``onset.md`` and the plot into ``out``.

    Returns
    -------
    str
        The markdown of ``onset.md``.
    """
    text = write_onset_tables(out, rows, drop, title)
    plot_accuracy(out / "accuracy_vs_transition.png", rows, drop, title)
    return text
