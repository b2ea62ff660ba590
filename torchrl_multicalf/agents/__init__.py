"""TD3/PPO builders, checkpoint I/O, the loaders (``load_td3``, ``load_ppo``, ``load_agent``, ``load_value``),
``shipped_checkpoint`` and ``from_sb3``."""

from torchrl_multicalf.agents.checkpoint import shipped_checkpoint
from torchrl_multicalf.agents.loaders import agent_algo, load_agent, load_ppo, load_td3, load_value
from torchrl_multicalf.agents.ppo import make_ppo_actor, make_ppo_loss, make_ppo_value
from torchrl_multicalf.agents.sb3 import from_sb3
from torchrl_multicalf.agents.td3 import (
    make_td3_actor,
    make_td3_exploration,
    make_td3_loss,
    make_td3_qvalue,
)

__all__ = [
    "agent_algo",
    "from_sb3",
    "load_agent",
    "load_ppo",
    "load_td3",
    "load_value",
    "make_ppo_actor",
    "make_ppo_loss",
    "make_ppo_value",
    "make_td3_actor",
    "make_td3_exploration",
    "make_td3_loss",
    "make_td3_qvalue",
    "shipped_checkpoint",
]
