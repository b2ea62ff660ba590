"""Closed-form goal-reaching certificate of an LQR-controlled linear system (Theorem 2's bounds)."""

from __future__ import annotations

import math

import torch

__all__ = ["LQRCertificate"]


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
