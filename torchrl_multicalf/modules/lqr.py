"""LQR: the gain, the controller module, and its closed-form goal-reaching certificate."""

from __future__ import annotations

import math

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey

__all__ = ["LQRCertificate", "LQRController", "QuadraticValue", "lqr_gain"]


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
    """``u = clip(-K x, -u_max, u_max)`` as a TensorDict module.

    Args:
        K (torch.Tensor): ``[m, n]`` gain.

    Keyword Args:
        u_max (float or None): action clip. Defaults to ``None`` (no clip).
        observation_key (NestedKey): the state. Defaults to ``"observation"``.
        action_key (NestedKey): the action. Defaults to ``"action"``.

    Examples:
        >>> from tensordict import TensorDict
        >>> ctrl = LQRController(torch.tensor([[1.0, 2.0]]))
        >>> ctrl(TensorDict(observation=torch.tensor([1.0, 1.0])))["action"].tolist()
        [-3.0]
    """

    def __init__(
        self,
        K: torch.Tensor,
        *,
        u_max: float | None = None,
        observation_key: NestedKey = "observation",
        action_key: NestedKey = "action",
    ) -> None:
        super().__init__()
        self.register_buffer("K", torch.as_tensor(K, dtype=torch.float32))
        self.u_max = u_max
        self.in_keys = [observation_key]
        self.out_keys = [action_key]

    def control(self, x: torch.Tensor) -> torch.Tensor:
        """``u = -K x``, clipped (``forward`` without the tensordict)."""
        u = -(x @ self.K.T)
        return u if self.u_max is None else u.clamp(-self.u_max, self.u_max)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        tensordict.set(self.out_keys[0], self.control(tensordict.get(self.in_keys[0])))
        return tensordict


class LQRCertificate:
    r"""Closed-form goal-reaching certificate of :math:`x_{t+1} = (A - BK)x_t + w_t`, :math:`\|w\|_\infty \le w_{\max}`.

    With :math:`M_t = \|(A-BK)^t\|_2` and :math:`\bar w = \sqrt n\, w_{\max}` (the largest
    Euclidean norm of a noise vector), every trajectory satisfies
    :math:`\|x_t\| \le M_t \|x_0\| + \bar w \sum_{k<t} M_k`, so for the ball
    :math:`G = \{\|x\| \le r_G\}`

    .. math::

        d_G(x_t) \le \beta(d_0, t) := \max\big(0,\ M_t (d_0 + r_G) + \bar w \textstyle\sum_{k<t} M_k - r_G\big)

    with probability 1 (:math:`\varepsilon = 0`: the noise is bounded). The bound is exact for
    the noiseless worst case (:math:`\sup_{\|x_0\| = R} \|(A-BK)^t x_0\| = M_t R`). This is used in
    place of the paper's :math:`\kappa(d)\,\xi(e^{-t})` decomposition: it gives the smallest
    :math:`\tau_f` that the same trajectory bound supports.

    Args:
        A, B (torch.Tensor): the system.
        K (torch.Tensor): the gain.

    Keyword Args:
        w_max (float): noise bound. Defaults to ``0.0``.
        goal_radius (float): :math:`r_G`. Defaults to ``0.1``.
        horizon (int): how many powers :math:`M_t` to tabulate. Defaults to ``2000``.

    Examples:
        >>> cert = LQRCertificate(torch.eye(1) * 0.5, torch.zeros(1, 1), torch.zeros(1, 1), goal_radius=0.1)
        >>> cert.beta(0.9, 0), cert.beta(0.9, 1), cert.beta(0.9, 4)   # 1.0 * 0.5**t - 0.1
        (0.9, 0.4, 0.0)
        >>> cert.tau_f(0.9, 0.05)   # 0.5**t - 0.1 <= 0.05 from t = 3 on
        3
    """

    def __init__(self, A, B, K, *, w_max: float = 0.0, goal_radius: float = 0.1, horizon: int = 2000) -> None:
        A = torch.as_tensor(A, dtype=torch.float64)
        B = torch.as_tensor(B, dtype=torch.float64)
        K = torch.as_tensor(K, dtype=torch.float64)
        self.A_cl = A - B @ K
        self.goal_radius = float(goal_radius)
        self.w_bar = math.sqrt(A.shape[0]) * float(w_max)
        powers = [torch.eye(A.shape[0], dtype=torch.float64)]
        for _ in range(horizon):
            powers.append(powers[-1] @ self.A_cl)
        self.M = torch.stack([torch.linalg.matrix_norm(p, ord=2) for p in powers])
        self.noise = self.w_bar * torch.cat([torch.zeros(1, dtype=torch.float64), self.M[:-1].cumsum(0)])
        if self.M[-1] > 1e-6:
            raise ValueError("the closed loop has not contracted within the horizon; is A - BK Schur stable?")
        if self.noise[-1] >= self.goal_radius:
            raise ValueError(
                f"the noise's ultimate bound {float(self.noise[-1]):.4g} is not inside the goal ball of radius "
                f"{self.goal_radius}: no certificate with this goal set."
            )

    def beta(self, d0: float, t: int) -> float:
        """:math:`\\beta(d_0, t)`, the bound on :math:`d_G(x_t)` given :math:`d_G(x_0) \\le d_0`."""
        t = min(int(t), self.M.numel() - 1)
        return max(0.0, float(self.M[t] * (d0 + self.goal_radius) + self.noise[t] - self.goal_radius))

    def betas(self, d0: float) -> torch.Tensor:
        """:math:`\\beta(d_0, t)` for every tabulated ``t``."""
        return (self.M * (d0 + self.goal_radius) + self.noise - self.goal_radius).clamp_min(0.0)

    def tau_f(self, d_max: float, d_star: float) -> int:
        """Smallest ``t >= 1`` with :math:`\\beta(d_{\\max}, t') \\le d^*` for all :math:`t' \\ge t`."""
        b = self.betas(d_max)
        above = torch.nonzero(b > d_star)
        return max(1, int(above.max()) + 1) if above.numel() else 1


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
