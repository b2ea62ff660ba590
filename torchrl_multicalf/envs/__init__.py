"""Multi-CALF env transforms and env factories."""

from torchrl_multicalf.envs.gym_factory import make_gym_env
from torchrl_multicalf.envs.multicalf_transform import MultiCALFTransform

__all__ = ["MultiCALFTransform", "make_gym_env"]
