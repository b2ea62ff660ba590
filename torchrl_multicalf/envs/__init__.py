"""Multi-CALF env transforms, env factories and the control tasks' envs.

Importing this package registers the cart-pole swing-up with Gymnasium as
``torchrl_multicalf/CartPoleSwingUp-v0`` (horizon 1000); the env's module is imported only when
``gymnasium.make`` builds one.
"""

import gymnasium as gym

from torchrl_multicalf.envs.gym_factory import make_gym_env
from torchrl_multicalf.envs.multicalf_transform import MultiCALFTransform

__all__ = ["CARTPOLE_SWING_UP_ID", "MultiCALFTransform", "make_gym_env"]

#: The Gymnasium id of :class:`~torchrl_multicalf.envs.cartpole_swing_up.CartPoleSwingUpEnv`.
CARTPOLE_SWING_UP_ID = "torchrl_multicalf/CartPoleSwingUp-v0"

if CARTPOLE_SWING_UP_ID not in gym.registry:
    gym.register(
        id=CARTPOLE_SWING_UP_ID,
        entry_point="torchrl_multicalf.envs.cartpole_swing_up:CartPoleSwingUpEnv",
        max_episode_steps=1000,
    )
