"""Fix a held-out task's base stages by the registered rule and ship them hash-checked.

``python -m studies.held_out_tasks.select_stages robot`` reads ``docs/results/held_out_tasks/<task>_snapshots.csv``
(``evaluate_snapshots``) and, per published stage, takes among the snapshots whose goal rate is within
``registration.STAGE_GOAL_WINDOW`` of the published stage's the one whose mean return is nearest the published base
return (ties: the earlier snapshot); if none qualifies, the nearest return among all, marked ``"window": false``.
``--ship`` copies the chosen snapshots to ``checkpoints/held_out_tasks/<task>/`` with ``stages.json`` (files, SHA-256,
return and goal rate beside the published ones). Run it once the training has stopped (``registration.STOPPING``).
"""

from __future__ import annotations

import argparse
import csv
import json
import shutil
from pathlib import Path
from typing import Any

from studies.held_out_tasks.registration import STAGE_GOAL_WINDOW, TASKS
from torchrl_multicalf.agents.checkpoint import sha256_of
from torchrl_multicalf.atomic_write import atomic_write

ROOT = Path(__file__).resolve().parents[2]


def select(rows: list[dict[str, str]], published_return: float, published_goal: float) -> tuple[dict[str, str], bool]:
    """The registered stage rule on a snapshot table: ``(row, whether the goal window held)``.

    Examples:
        >>> rows = [{"frames": "1", "mean_return": "30.0", "goal_rate": "0.9"},
        ...         {"frames": "2", "mean_return": "33.0", "goal_rate": "0.1"},
        ...         {"frames": "3", "mean_return": "34.0", "goal_rate": "0.4"}]
        >>> [r["frames"] for r in [select(rows, 34.3, 0.05)[0], select(rows, 30.0, 1.0)[0]]]
        ['2', '1']
        >>> select(rows, 0.0, 0.5)[1], select(rows, 0.0, -1.0)
        (True, ({'frames': '1', 'mean_return': '30.0', 'goal_rate': '0.9'}, False))
    """
    ordered = sorted(rows, key=lambda r: int(r["frames"]))
    window = [r for r in ordered if abs(float(r["goal_rate"]) - published_goal) <= STAGE_GOAL_WINDOW + 1e-12]
    pool = window or ordered
    return min(pool, key=lambda r: abs(float(r["mean_return"]) - published_return)), bool(window)


def stages_of(task: str) -> dict[str, Any]:
    with open(ROOT / "docs" / "results" / "held_out_tasks" / f"{task}_snapshots.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    t = TASKS[task]
    out = {}
    for stage, published in t.stage_returns.items():
        row, window = select(rows, published, t.stage_goal_rates[stage])
        out[stage] = {
            "file": row["file"],
            "frames": int(row["frames"]),
            "sha256": row["sha256"],
            "mean_return": float(row["mean_return"]),
            "goal_rate": float(row["goal_rate"]),
            "published_return": published,
            "published_goal_rate": t.stage_goal_rates[stage],
            "window": window,
        }
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("task", choices=sorted(TASKS))
    parser.add_argument("--ship", action="store_true", help="copy the stages to checkpoints/held_out_tasks/<task>/")
    args = parser.parse_args()
    stages = stages_of(args.task)
    for stage, s in stages.items():
        note = "" if s["window"] else " (no snapshot within the goal window: nearest return among all)"
        print(f"{stage}: {s['file']} {s['mean_return']:.2f}, goal {100 * s['goal_rate']:.0f}%{note}")
    if args.ship:
        folder = ROOT / "checkpoints" / "held_out_tasks" / args.task
        folder.mkdir(parents=True, exist_ok=True)
        snapshots = ROOT / "studies" / "held_out_tasks" / "training" / args.task / "snapshots"
        for s in stages.values():
            shutil.copyfile(snapshots / s["file"], folder / s["file"])
            if sha256_of(folder / s["file"]) != s["sha256"]:
                raise ValueError(f"{s['file']} differs from the snapshot table's SHA-256.")
        atomic_write(folder / "stages.json", json.dumps({"task": args.task, "stages": stages}, indent=2) + "\n")


if __name__ == "__main__":
    main()
