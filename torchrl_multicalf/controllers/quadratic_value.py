"""A quadratic value ``-(x - c)' P (x - c) + offset``: the LQR cost-to-go as a Multi-CALF critic."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey

__all__ = ["QuadraticValue"]


class QuadraticValue(TensorDictModuleBase):
    r"""``V(x) = -(x - c)^T P (x - c)`` (optionally plus a constant), written to ``out_key``.

    With ``P`` the LQR Riccati matrix and ``c = 0`` this is the exact cost-to-go of the noiseless
    LQR controller, negated to match the env's rewards: the alternative critic of the linear
    system experiment. Its superlevel sets are bounded (Theorem 2's assumption A1).

    Args:
        P (torch.Tensor): ``[n, n]`` positive definite.

    Keyword Args:
        center (torch.Tensor, optional): ``c``. Defaults to the origin.
        offset (float): added constant. Defaults to ``0.0``.
        observation_key (NestedKey): the state. Defaults to ``"observation"``.
        out_key (NestedKey): the value. Defaults to ``"state_value"``.

    Examples:
        >>> from tensordict import TensorDict
        >>> v = QuadraticValue(torch.eye(2) * 2.0, center=torch.tensor([1.0, 0.0]))
        >>> v(TensorDict(observation=torch.tensor([0.0, 1.0])))["state_value"].tolist()
        [-4.0]
    """

    def __init__(
        self,
        P: torch.Tensor,
        *,
        center: torch.Tensor | None = None,
        offset: float = 0.0,
        observation_key: NestedKey = "observation",
        out_key: NestedKey = "state_value",
    ) -> None:
        super().__init__()
        P = torch.as_tensor(P, dtype=torch.float32)
        self.register_buffer("P", P)
        c = torch.zeros(P.shape[0]) if center is None else torch.as_tensor(center, dtype=torch.float32)
        self.register_buffer("center", c)
        self.offset = float(offset)
        self.in_keys = [observation_key]
        self.out_keys = [out_key]

    def value(self, x: torch.Tensor) -> torch.Tensor:
        """``-(x - c)' P (x - c) + offset`` (``forward`` without the tensordict)."""
        e = x - self.center
        return -((e @ self.P) * e).sum(-1, keepdim=True) + self.offset

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        tensordict.set(self.out_keys[0], self.value(tensordict.get(self.in_keys[0])))
        return tensordict
