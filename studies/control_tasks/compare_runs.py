"""Compare the control-task verdicts of two runs of the cells, and of the two verdict rules, from the shipped cells.

``python -m studies.control_tasks.compare_runs`` reads the first run (``docs/results/control_tasks/cells``, coins keyed
by V_b(S_0), the goal lock updating v-dagger) and the re-run (``docs/results/control_tasks/rerun/cells``, coins
keyed by the first observation, the published goal lock), takes every combined cell's paired difference against its
stage's better component under the old verdict rule (no minimum meaningful difference) and the new one (0.1 of the
component's per-trial standard deviation), and writes the per-rule counts and every changed verdict to
``docs/results/control_tasks/rerun/comparison.md``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from studies.control_tasks.cells import RULES, CellOutcome
from studies.control_tasks.page import Cell, load_cells, registered_cells
from torchrl_multicalf.atomic_write import atomic_write
from torchrl_multicalf.evaluation.paired_comparison import paired_difference

ROOT = Path(__file__).resolve().parents[2]
RESULTS = ROOT / "docs" / "results" / "control_tasks"


def verdicts(cells: dict, meaningful: float) -> dict[str, tuple[str, float, bool]]:
    """Each combined cell's ``(verdict, mean difference, goal on every trial)`` against its better component."""
    out = {}
    for cell in registered_cells():
        if cell.rule not in RULES or cell.name not in cells:
            continue
        base = cells[Cell(cell.task, cell.stage, "base").name]
        fallback = cells[Cell(cell.task, None, "fallback").name]
        better = base if base["mean_return"] > fallback["mean_return"] else fallback
        d = paired_difference(
            CellOutcome.from_dict(cells[cell.name]).returns,
            CellOutcome.from_dict(better).returns,
            meaningful=meaningful,
        )
        out[cell.name] = (d["verdict"], d["mean"], bool(np.all(cells[cell.name]["goal"])))
    return out


def counts(table: dict[str, tuple[str, float, bool]], rule: str) -> str:
    rows = [v for name, v in table.items() if name.split("-")[2] == rule]
    pays = [v for v in rows if v[0] == "pays"]
    n = {k: sum(v[0] == k for v in rows) for k in ("costs", "no meaningful difference", "inconclusive")}
    kept = sum(v[2] for v in pays)
    return f"{len(pays)} | {kept} | {n['no meaningful difference']} | {n['inconclusive']} | {n['costs']}"


def changes(a: dict, b: dict) -> list[str]:
    return [
        f"| {name} | {a[name][0]} ({a[name][1]:+.1f}) | {b[name][0]} ({b[name][1]:+.1f}) |"
        for name in a
        if name in b and a[name][0] != b[name][0]
    ]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--first", type=Path, default=RESULTS / "cells")
    parser.add_argument("--rerun", type=Path, default=RESULTS / "rerun" / "cells")
    parser.add_argument("--out", type=Path, default=RESULTS / "rerun" / "comparison.md")
    args = parser.parse_args()
    first, rerun = load_cells(args.first), load_cells(args.rerun)
    renders = {
        "first run, old verdict rule (as shipped)": verdicts(first, 0.0),
        "first run, minimum meaningful difference 0.1 sigma": verdicts(first, 0.1),
        "re-run, old verdict rule": verdicts(rerun, 0.0),
        "re-run, minimum meaningful difference 0.1 sigma": verdicts(rerun, 0.1),
    }
    lines = [
        "---",
        "orphan: true",
        "---",
        "",
        "# Control tasks: the verdicts of the first run and the re-run, under both verdict rules",
        "",
        "Written by `python -m studies.control_tasks.compare_runs` from the shipped cells. Each count is over the 36",
        "cells of a rule (2 tasks x 3 stages x 6 modes), against the stage's better component.",
        "",
    ]
    for title, table in renders.items():
        lines += [
            f"## {title}",
            "",
            "| rule | pays | of which goal 100/100 | no meaningful difference | inconclusive | costs |",
        ]
        lines += ["|---|---|---|---|---|---|"]
        lines += [f"| `{rule}` | {counts(table, rule)} |" for rule in RULES]
        lines.append("")
    names = list(renders)
    for a, b in ((names[0], names[1]), (names[1], names[3]), (names[0], names[2])):
        diff = changes(renders[a], renders[b])
        lines += [f"## Changed verdicts: {a} -> {b} ({len(diff)})", "", "| cell | before | after |", "|---|---|---|"]
        lines += diff or ["| (none) | | |"]
        lines.append("")
    atomic_write(args.out, "\n".join(lines))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
