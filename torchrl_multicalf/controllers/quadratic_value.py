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
        P (torch.Tensor): ``[n, n]`` positive definite (its symmetric part, which is all the quadratic form
            sees); ``ValueError`` otherwise, and for a ``center`` or an observation of another size.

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
        if P.ndim != 2 or P.shape[0] != P.shape[1] or P.shape[0] == 0:
            raise ValueError(f"P must be a square [n, n] matrix; got shape {list(P.shape)}.")
        symmetric = (P.double() + P.double().T) / 2  # the quadratic form sees only P's symmetric part
        if torch.linalg.cholesky_ex(symmetric).info != 0:
            raise ValueError(
                "P must be positive definite (its symmetric part; the value's superlevel sets are then bounded, "
                f"Theorem 2's A1); got eigenvalues {torch.linalg.eigvalsh(symmetric).tolist()}."
            )
        self.register_buffer("P", P)
        c = torch.zeros(P.shape[0]) if center is None else torch.as_tensor(center, dtype=torch.float32)
        if c.shape != (P.shape[0],):
            raise ValueError(f"center must have shape [{P.shape[0]}] (P's size); got {list(c.shape)}.")
        self.register_buffer("center", c)
        self.offset = float(offset)
        self.in_keys = [observation_key]
        self.out_keys = [out_key]

    def value(self, x: torch.Tensor) -> torch.Tensor:
        """``-(x - c)' P (x - c) + offset`` (``forward`` without the tensordict)."""
        if x.shape[-1:] != self.center.shape:
            raise ValueError(
                f"QuadraticValue: the observation's last dimension must be {self.center.shape[0]} (P's size); got "
                f"shape {list(x.shape)}."
            )
        e = x - self.center
        return -((e @ self.P) * e).sum(-1, keepdim=True) + self.offset

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        tensordict.set(self.out_keys[0], self.value(tensordict.get(self.in_keys[0])))
        return tensordict
