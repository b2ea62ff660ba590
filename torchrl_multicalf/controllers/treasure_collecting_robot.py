"""The head-for-the-goal law of the treasure-collecting robot task."""

from __future__ import annotations

import math

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey

__all__ = ["TreasureCollectingRobotController"]


class TreasureCollectingRobotController(TensorDictModuleBase):
    r"""Goal-reaching alternative policy for ``torchrl_multicalf/TreasureCollectingRobot-v0``: turn toward the goal.

    From the observation ``[p_x, p_y, cos(theta), sin(theta), goal_x, goal_y, ...]`` the turn rate is a
    proportional law on the heading error toward the goal,

    .. math::

        \omega = \mathrm{clip}\big(k\,\mathrm{wrap}(\mathrm{atan2}(g - p) - \mathrm{atan2}(\sin\theta,
        \cos\theta)), -\pi, \pi\big),

    with :math:`\mathrm{wrap}(a) = (a + \pi) \bmod 2\pi - \pi` (the heading itself where the robot is
    within ``1e-8`` of the goal). It ignores the treasure. The defaults are the published fallback; the
    arithmetic is in the observation's dtype (float32, as published; ``torch.atan2`` and
    ``torch.remainder`` agree bit for bit with NumPy's float32 ``arctan2`` and ``%``), so the published
    trials are reproduced bit for bit.

    Keyword Args:
        gain (float): :math:`k`. Defaults to ``1.0``.
        max_turn (float): the clip. Defaults to ``math.pi``.
        observation_key (NestedKey): the ``[..., 9]`` input (the first six entries are read). Defaults to
            ``"observation"``.
        action_key (NestedKey): the ``[..., 1]`` turn rate. Defaults to ``"action"``.

    Examples:
        >>> from tensordict import TensorDict
        >>> ctrl = TreasureCollectingRobotController()
        >>> obs = torch.tensor([[0.5, 0.5, -1.0, 0.0, 0.0, 0.5, 0.0, 0.0, 0.0],   # facing the goal: no turn
        ...                     [0.5, 0.5, 0.0, 1.0, 0.0, 0.5, 0.0, 0.0, 0.0]])  # facing up: turn left
        >>> ctrl(TensorDict(observation=obs, batch_size=[2]))["action"].flatten().tolist()
        [0.0, 1.570796251296997]
    """

    def __init__(
        self,
        *,
        gain: float = 1.0,
        max_turn: float = math.pi,
        observation_key: NestedKey = "observation",
        action_key: NestedKey = "action",
    ) -> None:
        super().__init__()
        if not max_turn > 0:
            raise ValueError(f"max_turn must be positive; got {max_turn!r}.")
        self.gain, self.max_turn = gain, max_turn
        self.in_keys = [observation_key]
        self.out_keys = [action_key]

    def turn_rate(self, observation: torch.Tensor) -> torch.Tensor:
        """The turn rate ``[..., 1]`` for observations ``[..., 9]`` (``forward`` without the tensordict)."""
        if observation.shape[-1] < 6:
            raise ValueError(
                "the observation must start [p_x, p_y, cos, sin, goal_x, goal_y] (last dim at least 6); got shape "
                f"{tuple(observation.shape)}."
            )
        heading = torch.atan2(observation[..., 3:4], observation[..., 2:3])
        offset = observation[..., 4:6] - observation[..., 0:2]
        desired = torch.atan2(offset[..., 1:2], offset[..., 0:1])
        desired = torch.where(torch.linalg.vector_norm(offset, dim=-1, keepdim=True) < 1e-8, heading, desired)
        error = torch.remainder(desired - heading + math.pi, 2 * math.pi) - math.pi
        return (self.gain * error).clamp(-self.max_turn, self.max_turn)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        tensordict.set(self.out_keys[0], self.turn_rate(tensordict.get(self.in_keys[0])))
        return tensordict
