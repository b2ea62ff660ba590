"""The registered settings of the Lagrangian study, fixed on 2026-12-22 before any Lagrangian policy was trained.

What a stage, a comparison or a verdict of ``docs/results/lagrangian.md`` depends on is here and nowhere else: the
published rows, the training configs, the stage rule, the trials, the comparisons and their margin. Nothing here may
change after a trained policy is evaluated (``tests/studies/lagrangian/test_registration.py`` pins every value).
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = [
    "COMPARED_MODE",
    "COMPARED_RULE",
    "MARGIN_FRACTION",
    "PUBLISHED_SEEDS",
    "TASKS",
    "TRIAL_SEEDS",
    "LagrangianTask",
]

#: The published Lagrangian rows' evaluation seeds, 100 trials from ``reset(seed=42 + i)``.
PUBLISHED_SEEDS: tuple[int, ...] = tuple(range(42, 142))
#: The combination's trials (the control tasks' cells), ``reset(seed=20260801 + i)``; the comparisons pair on them.
TRIAL_SEEDS: tuple[int, ...] = tuple(range(20260801, 20260901))
#: What a Lagrangian stage is compared with, trial by trial, is the recommended rule at the middle of the recommended
#: budget (docs/choosing.md's configuration, calf_and at 'balanced', rho_t averaging 0.5), from the control tasks'
#: re-run cells (docs/results/control_tasks/rerun/cells), the same stage of the base; and the better component.
COMPARED_RULE = "calf_and"
COMPARED_MODE = "balanced"
#: A difference counts only beyond this fraction of the better component's per-trial standard deviation (the
#: package's minimum meaningful difference, evaluation.pair_map.MEANINGFUL_FRACTION).
MARGIN_FRACTION = 0.1


@dataclass(frozen=True)
class LagrangianTask:
    """One task of the study: its training config and the published Lagrangian rows.

    Args:
        name (str): the control task's name (``studies.control_tasks.tasks.TASKS``).
        config (str): the training config (``scripts/train_ppo.py --config-name``).
        seed (int): the training seed (one run per task).
        published (dict): the published Lagrangian stage returns and goal rates (``main_results.csv``).
    """

    name: str
    config: str
    seed: int
    published: dict[str, tuple[float, float]]


#: The published rows (LAGRANGIAN.md; return and goal rate on seeds 42-141). A stage is the snapshot whose mean
#: return on the published seeds is nearest the published stage's; ties go to the earlier snapshot. Every snapshot
#: of the run is a candidate (the goal rate plays no part; the published Lagrangian rows state no stage rule).
TASKS: dict[str, LagrangianTask] = {
    "pendulum": LagrangianTask(
        name="pendulum",
        config="ppo_lagrangian_pendulum",
        seed=0,
        published={"Low": (-1147.6, 0.00), "Mid": (-360.2, 0.70), "High": (-273.8, 1.00)},
    ),
    "cartpole": LagrangianTask(
        name="cartpole",
        config="ppo_lagrangian_cartpole",
        seed=0,
        published={"Low": (-1118.5, 0.97), "Mid": (-873.9, 0.96), "High": (-557.3, 1.00)},
    ),
}
