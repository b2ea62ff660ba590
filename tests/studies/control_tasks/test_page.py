"""control_cells_page: the page's figure from cells on disk (the tables are tested in test_control_cells.py)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from studies.control_tasks.page import Cell, gain_figure, load_cells
from torchrl_multicalf.evaluation.paired_comparison import paired_difference

CELLS = Path(__file__).resolve().parents[3] / "docs" / "results" / "control_tasks" / "cells"
TWO_CELLS = {"pendulum-Mid-calf_and-guarded", "pendulum-Mid-calf_and-high"}
COMPONENTS = {
    f"{task}-{part}" for task in ("pendulum", "cartpole") for part in ("fallback", "Low-base", "Mid-base", "High-base")
}


class TestGainFigure:
    def test_one_marker_per_cell_at_its_paired_gain(self):
        # the components and one rule on one stage (each paired difference bootstraps: keep the test short)
        cells = {k: v for k, v in load_cells(CELLS).items() if k in COMPONENTS or k in TWO_CELLS}
        figure = gain_figure(cells, rules=("calf_and",))
        axes = figure.axes
        assert len(axes) == 6
        assert [ax.get_title() for ax in axes] == [
            "pendulum, Low (vs fallback)",
            "pendulum, Mid (vs fallback)",
            "pendulum, High (vs base)",
            "cartpole, Low (vs fallback)",
            "cartpole, Mid (vs fallback)",
            "cartpole, High (vs base)",
        ]
        # pendulum Mid: each mode's marker sits at the paired difference against the fallback
        fallback = np.asarray(cells["pendulum-fallback"]["returns"])
        lines = [line for line in axes[1].get_lines() if len(line.get_ydata()) == 1 and line.get_marker() == "o"]
        assert len(lines) == 2
        for line, mode in zip(lines, ("guarded", "high"), strict=True):
            cell = cells[Cell("pendulum", "Mid", "calf_and", mode).name]
            expected = paired_difference(np.asarray(cell["returns"]), fallback)["mean"]
            assert float(line.get_ydata()[0]) == expected
            filled = line.get_markerfacecolor() != "white"
            assert filled == bool(np.all(cell["goal"]))

    def test_missing_cells_are_left_out(self):
        cells = {k: v for k, v in load_cells(CELLS).items() if k in COMPONENTS}
        figure = gain_figure(cells, rules=("calf_and",))
        assert all(line.get_marker() != "o" for ax in figure.axes for line in ax.get_lines())
        assert figure.legends == []
