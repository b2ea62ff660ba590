"""The held-out tasks' cells: a registered rule at a mode on a stage, run on the registered trials.

Everything a cell depends on comes from ``registration.py`` (trials, modes, nu, critic bound, goal-lock distance) and,
for the rules, from the control tasks' catalogue, unchanged (``studies.control_tasks.cells.RULES``: importing it is
what keeps them identical). The trials run through :class:`~torchrl_multicalf.envs.ControlTrialsEnv`, the stepper of
the published accounting, whose trials end at their own termination (the robot's reach the goal in about 100 steps)
and stay ended. ``run_cell.py`` runs the cells as a Hydra multirun.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import Compose, EnvBase, InitTracker, TransformedEnv
from torchrl.envs.utils import ExplorationType, set_exploration_type

from studies.control_tasks.cells import RULES, CellRule
from studies.held_out_tasks.registration import MODES, TASKS, TRIAL_SEEDS, HeldOutTask
from torchrl_multicalf.envs import ControlTrialsEnv, GoalFlag
from torchrl_multicalf.envs.contaminated_zone_auv import HOLE_HALF_WIDTH, TOP, ContaminatedZoneAUVEnv
from torchrl_multicalf.envs.treasure_collecting_robot import TreasureCollectingRobotEnv
from torchrl_multicalf.evaluation.stats import clopper_pearson, published_half_width
from torchrl_multicalf.modules.multicalf_module import MultiCALFModule
from torchrl_multicalf.modules.options import MultiCALFOptions
from torchrl_multicalf.schedules import GeometricRelax

__all__ = [
    "COIN_SEED",
    "FALLBACK_VALUES",
    "GOAL_TESTS",
    "HELD_OUT_RULES",
    "goal_lock_flag",
    "goal_reached",
    "load_components",
    "make_cell_policy",
    "make_trials_env",
    "relax_for",
    "rule_options",
    "run_cell",
]

ROOT = Path(__file__).resolve().parents[2]
#: The coins' seed of every combined cell (keyed by each trial's first observation).
COIN_SEED = 0
#: The registered rules, as the control tasks define them.
HELD_OUT_RULES: dict[str, CellRule] = {
    name: RULES[name] for name in ("calf_and", "calf", "multicalf_relative_lock", "multicalf_relative")
}
#: The fallbacks' fitted values (gamma 0.99, ``conf/fit_value_held_out_<task>.yaml``), relative to the repository.
FALLBACK_VALUES: dict[str, str] = {
    "auv": "checkpoints/fallback_values/contaminated_zone_auv_value.pt",
    "robot": "checkpoints/fallback_values/treasure_collecting_robot_value.pt",
}
CONTROLLERS = {"auv": "contaminated_zone_auv", "robot": "treasure_collecting_robot"}


def _task(task: HeldOutTask | str) -> HeldOutTask:
    if isinstance(task, HeldOutTask):
        return task
    if task not in TASKS:
        raise ValueError(f"task must be one of {list(TASKS)}; got {task!r}.")
    return TASKS[task]


def relax_for(mode: str, horizon: int) -> GeometricRelax:
    """A mode's schedule: ``p_relax = 1`` with rho_t averaging the mode's budget over the horizon, or ``p_relax = 0``.

    Examples:
        >>> relax_for("guarded", 1000)
        GeometricRelax(p_relax=1.0, decay=0.9900004319008555)
        >>> relax_for("conservative", 1500).total()
        0.0
    """
    if mode not in MODES:
        raise ValueError(f"mode must be one of {list(MODES)}; got {mode!r}.")
    if MODES[mode] == 0.0:
        return GeometricRelax(p_relax=0.0, decay=0.0)
    return GeometricRelax.for_horizon_mean(MODES[mode], horizon)


def rule_options(rule: CellRule | str, task: HeldOutTask | str, mode: str) -> MultiCALFOptions:
    """The registered options of a rule at a mode on a task: the task's ``nu``, its critic bound for the CALF rules.

    Examples:
        >>> o = rule_options("calf_and", "robot", "balanced")
        >>> o.comparator, o.acceptance, o.value_clip, o.nu, o.seed
        ('calf', 'and', 50.0, 0.05, 0)
        >>> m = rule_options("multicalf_relative", "auv", "high")
        >>> m.improvement, rule_options("calf", "auv", "high").value_clip
        ('relative', 0.0)
    """
    if isinstance(rule, str):
        if rule not in HELD_OUT_RULES:
            raise ValueError(f"rule must be one of {list(HELD_OUT_RULES)}; got {rule!r}.")
        rule = HELD_OUT_RULES[rule]
    task = _task(task)
    relax = relax_for(mode, task.horizon)
    if rule.family == "calf":
        options = MultiCALFOptions.calf_wrapper(nu=task.nu, relax=relax, value_clip=task.critic_bound, seed=COIN_SEED)
        return options if rule.acceptance == "or" else options.replace(acceptance="and")
    return MultiCALFOptions(relax=relax, nu=task.nu, improvement=rule.improvement, seed=COIN_SEED)


#: Each task's published goal test, the env's own ``in_goal`` (vectorised over ``[..., obs_dim]`` observations).
GOAL_TESTS = {"auv": ContaminatedZoneAUVEnv.in_goal, "robot": TreasureCollectingRobotEnv.in_goal}


def _auv_goal_distance(observation: torch.Tensor) -> torch.Tensor:
    """Euclidean distance of ``(x, y)`` to the AUV's goal set ``{y >= TOP, |x| <= HOLE_HALF_WIDTH}``, ``[*batch, 1]``
    float64."""
    x, y = observation[..., 0:1].to(torch.float64), observation[..., 1:2].to(torch.float64)
    dx = (x.abs() - HOLE_HALF_WIDTH).clamp_min(0.0)
    dy = (TOP - y).clamp_min(0.0)
    return torch.sqrt(dx * dx + dy * dy)


def _robot_in_goal(observation: torch.Tensor) -> torch.Tensor:
    """The robot's goal set (its env's test), ``[*batch, 1]`` bool on the observation's device."""
    inside = TreasureCollectingRobotEnv.in_goal(observation.detach().cpu().numpy())
    return torch.from_numpy(np.asarray(inside)).unsqueeze(-1).to(observation.device)


def goal_lock_flag(task: HeldOutTask | str) -> GoalFlag:
    """The goal lock's flag: within ``goal_lock_distance`` of the goal set (AUV 0.16; the robot's is the set itself).

    Examples:
        >>> flag = goal_lock_flag("auv")
        >>> obs = torch.tensor([[0.5, 3.9, 0, 0, 0, 0, 0.0], [0.7, 4.5, 0, 0, 0, 0, 0.0], [0.0, 4.2, 0, 0, 0, 0, 0.0]])
        >>> flag.in_goal(obs).flatten().tolist()   # 0.14 from the hole, 0.3 beside it, in it
        [True, False, True]
    """
    task = _task(task)
    if task.name == "auv":
        distance = task.goal_lock_distance
        return GoalFlag(lambda observation: _auv_goal_distance(observation) <= distance)
    return GoalFlag(_robot_in_goal)


def goal_reached(task: HeldOutTask | str, observation: np.ndarray) -> np.ndarray:
    """The published goal test of each trial's last observation (:data:`GOAL_TESTS`), ``[N]`` bool."""
    return np.asarray(GOAL_TESTS[_task(task).name](observation), dtype=bool)


def load_components(
    task: HeldOutTask | str, stage: str, *, root: Path = ROOT
) -> tuple[TensorDictModuleBase, TensorDictModuleBase, TensorDictModuleBase, TensorDictModuleBase]:
    """``(base_actor, base_value, fallback_actor, fallback_value)``: the stage's registered TD3 snapshot
    (``checkpoints/held_out_tasks/<task>/stages.json``, hash-checked) with its twin critics' minimum, and the task's
    controller with its fitted value (hash-checked against ``checkpoints/fallback_values/SHA256SUMS``)."""
    from torchrl_multicalf.agents import load_td3, load_value
    from torchrl_multicalf.agents.checkpoint import sha256_of, verify_sha256
    from torchrl_multicalf.controllers import make_controller

    task = _task(task)
    folder = root / "checkpoints" / "held_out_tasks" / task.name
    stages = json.loads((folder / "stages.json").read_text())["stages"]
    if stage not in stages:
        raise ValueError(f"stage must be one of {sorted(stages)}; got {stage!r}.")
    path = folder / stages[stage]["file"]
    if sha256_of(path) != stages[stage]["sha256"]:
        raise ValueError(f"{path} does not match its registered SHA-256 in {folder / 'stages.json'}.")
    base_actor, base_value = load_td3(path)
    value_path = root / FALLBACK_VALUES[task.name]
    verify_sha256(value_path)
    return base_actor, base_value, make_controller(CONTROLLERS[task.name]), load_value(value_path)


def make_cell_policy(rule: str, task: HeldOutTask | str, mode: str, components: tuple) -> MultiCALFModule:
    """The combined policy of a cell (the goal lock reads the flag of :func:`goal_lock_flag` for the lock rules)."""
    if rule not in HELD_OUT_RULES:
        raise ValueError(f"rule must be one of {list(HELD_OUT_RULES)}; got {rule!r}.")
    base_actor, base_value, fallback_actor, fallback_value = components
    return MultiCALFModule(
        base_actor,
        base_value,
        fallback_actor,
        fallback_value,
        options=rule_options(rule, task, mode),
        goal_key="in_goal" if HELD_OUT_RULES[rule].goal_lock else None,
    )


def make_trials_env(task: HeldOutTask | str, policy: Any = None, *, seeds=TRIAL_SEEDS) -> EnvBase:
    """The trials as one env, with ``InitTracker``, the goal lock's flag and the policy's primer."""
    task = _task(task)
    transforms = [InitTracker(), goal_lock_flag(task)]
    if isinstance(policy, MultiCALFModule):
        transforms.append(policy.make_tensordict_primer())
    return TransformedEnv(ControlTrialsEnv(task.env_id, seeds=seeds, horizon=task.horizon), Compose(*transforms))


def run_cell(
    task: HeldOutTask | str, policy: TensorDictModuleBase, *, acting: str | None = None, seeds=TRIAL_SEEDS
) -> dict[str, Any]:
    """A cell on the trials: per-trial float32 returns (masked after each trial's end), lengths, the goal reached,
    the steps the fallback acted (a single policy: ``acting`` says which it is), and their summary.

    Examples:
        >>> from torchrl_multicalf.controllers import TreasureCollectingRobotController
        >>> out = run_cell("robot", TreasureCollectingRobotController(), acting="fallback", seeds=[20260801, 20260802])
        >>> out["returns"], out["lengths"], out["goal"], out["fallback_steps"]   # the published first two trials
        ([-58.18675994873047, 40.618263244628906], [103, 90], [True, True], [103, 90])
    """
    task = _task(task)
    combined = isinstance(policy, MultiCALFModule)
    if combined == (acting is not None) or acting not in (None, "base", "fallback"):
        raise ValueError(
            "acting names the component a single policy is ('base' or 'fallback'); give it for a single policy and "
            f"not for a MultiCALFModule; got acting={acting!r} with a {type(policy).__name__}."
        )
    env = make_trials_env(task, policy, seeds=seeds)
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        # to the horizon, or until every trial has ended (an ended trial only repeats its last step)
        rollout = env.rollout(task.horizon, policy, break_when_any_done=False, break_when_all_done=True)
    lengths = env.base_env.lengths
    env.close()
    reward = rollout.get(("next", "reward"))[..., 0]
    returns = torch.zeros(reward.shape[0], dtype=torch.float32)
    for t in range(reward.shape[1]):  # the float32 sum, step after step (0 after a trial's end)
        returns = returns + reward[:, t]
    running = torch.arange(reward.shape[1]).unsqueeze(0) < torch.as_tensor(lengths).unsqueeze(1)
    if combined:
        state = rollout.get(policy.state_key)
        fallback = ((~state.get("use_base")[..., 0]) & running).sum(-1).numpy()
        nonfinite = (state.get("nonfinite")[..., 0] & running).sum(-1).numpy()
    else:
        fallback = lengths if acting == "fallback" else np.zeros_like(lengths)
        nonfinite = np.zeros_like(lengths)
    goal = goal_reached(task, rollout.get(("next", "observation"))[:, -1].numpy())
    returns_np = returns.numpy()
    k = int(goal.sum())
    return {
        "seeds": [int(s) for s in seeds],
        "returns": returns_np.tolist(),
        "lengths": [int(n) for n in lengths],
        "goal": goal.tolist(),
        "fallback_steps": [int(n) for n in fallback],
        "nonfinite_steps_per_trial": [int(n) for n in nonfinite],
        "mean_return": float(returns_np.mean(dtype=np.float64)),
        "ci95": published_half_width(returns_np),
        "goal_rate": k / goal.size,
        "goal_ci95": list(clopper_pearson(k, int(goal.size))),
        "fallback_share": float(np.sum(fallback) / max(int(np.sum(lengths)), 1)),
    }
