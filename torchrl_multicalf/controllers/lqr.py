"""The discrete-time LQR gain (Riccati iteration) and the linear state-feedback controller it gives."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey

__all__ = ["LQRController", "lqr_gain"]


def lqr_gain(A, B, Q=None, R=None, *, iters: int = 10_000, tol: float = 1e-12) -> tuple[torch.Tensor, torch.Tensor]:
    r"""Infinite-horizon discrete LQR: ``(K, P)`` with :math:`u = -Kx` and the Riccati solution :math:`P`.

    Examples:
        >>> from torchrl_multicalf.envs.linear_system import double_integrator
        >>> K, P = lqr_gain(*double_integrator(0.1), R=torch.eye(1, dtype=torch.float64) * 0.1)
        >>> [round(k, 3) for k in K.flatten().tolist()]
        [2.586, 3.443]
    """
    A = torch.as_tensor(A, dtype=torch.float64)
    B = torch.as_tensor(B, dtype=torch.float64)
    Q = torch.eye(A.shape[0], dtype=torch.float64) if Q is None else torch.as_tensor(Q, dtype=torch.float64)
    R = torch.eye(B.shape[1], dtype=torch.float64) if R is None else torch.as_tensor(R, dtype=torch.float64)
    P = Q.clone()
    for _ in range(iters):
        K = torch.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
        P_next = Q + A.T @ P @ (A - B @ K)
        if (P_next - P).abs().max() < tol:
            P = P_next
            break
        P = P_next
    K = torch.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
    return K, P


class LQRController(TensorDictModuleBase):
    """``u = clip(-K (x - c), -u_max, u_max)`` as a TensorDict module.

    Args:
        K (torch.Tensor): ``[m, n]`` gain.

    Keyword Args:
        target (torch.Tensor, optional): the point ``c`` steered to. Defaults to the origin.
        u_max (float or None): action clip. Defaults to ``None`` (no clip).
        observation_key (NestedKey): the state. Defaults to ``"observation"``.
        action_key (NestedKey): the action. Defaults to ``"action"``.

    Examples:
        >>> from tensordict import TensorDict
        >>> ctrl = LQRController(torch.tensor([[1.0, 2.0]]))
        >>> ctrl(TensorDict(observation=torch.tensor([1.0, 1.0])))["action"].tolist()
        [-3.0]
        >>> LQRController(torch.tensor([[1.0, 2.0]]), target=torch.tensor([1.0, 0.0])).control(torch.ones(2)).tolist()
        [-2.0]
    """

    def __init__(
        self,
        K: torch.Tensor,
        *,
        target: torch.Tensor | None = None,
        u_max: float | None = None,
        observation_key: NestedKey = "observation",
        action_key: NestedKey = "action",
    ) -> None:
        super().__init__()
        self.register_buffer("K", torch.as_tensor(K, dtype=torch.float32))
        c = None if target is None else torch.as_tensor(target, dtype=torch.float32)
        if c is not None and c.shape != (n := self.K.shape[-1],):
            raise ValueError(
                f"LQRController: target must have shape ({n},) (K is {tuple(self.K.shape)}); got {tuple(c.shape)}."
            )
        self.register_buffer("target", c)  # None (the origin): no buffer, and no subtraction per step
        self.u_max = u_max
        self.in_keys = [observation_key]
        self.out_keys = [action_key]

    def control(self, x: torch.Tensor) -> torch.Tensor:
        """``u = -K (x - c)``, clipped (``forward`` without the tensordict)."""
        u = -((x if self.target is None else x - self.target) @ self.K.T)
        return u if self.u_max is None else u.clamp(-self.u_max, self.u_max)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        tensordict.set(self.out_keys[0], self.control(tensordict.get(self.in_keys[0])))
        return tensordict
