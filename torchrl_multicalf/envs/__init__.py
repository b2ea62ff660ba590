"""Multi-CALF env transforms, env factories and the control tasks' envs.

Where Gymnasium is installed (the ``experiments`` extra), importing this package registers the CALF line's
control tasks with it: the cart-pole swing-up as ``torchrl_multicalf/CartPoleSwingUp-v0`` (horizon 1000), the
contaminated-zone AUV as ``torchrl_multicalf/ContaminatedZoneAUV-v0`` (horizon 1500) and the treasure-collecting
robot as ``torchrl_multicalf/TreasureCollectingRobot-v0`` (horizon 1000); an env's module is imported only
when ``gymnasium.make`` builds one. :func:`make_gym_env` is imported on first use, so the package itself needs
no Gymnasium (the core: :class:`MultiCALFTransform`).
"""

from __future__ import annotations

import importlib
import importlib.util
from typing import Any

from torchrl_multicalf.envs.goal_flag import GoalFlag, in_goal_box
from torchrl_multicalf.envs.multicalf_transform import MultiCALFTransform

__all__ = [
    "AUV_ID",
    "CARTPOLE_SWING_UP_ID",
    "ROBOT_ID",
    "BoxGoalDistance",
    "ControlTrialsEnv",
    "EpisodeIndex",
    "EpisodeMax",
    "GoalFlag",
    "GymBatchEnv",
    "LinearSystemEnv",
    "MultiCALFTransform",
    "SimulatorState",
    "TrialBatch",
    "in_goal_box",
    "make_gym_env",
    "make_linear_system_env",
]

#: The Gymnasium id of :class:`~torchrl_multicalf.envs.cartpole_swing_up.CartPoleSwingUpEnv`.
CARTPOLE_SWING_UP_ID = "torchrl_multicalf/CartPoleSwingUp-v0"
#: The Gymnasium id of :class:`~torchrl_multicalf.envs.contaminated_zone_auv.ContaminatedZoneAUVEnv`.
AUV_ID = "torchrl_multicalf/ContaminatedZoneAUV-v0"
#: The Gymnasium id of :class:`~torchrl_multicalf.envs.treasure_collecting_robot.TreasureCollectingRobotEnv`.
ROBOT_ID = "torchrl_multicalf/TreasureCollectingRobot-v0"

_REGISTERED = {
    CARTPOLE_SWING_UP_ID: ("cartpole_swing_up:CartPoleSwingUpEnv", 1000),
    AUV_ID: ("contaminated_zone_auv:ContaminatedZoneAUVEnv", 1500),
    ROBOT_ID: ("treasure_collecting_robot:TreasureCollectingRobotEnv", 1000),
}

if importlib.util.find_spec("gymnasium") is not None:
    import gymnasium as gym

    for _id, (_entry, _horizon) in _REGISTERED.items():
        if _id not in gym.registry:
            gym.register(id=_id, entry_point=f"torchrl_multicalf.envs.{_entry}", max_episode_steps=_horizon)


#: The public names imported on first use (they need Gymnasium or MuJoCo, which the core does not).
_LAZY = {
    "BoxGoalDistance": "goal_distance",
    "ControlTrialsEnv": "control_trials",
    "EpisodeIndex": "episode_index",
    "EpisodeMax": "episode_max",
    "GymBatchEnv": "gym_batch_env",
    "LinearSystemEnv": "linear_system",
    "SimulatorState": "simulator_state",
    "TrialBatch": "trial_batch",
    "make_gym_env": "gym_factory",
    "make_linear_system_env": "linear_system",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(f"torchrl_multicalf.envs.{_LAZY[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
