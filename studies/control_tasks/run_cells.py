"""Run the control tasks' registered cells (docs/results/control_tasks.md) and write the page's tables.

Each cell (a task, a stage, a rule, a mode; or the base or the fallback alone) runs on the task's 100
published trials and is kept as one JSON under ``--cells``; a cell whose JSON exists is not rerun. Then
the tables (published beside ours, paired differences, ablations) are written into the page between
its markers. Run ``python -m studies.control_tasks.run_cells`` (all cells), or a subset, e.g.
``--tasks pendulum --rules base fallback multicalf_paper``; ``--tables-only`` only rewrites the tables.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from datetime import datetime, timezone
from pathlib import Path

import torch

from studies.control_tasks.cells import (
    FALLBACK_VALUES,
    MODES,
    RULES,
    load_components,
    make_cell_policy,
    published_fallback,
    relax_for,
    rule_options,
    run_cell,
)
from studies.control_tasks.page import (
    TABLE_BEGIN,
    TABLE_END,
    Cell,
    cell_tables,
    gain_figure,
    load_cells,
    read_published,
    registered_cells,
)
from studies.control_tasks.tasks import TASKS
from torchrl_multicalf.agents.checkpoint import library_versions
from torchrl_multicalf.atomic_write import atomic_write
from torchrl_multicalf.provenance import source_state

ROOT = Path(__file__).resolve().parents[2]


def parse_args() -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="+", default=["pendulum", "cartpole"], help="tasks to run")
    parser.add_argument("--stages", nargs="+", default=["Low", "Mid", "High"], help="stages to run")
    parser.add_argument(
        "--rules", nargs="+", default=["base", "fallback", *RULES], help="rules to run (base, fallback, or RULES)"
    )
    parser.add_argument("--modes", nargs="+", default=list(MODES), help="modes to run")
    parser.add_argument("--cells", type=Path, default=ROOT / "docs/results/control_tasks/cells", help="cell JSONs")
    parser.add_argument("--page", type=Path, default=ROOT / "docs/results/control_tasks.md", help="the page")
    parser.add_argument(
        "--published", type=Path, default=ROOT / "docs/results/control_tasks/published_main_results.csv"
    )
    parser.add_argument("--tables-only", action="store_true", help="only rewrite the page's tables")
    return parser.parse_args()


def cell_is_complete(path: Path) -> bool:
    """Whether ``path`` holds a whole cell (a JSON with every trial); a truncated or foreign file is run again."""
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return False
    return (
        isinstance(data, dict) and isinstance(data.get("returns"), list) and len(data["returns"]) == data.get("trials")
    )


#: The code this process runs, read once at start: files edited while the cells run do not change what ran.
SOURCE = source_state()


def run_one(cell: Cell, components: dict[tuple[str, str], tuple]) -> dict:
    """One cell's JSON payload."""
    start = time.perf_counter()
    if cell.rule == "fallback":
        stage = "High"  # any stage's components hold the fallback; it does not depend on the stage
    else:
        stage = cell.stage  # type: ignore[assignment]
    key = (cell.task, stage)
    if key not in components:
        components[key] = load_components(cell.task, stage)
    base = components[key][0]
    settings: dict = {}
    if cell.rule == "base":
        outcome = run_cell(cell.task, base, acting="base")
    elif cell.rule == "fallback":  # at the published precision (the cart-pole: bit for bit)
        outcome = run_cell(cell.task, published_fallback(cell.task), acting="fallback")
    else:
        if cell.mode is None:
            raise ValueError(f"the combined cell {cell.name} needs a mode.")
        policy = make_cell_policy(cell.rule, cell.task, cell.mode, components[key])
        outcome = run_cell(cell.task, policy)
        options = rule_options(cell.rule, cell.task, cell.mode)
        relax = relax_for(cell.mode, TASKS[cell.task].horizon)
        settings = {
            "options": repr(options),
            "p_relax": relax.p_relax,
            "decay": relax.decay,
            "budget": MODES[cell.mode],
            "nu": options.nu,
            "goal_lock": RULES[cell.rule].goal_lock,
            "fallback_value": FALLBACK_VALUES[cell.task],
        }
    return {
        "cell": cell.name,
        "task": cell.task,
        "stage": cell.stage,
        "rule": cell.rule,
        "mode": cell.mode,
        **settings,
        **outcome.to_dict(),
        "wall_s": time.perf_counter() - start,
        "date": datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
        "commit": SOURCE,
        "machine": platform.processor() or platform.machine(),
        "versions": library_versions(),
    }


def write_tables(page: Path, cells: Path, published: Path) -> None:
    loaded = load_cells(cells)
    tables = cell_tables(loaded, read_published(published))  # slow: the page is read only afterwards
    text = page.read_text()
    if TABLE_BEGIN not in text or TABLE_END not in text:
        raise SystemExit(f"{page} has no table markers ({TABLE_BEGIN!r} ... {TABLE_END!r}); add them first.")
    head, rest = text.split(TABLE_BEGIN, 1)
    _, tail = rest.split(TABLE_END, 1)
    atomic_write(page, f"{head}{TABLE_BEGIN}\n\n{tables}\n{TABLE_END}{tail}")
    figure = page.with_suffix("") / "gains.png"
    figure.parent.mkdir(parents=True, exist_ok=True)
    gain_figure(loaded).savefig(figure, dpi=110)
    print(f"wrote {page} and {figure}")


def main() -> None:
    args = parse_args()
    torch.set_num_threads(1)
    args.cells.mkdir(parents=True, exist_ok=True)
    if not args.tables_only:
        components: dict = {}
        wanted = [
            cell
            for cell in registered_cells(tuple(args.tasks))
            if cell.rule in args.rules
            and (cell.stage is None or cell.stage in args.stages)
            and (cell.mode is None or cell.mode in args.modes)
        ]
        todo = [cell for cell in wanted if not cell_is_complete(args.cells / f"{cell.name}.json")]
        print(f"{len(wanted)} cells asked for, {len(wanted) - len(todo)} already in {args.cells}, {len(todo)} to run")
        for i, cell in enumerate(todo, 1):
            payload = run_one(cell, components)
            path = args.cells / f"{cell.name}.json"
            atomic_write(path, json.dumps(payload, indent=1) + "\n")
            print(
                f"[{i}/{len(todo)}] {cell.name}: {payload['mean_return']:.2f} +- {payload['ci95']:.2f}, "
                f"goal {100 * payload['goal_rate']:.0f}%, fallback {100 * payload['fallback_share']:.1f}% "
                f"({payload['wall_s']:.1f} s)",
                flush=True,
            )
    write_tables(args.page, args.cells, args.published)
    print(f"wrote the tables into {args.page}")


if __name__ == "__main__":
    main()
