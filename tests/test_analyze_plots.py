"""The analysis figures: axes from 0, n per box, participants in titles, a legend beside the
sweep's curves."""

from __future__ import annotations

from pathlib import Path

import pytest

from app.analysis.definitions import load_definitions
from app.analysis.plots import (
    detection_lags_figure,
    model_accuracy_figure,
    rmse_figure,
    sweep_figure,
    who,
)
from app.analysis.runs import analyse_records, sweep_values
from app.analysis.sweep import sweep_table
from tests.test_analyze_cli import record


@pytest.fixture
def analyses(tmp_path: Path) -> list:
    s = tmp_path / "s"
    for p in ("P01", "P02"):
        record(s / p, "c1.h5", {}, None, G=0.0, case="C1", participant=p, run_index=1)
        record(s / p, "c1b.h5", {44: 3.5}, 20.0, G=0.0, case="C1", participant=p, run_index=2)
        record(s / p, "s1.h5", {36: 3.5}, 38.0, participant=p, run_index=3)
        record(s / p, "p12.h5", {37: 3.5}, 37.5, G=0.5, case="P12S1", display="pursuit",
               participant=p, run_index=1)  # fmt: skip
    return analyse_records(sorted(s.rglob("*.h5")), load_definitions(None))


def test_who_names_the_participants() -> None:
    assert who([{"participant": "3"}]) == "participant 3"
    assert who([{"participant": p} for p in ("10", "3", "3")]) == "participants 3, 10"
    many = [{"participant": str(p)} for p in range(1, 13)]
    assert who(many) == "12 participants (1 ... 12)"


def test_rmse_axis_from_zero_with_named_lines_and_n(analyses: list) -> None:
    fig = rmse_figure([an.row for an in analyses])
    ax_p, _ax_d = fig.axes
    assert ax_p.get_ylim()[0] == 0.0 and ax_p.get_ylim()[1] > 0.77  # the seed's value shows
    assert "participants P01, P02" in ax_p.get_title()
    labels = [t.get_text() for t in ax_p.get_xticklabels()]
    # compensatory runs: C1 x2 + C12S1 per participant; pursuit: one run each
    assert labels == ["P01\nn = 3/1", "P02\nn = 3/1"]
    legend = [t.get_text() for t in fig.legends[0].get_texts()]
    assert "compensatory: mean over participants" in legend
    assert "pursuit: seed (IV.A)" in legend


def test_detection_lag_and_accuracy_boxes_say_their_n(analyses: list) -> None:
    rows = [an.row for an in analyses]
    ax = detection_lags_figure(rows).axes[0]
    assert [t.get_text() for t in ax.get_xticklabels()] == ["0.5\nn = 2/2"]
    assert ax.get_ylim()[0] == 0.0 and "participants P01, P02" in ax.get_title()
    axes = model_accuracy_figure(rows).axes
    assert [t.get_text() for t in axes[0].get_xticklabels()] == [
        "C1\nn = 2/2/2",
        "C12S1\nn = 2/2/2",
    ]
    assert axes[1].get_title() == "pursuit, participants P01, P02"


def test_sweep_per_case_with_a_legend_beside_the_curves(analyses: list) -> None:
    rows = [an.row for an in analyses]
    table = sweep_table(analyses, sweep_values(load_definitions(None)))
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    fig = sweep_figure(table, rows)
    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    axes = fig.axes
    assert len(axes) == 4  # compensatory and pursuit, e and de/dt
    labels = [line.get_label() for line in axes[0].get_lines()]
    assert labels == ["C1 (G = 0 1/s, 4 runs)", "C12S1 (G = 0.5 1/s, 2 runs)"]
    renderer = canvas.get_renderer()
    for ax in axes:
        box = ax.get_window_extent(renderer)
        for other in axes:
            leg = other.get_legend()
            if leg is not None:
                assert not leg.get_window_extent(renderer).overlaps(box)
    assert "participants P01, P02" in fig.get_suptitle()
