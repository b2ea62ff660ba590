"""Multi-CALF env transforms, env factories and the control tasks' envs.

Where Gymnasium is installed (the ``experiments`` extra), importing this package registers the cart-pole
swing-up with it as ``torchrl_multicalf/CartPoleSwingUp-v0`` (horizon 1000); the env's module is imported only
when ``gymnasium.make`` builds one. :func:`make_gym_env` is imported on first use, so the package itself needs
no Gymnasium (the core: :class:`MultiCALFTransform`).
"""

from __future__ import annotations

import importlib.util
from typing import Any

from torchrl_multicalf.envs.multicalf_transform import MultiCALFTransform

__all__ = ["CARTPOLE_SWING_UP_ID", "GymBatchEnv", "MultiCALFTransform", "make_gym_env"]

#: The Gymnasium id of :class:`~torchrl_multicalf.envs.cartpole_swing_up.CartPoleSwingUpEnv`.
CARTPOLE_SWING_UP_ID = "torchrl_multicalf/CartPoleSwingUp-v0"

if importlib.util.find_spec("gymnasium") is not None:
    import gymnasium as gym

    if CARTPOLE_SWING_UP_ID not in gym.registry:
        gym.register(
            id=CARTPOLE_SWING_UP_ID,
            entry_point="torchrl_multicalf.envs.cartpole_swing_up:CartPoleSwingUpEnv",
            max_episode_steps=1000,
        )


def __getattr__(name: str) -> Any:
    # make_gym_env and GymBatchEnv need Gymnasium: imported when first asked for, not with the package
    if name == "make_gym_env":
        from torchrl_multicalf.envs.gym_factory import make_gym_env

        return make_gym_env
    if name == "GymBatchEnv":
        from torchrl_multicalf.envs.gym_batch_env import GymBatchEnv

        return GymBatchEnv
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
