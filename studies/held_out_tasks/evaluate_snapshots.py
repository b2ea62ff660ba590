"""Evaluate a held-out task's TD3 snapshots alone on the 100 registered trials (stage candidates, stopping rule).

``python -m studies.held_out_tasks.evaluate_snapshots auv /path/to/run/snapshots`` runs every snapshot not yet in
``docs/results/held_out_tasks/<task>_snapshots.csv`` (the base alone: deterministic actions, the published accounting,
``torchrl_multicalf.evaluation.run_trials``), appends its row (frames, SHA-256, mean return, half-width,
goal rate), and says whether the registered stopping rule is met (``registration.STOPPING``). No combined policy is
run here.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch

from studies.held_out_tasks.cells import GOAL_TESTS
from studies.held_out_tasks.registration import STOPPING, TASKS, TRIAL_SEEDS
from torchrl_multicalf.agents import load_td3
from torchrl_multicalf.agents.checkpoint import sha256_of, snapshot_frames
from torchrl_multicalf.evaluation import run_trials
from torchrl_multicalf.evaluation.snapshot_table import SnapshotTable

RESULTS = Path(__file__).resolve().parents[2] / "docs" / "results" / "held_out_tasks"
FIELDS = ["frames", "file", "sha256", "mean_return", "ci95", "goal_rate"]


def stopping_met(rows: list[dict[str, str]], high_return: float, window: int) -> int | None:
    """The frame count at which ``window`` consecutive snapshots first reached ``high_return``, else ``None``.

    Examples:
        >>> rows = [{"frames": str(f), "mean_return": str(r)} for f, r in [(1, -9), (2, -1), (3, -2), (4, -3)]]
        >>> stopping_met(rows, -3.0, 2), stopping_met(rows, -1.0, 2)
        (3, None)
    """
    run = 0
    for row in sorted(rows, key=lambda r: int(r["frames"])):
        run = run + 1 if float(row["mean_return"]) >= high_return else 0
        if run >= window:
            return int(row["frames"])
    return None


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("task", choices=sorted(TASKS))
    parser.add_argument("snapshots", type=Path, help="the training run's snapshot folder")
    parser.add_argument("--out", type=Path, default=None, help="the CSV (default: docs/results/held_out_tasks/)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    task = TASKS[args.task]
    out = args.out or RESULTS / f"{args.task}_snapshots.csv"
    table = SnapshotTable(out, FIELDS)
    for path in sorted(args.snapshots.glob("td3_*.pt")):
        if table.done(path.name):
            continue
        actor, _ = load_td3(path)
        trials = run_trials(task.env_id, actor, TRIAL_SEEDS, in_goal=GOAL_TESTS[args.task])
        frames = snapshot_frames(path)
        row = {
            "frames": str(frames),
            "file": path.name,
            "sha256": sha256_of(path),
            "mean_return": repr(trials.mean_return),
            "ci95": repr(trials.ci95),
            "goal_rate": repr(trials.goal_rate),
        }
        table.add(row)
        print(f"{path.name}: {trials.mean_return:.2f} +- {trials.ci95:.2f}, goal {100 * trials.goal_rate:.0f}%")
    rows = table.rows
    stop = stopping_met(rows, task.stage_returns["High"], STOPPING.window)
    print(
        f"{len(rows)} snapshots in {out}; stopping rule ({STOPPING.window} in a row at or above the published High "
        f"{task.stage_returns['High']:.1f}): " + (f"met at {stop} frames" if stop is not None else "not met")
    )


if __name__ == "__main__":
    main()
