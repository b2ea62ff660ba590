"""The registered settings of the held-out-task study, fixed on 2026-12-22 before any combined rollout on these tasks.

Everything a cell, a stage or a test of ``docs/results/held_out_tasks.md`` depends on is here and nowhere else: the
tasks and their published facts, the trials, the stopping rule of the base training, the stage rule, the rules and
modes, the margin, the hypothesis families and the confirmation seeds. Nothing here may change after a combined result
is seen (``tests/studies/held_out_tasks/test_registration.py`` pins every value).
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = [
    "CONFIRMATION_SEEDS",
    "MARGIN_FRACTION",
    "MODES",
    "PRIMARY",
    "RULES",
    "STAGE_GOAL_WINDOW",
    "STOPPING",
    "TASKS",
    "TRIAL_SEEDS",
    "HeldOutTask",
    "Hypothesis",
]

#: Trial i starts from ``reset(seed=20260801 + i)``, i = 0..99 (the published protocol).
TRIAL_SEEDS: tuple[int, ...] = tuple(range(20260801, 20260901))
#: The confirmation trials of every primary hypothesis that holds, 100 fresh start states.
CONFIRMATION_SEEDS: tuple[int, ...] = tuple(range(20270801, 20270901))
#: The published modes, each the mean of rho_t over the horizon (GeometricRelax.for_horizon_mean, p_relax = 1;
#: conservative is p_relax = 0).
MODES: dict[str, float] = {
    "conservative": 0.0,
    "guarded": 0.10,
    "moderate": 0.35,
    "balanced": 0.50,
    "high": 0.70,
    "almost_open": 0.95,
}
#: The combined rules, unchanged from the control tasks (docs/results/control_tasks.md), no setting tuned here.
RULES: tuple[str, ...] = ("calf_and", "calf", "multicalf_relative_lock", "multicalf_relative")
#: A snapshot qualifies for a stage when its goal rate is within this many points of the published stage's.
STAGE_GOAL_WINDOW = 0.20
#: The non-inferiority margin, this fraction of the stage's better component's per-trial standard deviation.
MARGIN_FRACTION = 0.1


@dataclass(frozen=True)
class HeldOutTask:
    """One held-out task: its env, horizon, the CALF wrapper's settings and the published base stages.

    Args:
        name (str): ``"auv"`` or ``"robot"``.
        env_id (str): the Gymnasium id (registered by ``torchrl_multicalf.envs``).
        horizon (int): steps per trial.
        nu (float): the published threshold of every rule.
        critic_bound (float): the CALF wrapper's upper bound on the base critic (``value_clip`` of the CALF rules).
        goal_lock_distance (float): the goal lock acts within this distance of the goal set (the published "goal
            neighbourhood"; 0 is the goal set itself).
        train_seed (int): the TD3 training seed (the published stages' seed).
        max_frames (int): the training budget.
        stage_returns (dict): the published 100-trial base return per stage.
        stage_goal_rates (dict): the published base goal rate per stage.
        fallback_return (float): the published fallback mean (reproduced bit for bit).
    """

    name: str
    env_id: str
    horizon: int
    nu: float
    critic_bound: float
    goal_lock_distance: float
    train_seed: int
    max_frames: int
    stage_returns: dict[str, float]
    stage_goal_rates: dict[str, float]
    fallback_return: float


TASKS: dict[str, HeldOutTask] = {
    "auv": HeldOutTask(
        name="auv",
        env_id="torchrl_multicalf/ContaminatedZoneAUV-v0",
        horizon=1500,
        nu=0.04,
        critic_bound=0.0,
        goal_lock_distance=0.16,
        train_seed=0,
        max_frames=2_000_000,
        stage_returns={"Low": -5823.790070800781, "Mid": -2983.3678271484373, "High": -539.1843264770508},
        stage_goal_rates={"Low": 0.05, "Mid": 0.01, "High": 1.00},
        fallback_return=-660.16982421875,
    ),
    "robot": HeldOutTask(
        name="robot",
        env_id="torchrl_multicalf/TreasureCollectingRobot-v0",
        horizon=1000,
        nu=0.05,
        critic_bound=50.0,
        goal_lock_distance=0.0,
        train_seed=2,
        max_frames=1_000_000,
        stage_returns={"Low": -455.380034198761, "Mid": 2.0765150451660155, "High": 34.28958477020264},
        stage_goal_rates={"Low": 0.00, "Mid": 0.03, "High": 0.05},
        fallback_return=-30.14648899078369,
    ),
}


@dataclass(frozen=True)
class Stopping:
    """When a base's training stops: at ``max_frames``, or earlier once ``window`` consecutive snapshots (10,000
    frames apart) have a 100-trial mean return at or above the published High base return."""

    window: int = 10


STOPPING = Stopping()


@dataclass(frozen=True)
class Hypothesis:
    """One primary test: a rule at a mode on a task's stage against the stage's better component.

    ``kind`` is ``"non_inferior"`` (H0: mean difference <= -margin; one-sided paired sign-flip test of the
    difference plus the margin) or ``"superior"`` (H0: mean difference <= 0, and the goal kept: at least as many
    trials reach the goal as with the fallback alone). ``family`` names the Holm family it is corrected in.
    """

    family: str
    kind: str
    task: str
    stage: str
    rule: str
    mode: str


PRIMARY: tuple[Hypothesis, ...] = (
    *(
        Hypothesis("P1", "non_inferior", task, stage, "calf_and", mode)
        for task in ("auv", "robot")
        for stage in ("Low", "Mid", "High")
        for mode in ("moderate", "balanced", "high")
    ),
    *(Hypothesis("P2", "superior", task, "High", "calf_and", "balanced") for task in ("auv", "robot")),
    *(Hypothesis("P3", "superior", task, "High", "multicalf_relative_lock", "balanced") for task in ("auv", "robot")),
)
