"""The control tasks' cells on disk (one JSON each) and the page's tables beside the published ones."""

from __future__ import annotations

import csv
import json
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from studies.control_tasks.cells import MODES, CellOutcome
from torchrl_multicalf.evaluation.paired_comparison import paired_difference

__all__ = [
    "TABLE_BEGIN",
    "TABLE_END",
    "Cell",
    "cell_tables",
    "gain_figure",
    "load_cells",
    "read_published",
    "registered_cells",
]

#: The markers between which ``studies/control_tasks/run_cells.py`` writes the tables into the page.
TABLE_BEGIN = "<!-- control cells: begin (written by studies/control_tasks/run_cells.py) -->"
TABLE_END = "<!-- control cells: end -->"
STAGES = ("Low", "Mid", "High")
#: The rules of the main tables: the CALF wrapper's rule in this package, then Multi-CALF.
MAIN_RULES = ("calf", "multicalf_paper", "multicalf_relative")
ABLATIONS = ("multicalf_paper_lock", "multicalf_relative_lock", "calf_nolock", "calf_and")


@dataclass(frozen=True)
class Cell:
    """One registered cell: a task, a stage (``None`` for the fallback alone), a rule and a mode.

    ``rule`` is one of :data:`~studies.control_tasks.cells.RULES`, or ``"base"`` /
    ``"fallback"`` (no mode).

    Examples:
        >>> Cell("cartpole", "Mid", "calf", "guarded").name, Cell("pendulum", None, "fallback").name
        ('cartpole-Mid-calf-guarded', 'pendulum-fallback')
    """

    task: str
    stage: str | None
    rule: str
    mode: str | None = None

    @property
    def name(self) -> str:
        """The cell's file stem."""
        return "-".join(part for part in (self.task, self.stage, self.rule, self.mode) if part is not None)


def registered_cells(tasks: tuple[str, ...] = ("pendulum", "cartpole")) -> Iterator[Cell]:
    """Every registered cell, components first, then the main rules, then the ablations.

    Examples:
        >>> cells = list(registered_cells())
        >>> len(cells), cells[0].name, cells[1].name, cells[4].name, cells[8].name
        (260, 'pendulum-fallback', 'pendulum-Low-base', 'cartpole-fallback', 'pendulum-Low-calf-conservative')
    """
    for task in tasks:
        yield Cell(task, None, "fallback")
        yield from (Cell(task, stage, "base") for stage in STAGES)
    for rules in (MAIN_RULES, ABLATIONS):
        for task in tasks:
            for stage in STAGES:
                for rule in rules:
                    yield from (Cell(task, stage, rule, mode) for mode in MODES)


def load_cells(folder: Path) -> dict[str, dict[str, Any]]:
    """The cells' JSON files under ``folder``, by file stem."""
    return {path.stem: json.loads(path.read_text()) for path in sorted(Path(folder).glob("*.json"))}


def read_published(path: Path) -> dict[tuple[str, str, str], dict[str, float]]:
    """``main_results.csv``'s rows by ``(environment, checkpoint, method)``."""
    with open(path, newline="") as file:
        return {
            (row["environment"], row["checkpoint"], row["method"]): {
                "mean_return": float(row["mean_episode_return"]),
                "ci95": float(row["return_ci95_half_width"]),
                "goal_rate": float(row["goal_reaching_rate"]) / 100.0,
                "fallback_share": float(row["fallback_action_percentage"]) / 100.0,
            }
            for row in csv.DictReader(file)
        }


def _entry(summary: Mapping[str, Any] | None) -> str:
    if summary is None:
        return "not run"
    return (
        f"{summary['mean_return']:.1f} +- {summary['ci95']:.1f}, goal {100 * summary['goal_rate']:.0f}%, "
        f"fb {100 * summary['fallback_share']:.1f}%"
    )


def _better(cells: Mapping[str, dict[str, Any]], task: str, stage: str) -> tuple[str, dict[str, Any]] | None:
    base, fallback = cells.get(Cell(task, stage, "base").name), cells.get(Cell(task, None, "fallback").name)
    if base is None or fallback is None:
        return None
    return ("base", base) if base["mean_return"] > fallback["mean_return"] else ("fallback", fallback)


def _difference(cell: dict[str, Any] | None, better: tuple[str, dict[str, Any]] | None) -> str:
    if cell is None or better is None:
        return "not run"
    d = paired_difference(CellOutcome.from_dict(cell).returns, CellOutcome.from_dict(better[1]).returns)
    goal = int(np.sum(cell["goal"]))
    return f"{d['mean']:+.1f} [{d['ci95'][0]:+.1f}, {d['ci95'][1]:+.1f}], p {d['p']:.2g}, {d['verdict']}, goal {goal}"


def cell_tables(cells: Mapping[str, dict[str, Any]], published: Mapping[tuple[str, str, str], dict[str, float]]) -> str:
    """The page's tables (Markdown): per task and stage, the published modes beside ours, then the paired differences.

    Each entry: mean return +- 1.96 sigma / sqrt(n), goal rate, fallback share (fb). The differences are
    trial by trial against the stage's better component (``vs``), with the bootstrap 95% CI, the
    sign-flip p, the verdict and the number of trials that reach the goal.
    """
    lines: list[str] = []
    for task in ("pendulum", "cartpole"):
        for stage in STAGES:
            better = _better(cells, task, stage)
            vs = "?" if better is None else better[0]
            lines += [f"#### {task}, {stage}", ""]
            lines += [
                "| mode | published | CALF rule (ours) | Multi-CALF paper | Multi-CALF relative |",
                "|---|---|---|---|---|",
            ]
            for method in ("fallback", "base"):
                ours = _entry(cells.get(Cell(task, None if method == "fallback" else stage, method).name))
                published_entry = _entry(published.get((task, stage, method)))
                lines.append(f"| {method} alone | {published_entry} | {ours} | {ours} | {ours} |")
            for mode in MODES:
                row = [_entry(cells.get(Cell(task, stage, rule, mode).name)) for rule in MAIN_RULES]
                lines.append(f"| {mode} | {_entry(published.get((task, stage, mode)))} | " + " | ".join(row) + " |")
            lines += ["", f"Ablations ({task}, {stage}):", ""]
            lines += ["| mode | " + " | ".join(ABLATIONS) + " |", "|---" * (len(ABLATIONS) + 1) + "|"]
            for mode in MODES:
                row = [_entry(cells.get(Cell(task, stage, rule, mode).name)) for rule in ABLATIONS]
                lines.append(f"| {mode} | " + " | ".join(row) + " |")
            lines += ["", f"Paired difference against the better component ({vs}), return per trial:", ""]
            rules = (*MAIN_RULES, *ABLATIONS)
            lines += ["| mode | " + " | ".join(rules) + " |", "|---" * (len(rules) + 1) + "|"]
            for mode in MODES:
                row = [_difference(cells.get(Cell(task, stage, rule, mode).name), better) for rule in rules]
                lines.append(f"| {mode} | " + " | ".join(row) + " |")
            lines.append("")
    return "\n".join(lines)


#: The rules the page's figure shows: Multi-CALF (relative), the same with the goal lock, the CALF wrapper's rule and
#: the CALF rule with the coin required.
FIGURE_RULES = ("multicalf_relative", "multicalf_relative_lock", "calf", "calf_and")


def gain_figure(cells: Mapping[str, dict[str, Any]], rules: tuple[str, ...] = FIGURE_RULES) -> Any:
    """The page's figure: per task and stage, each rule's paired gain over the better component by budget mode,
    with its bootstrap 95% CI (a ``matplotlib.figure.Figure``; the object API, so no backend is chosen).

    A filled marker is a cell whose every trial reached the goal; an open one, a cell that missed it on some.
    """
    from matplotlib.figure import Figure

    figure = Figure(figsize=(12, 6), layout="constrained")
    axes = figure.subplots(2, 3, sharex=True)
    x = np.arange(len(MODES))
    width = 0.8 / len(rules)
    labelled: set[str] = set()
    for row, task in enumerate(("pendulum", "cartpole")):
        for col, stage in enumerate(STAGES):
            ax = axes[row, col]
            better = _better(cells, task, stage)
            ax.axhline(0.0, color="black", linewidth=0.8)
            ax.set_title(f"{task}, {stage} (vs {'?' if better is None else better[0]})", fontsize=10)
            for k, rule in enumerate(rules):
                for i, mode in enumerate(MODES):
                    cell = cells.get(Cell(task, stage, rule, mode).name)
                    if cell is None or better is None:
                        continue
                    d = paired_difference(CellOutcome.from_dict(cell).returns, CellOutcome.from_dict(better[1]).returns)
                    goal = bool(np.all(cell["goal"]))
                    xi = x[i] - 0.4 + width * (k + 0.5)
                    color = f"C{k}"
                    ax.errorbar(
                        xi,
                        d["mean"],
                        yerr=[[d["mean"] - d["ci95"][0]], [d["ci95"][1] - d["mean"]]],
                        fmt="o",
                        color=color,
                        markerfacecolor=color if goal else "white",
                        markersize=4,
                        capsize=2,
                        label=None if rule in labelled else rule,
                    )
                    labelled.add(rule)
            ax.set_xticks(x, MODES, rotation=45, ha="right", fontsize=8)
            if col == 0:
                ax.set_ylabel("return gain per trial")
    if labelled:
        figure.legend(loc="outside upper center", ncol=len(rules), fontsize=9)
    return figure
