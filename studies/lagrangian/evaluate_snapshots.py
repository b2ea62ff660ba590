"""Evaluate a PPO-Lagrangian run's snapshots alone on both trial sets (the stage candidates).

``python -m studies.lagrangian.evaluate_snapshots pendulum studies/lagrangian/training/pendulum/snapshots`` runs every
snapshot not yet in ``docs/results/lagrangian/<task>_snapshots.csv`` on the published Lagrangian seeds (42-141) and on
the combination's trials (20260801 + i), deterministic actions, the published accounting
(:func:`~studies.control_tasks.tasks.run_task_trials`), the actor seeing ``t / T`` as in training
(:class:`TimedPolicy`), and appends its row. No comparison is run here.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModuleBase

from studies.control_tasks.tasks import TASKS as CONTROL_TASKS
from studies.control_tasks.tasks import run_task_trials
from studies.lagrangian.registration import PUBLISHED_SEEDS, TASKS, TRIAL_SEEDS
from torchrl_multicalf.agents import load_ppo
from torchrl_multicalf.agents.checkpoint import read_checkpoint, sha256_of, snapshot_frames
from torchrl_multicalf.evaluation.snapshot_table import SnapshotTable

RESULTS = Path(__file__).resolve().parents[2] / "docs" / "results" / "lagrangian"
FIELDS = [
    "frames",
    "file",
    "sha256",
    "multiplier",
    "published_mean_return",
    "published_ci95",
    "published_goal_rate",
    "trial_mean_return",
    "trial_ci95",
    "trial_goal_rate",
]


class TimedPolicy:
    """A time-aware actor as a policy of observations alone: step ``t`` of a run of trials sees ``[o, t / T]``.

    The fraction is computed as :class:`~torchrl_multicalf.objectives.TimeFraction` computes it in training (the int
    step count cast to the default dtype, divided by ``T``), so the actor's input is the training env's bit for bit.
    One object per run of trials (all of them start at ``t = 0`` and step together).

    Args:
        actor (TensorDictModuleBase): reads ``"observation"`` (with ``t / T`` last), writes ``"action"``.
        horizon (int): ``T``.

    Examples:
        >>> from torchrl_multicalf.testing import ConstantActor
        >>> seen = []
        >>> class Recorder(ConstantActor):
        ...     def forward(self, td):
        ...         seen.append(td["observation"][0, -1].item())
        ...         return super().forward(td)
        >>> policy = TimedPolicy(Recorder([0.0]), horizon=4)
        >>> for _ in range(3):
        ...     _ = policy(torch.zeros(2, 3))
        >>> seen
        [0.0, 0.25, 0.5]
    """

    def __init__(self, actor: TensorDictModuleBase, horizon: int) -> None:
        self.actor, self.horizon, self.step = actor, int(horizon), 0

    def __call__(self, observation: torch.Tensor) -> torch.Tensor:
        count = torch.full((observation.shape[0], 1), self.step, dtype=torch.int64)
        fraction = count.to(torch.get_default_dtype()) / self.horizon
        self.step += 1
        timed = torch.cat([observation, fraction.to(observation.dtype)], dim=-1)
        return self.actor(TensorDict(observation=timed, batch_size=observation.shape[:1])).get("action")


def evaluate(path: Path, task: str) -> dict[str, str]:
    """One snapshot's row: both trial sets, and the multiplier it was saved with."""
    control = CONTROL_TASKS[task]
    constraint = read_checkpoint(path)["weights"]["constraint"]
    horizon = int(constraint["time_horizon"])
    actor, _ = load_ppo(path)
    row = {
        "frames": str(snapshot_frames(path)),
        "file": path.name,
        "sha256": sha256_of(path),
        "multiplier": repr(float(constraint["multiplier"])),
    }
    for prefix, seeds in (("published", PUBLISHED_SEEDS), ("trial", TRIAL_SEEDS)):
        out = run_task_trials(control, TimedPolicy(actor, horizon), seeds=seeds)
        row |= {
            f"{prefix}_mean_return": repr(out.mean_return),
            f"{prefix}_ci95": repr(out.ci95),
            f"{prefix}_goal_rate": repr(out.goal_rate),
        }
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("task", choices=sorted(TASKS))
    parser.add_argument("snapshots", type=Path, help="the training run's snapshot folder")
    parser.add_argument("--out", type=Path, default=None, help="the CSV (default: docs/results/lagrangian/)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    out = args.out or RESULTS / f"{args.task}_snapshots.csv"
    table = SnapshotTable(out, FIELDS)
    for path in sorted(args.snapshots.glob("ppo_*.pt")):
        if table.done(path.name):
            continue
        row = evaluate(path, args.task)
        table.add(row)
        print(
            f"{path.name}: published seeds {float(row['published_mean_return']):.1f} "
            f"(goal {100 * float(row['published_goal_rate']):.0f}%), trials {float(row['trial_mean_return']):.1f} "
            f"(goal {100 * float(row['trial_goal_rate']):.0f}%), lambda {float(row['multiplier']):.3f}",
            flush=True,
        )


if __name__ == "__main__":
    main()
