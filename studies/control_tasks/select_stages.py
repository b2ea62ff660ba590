"""Pick a control task's base stages: the snapshot whose 100-trial base return is nearest each published stage.

Every snapshot ``<run>/snapshots/ppo_<steps>_steps.zip`` that ``train_base.py`` wrote is brought in
with :func:`torchrl_multicalf.agents.from_sb3` and run on the task's published trials
(:func:`~studies.control_tasks.tasks.run_task_trials`: deterministic actions, trial ``i``
from ``reset(seed=seed + i)``). The per-snapshot results go to ``<run>/snapshot_returns.csv`` (a
snapshot already listed there is not run again). For each published stage the snapshot with the
nearest mean return is selected (the earlier one on a tie); the snapshots at the published frame
counts are reported beside them. ``--ship DIR`` copies the selected snapshots to
``DIR/ppo_<stage>_<steps>_steps.zip`` and writes ``DIR/SHA256SUMS`` and ``DIR/stages.json``.

Run ``python -m studies.control_tasks.select_stages pendulum --run /work/runs/control_tasks/pendulum
--ship checkpoints/control_tasks/pendulum``.
"""

from __future__ import annotations

import argparse
import csv
import json
import re
import shutil
import time
from pathlib import Path

import torch

from studies.control_tasks.tasks import TASKS, ControlTask, run_task_trials
from torchrl_multicalf.agents import from_sb3
from torchrl_multicalf.agents.checkpoint import sha256_of
from torchrl_multicalf.atomic_write import atomic_write

SNAPSHOT = re.compile(r"ppo_(\d+)_steps\.zip")
COLUMNS = ["steps", "mean_return", "ci95", "goal_rate", "sha256", "file"]


def snapshots(run: Path) -> dict[int, Path]:
    """``{steps: path}`` of the run's periodic snapshots (the final save is not one of them)."""
    found = {int(m.group(1)): p for p in (run / "snapshots").iterdir() if (m := SNAPSHOT.fullmatch(p.name))}
    if not found:
        raise FileNotFoundError(f"no ppo_<steps>_steps.zip under {run / 'snapshots'}; run train_base.py first.")
    return dict(sorted(found.items()))


def evaluate(task: ControlTask, path: Path) -> dict:
    """One snapshot's 100-trial base return (mean, the published 95% half-width) and goal rate."""
    actor, _ = from_sb3(path, algo="ppo")
    out = run_task_trials(task, actor)
    return {
        "mean_return": out.mean_return,
        "ci95": out.ci95,
        "goal_rate": float(out.goal.mean()),
        "sha256": sha256_of(path),
        "file": path.name,
    }


def load_table(path: Path) -> dict[int, dict]:
    if not path.is_file():
        return {}
    with path.open() as file:
        rows = list(csv.DictReader(file))
    return {
        int(r["steps"]): {
            **r,
            "mean_return": float(r["mean_return"]),
            "ci95": float(r["ci95"]),
            "goal_rate": float(r["goal_rate"]),
        }
        for r in rows
    }


def save_table(path: Path, table: dict[int, dict]) -> None:
    with path.open("w", newline="") as file:
        writer = csv.DictWriter(file, fieldnames=COLUMNS)
        writer.writeheader()
        for steps, row in sorted(table.items()):
            writer.writerow({"steps": steps, **{k: row[k] for k in COLUMNS[1:]}})


def select(task: ControlTask, table: dict[int, dict]) -> dict[str, dict]:
    """Per stage: the nearest snapshot, its distance, and the snapshot at the published frame count."""
    stages: dict[str, dict] = {}
    for stage, target in task.stage_returns.items():
        steps = min(table, key=lambda s: (abs(table[s]["mean_return"] - target), s))
        frame = task.stage_frames[stage]
        stages[stage] = {
            "published_return": target,
            "selected_steps": steps,
            "selected_return": table[steps]["mean_return"],
            "selected_ci95": table[steps]["ci95"],
            "selected_goal_rate": table[steps]["goal_rate"],
            "selected_sha256": table[steps]["sha256"],
            "published_frames": frame,
            "return_at_published_frames": table[frame]["mean_return"] if frame in table else None,
            "goal_rate_at_published_frames": table[frame]["goal_rate"] if frame in table else None,
        }
    return stages


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("task", choices=sorted(TASKS), help="which control task")
    parser.add_argument("--run", type=Path, required=True, help="the train_base.py run directory")
    parser.add_argument("--ship", type=Path, default=None, help="copy the selected snapshots here, hash-listed")
    parser.add_argument("--num-threads", type=int, default=1, help="torch threads")
    args = parser.parse_args()

    torch.set_num_threads(args.num_threads)
    task = TASKS[args.task]
    table_path = args.run / "snapshot_returns.csv"
    table = load_table(table_path)
    start = time.perf_counter()
    for steps, path in snapshots(args.run).items():
        if steps in table:
            continue
        table[steps] = evaluate(task, path)
        save_table(table_path, table)
        print(f"{steps:>7} {table[steps]['mean_return']:10.2f} goal {table[steps]['goal_rate']:.2f}", flush=True)
    stages = select(task, table)
    summary = {
        "task": task.name,
        "env_id": task.env_id,
        "trials": len(task.seeds),
        "seed_blocks": task.seed_blocks,
        "train_seed": task.train_seed,
        "snapshots_evaluated": len(table),
        "evaluation_wall_s": round(time.perf_counter() - start, 1),
        "stages": stages,
    }
    print(json.dumps(summary, indent=2))
    if args.ship is not None:
        args.ship.mkdir(parents=True, exist_ok=True)
        lines = []
        for stage, chosen in stages.items():
            name = f"ppo_{stage.lower()}_{chosen['selected_steps']}_steps.zip"
            shutil.copyfile(args.run / "snapshots" / table[chosen["selected_steps"]]["file"], args.ship / name)
            if sha256_of(args.ship / name) != chosen["selected_sha256"]:
                raise RuntimeError(f"{name}: the copy's hash differs from the evaluated snapshot's.")
            lines.append(f"{chosen['selected_sha256']}  {name}")
        atomic_write((args.ship / "SHA256SUMS"), "\n".join(lines) + "\n")
        atomic_write(
            (args.ship / "stages.json"),
            json.dumps({k: v for k, v in summary.items() if k != "evaluation_wall_s"}, indent=2) + "\n",
        )


if __name__ == "__main__":
    main()
