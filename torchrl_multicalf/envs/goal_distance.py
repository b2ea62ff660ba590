"""Log the distance to a goal set at every step."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import Composite, Unbounded
from torchrl.envs import Transform

__all__ = ["BoxGoalDistance"]


class BoxGoalDistance(Transform):
    r"""Writes the distance :math:`d_G(s) = \|\max(|s - c| - h, 0)\|_2` to the box :math:`G = \{|s - c| \le h\}`.

    Args:
        center (sequence of float): box centre :math:`c`.
        half_widths (sequence of float): box half-widths :math:`h` (positive).

    Keyword Args:
        in_key (NestedKey): the state entry. Defaults to ``"observation"``.
        out_key (NestedKey): where :math:`d_G` goes, shape ``[..., 1]``. Defaults to ``"goal_distance"``.

    Examples:
        >>> from torchrl.envs import GymEnv, TransformedEnv
        >>> env = TransformedEnv(GymEnv("Pendulum-v1"), BoxGoalDistance([1.0, 0.0, 0.0], [0.05, 0.05, 0.3]))
        >>> _ = env.set_seed(0)
        >>> td = env.reset()
        >>> bool(td["goal_distance"] > 0), td["goal_distance"].shape
        (True, torch.Size([1]))
    """

    def __init__(
        self,
        center: Sequence[float],
        half_widths: Sequence[float],
        *,
        in_key: NestedKey = "observation",
        out_key: NestedKey = "goal_distance",
    ) -> None:
        super().__init__(in_keys=[in_key], out_keys=[out_key])
        c = torch.as_tensor(center, dtype=torch.float32)
        h = torch.as_tensor(half_widths, dtype=torch.float32)
        if c.shape != h.shape or c.dim() != 1:
            raise ValueError(
                f"center and half_widths must be 1-d of equal length; got {tuple(c.shape)}, {tuple(h.shape)}."
            )
        if not bool((h > 0).all()):
            raise ValueError("half_widths must be positive.")
        self.register_buffer("center", c)
        self.register_buffer("half_widths", h)

    def distance(self, state: torch.Tensor) -> torch.Tensor:
        """:math:`d_G` of a batch of states, shape ``[..., 1]``."""
        excess = ((state - self.center).abs() - self.half_widths).clamp_min(0.0)
        return excess.norm(dim=-1, keepdim=True)

    def _apply_transform(self, obs: torch.Tensor) -> torch.Tensor:
        return self.distance(obs)

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        return self._call(tensordict_reset)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        src = observation_spec[self.in_keys[0]]
        # the dtype distance() computes in: the state's and the float32 box's, promoted (float64 states stay float64)
        dtype = torch.promote_types(src.dtype, self.center.dtype)
        observation_spec[self.out_keys[0]] = Unbounded(shape=(*src.shape[:-1], 1), dtype=dtype, device=src.device)
        return observation_spec
